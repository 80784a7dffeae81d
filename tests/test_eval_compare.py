"""The reports' plain words: a policy against its baselines ("falls later than ... but earlier than ..."),
and the too-short-to-judge line against the preset budgets defined in one place."""

from __future__ import annotations

from ufo_core.eval.compare import paragraph, sentence
from ufo_core.train.config import JUDGE_FRACTION, PRESET_BUDGETS, REFERENCE_ENV_STEPS, too_short_to_judge


def test_sentences_say_which_way_each_baseline_goes():
    assert sentence("time_to_fall_s", 2.1, {"the untrained policy": 0.9, "the default pose": 3.0}) == (
        "falls later than the untrained policy (2.10 s vs 0.90 s) but earlier than the default pose "
        "(2.10 s vs 3.00 s)")
    # lower is better for errors and fall rates; "and" while the direction holds; a tie is "about the same"
    assert sentence("mae", 0.95, {"a": 0.33, "b": 0.5}) == (
        "tracks the joints worse than a (MAE 0.950 rad vs 0.330 rad) and worse than b (MAE 0.950 rad vs 0.500 rad)")
    assert sentence("mean_return", 12.0, {"a": 40.0}) == "collects less reward than a (mean return 12.0 vs 40.0)"
    assert sentence("fall_rate", 1.0, {"a": 1.0}) == "falls in as many episodes as a (100 % vs 100 %)"
    assert sentence("reached", 0, {"a": 20}) == "reaches fewer goals upright than a (0 vs 20)"
    assert sentence("mae", None, {"a": 0.3}) is None and sentence("mae", 0.3, {"a": None}) is None


def test_a_paragraph_compares_the_trained_policy_with_every_other_one():
    values = {"trained": {"time_to_fall_s": 1.0, "upright_share": 0.4},
              "untrained": {"time_to_fall_s": 0.5, "upright_share": 0.2},
              "default_pose": {"time_to_fall_s": 1.0, "upright_share": 0.6}}
    assert paragraph("The policy", values, ["time_to_fall_s", "upright_share", "mae"]) == (
        "The policy falls later than the untrained policy (1.00 s vs 0.50 s) but at about the same time as the "
        "default pose (1.00 s vs 1.00 s). It is upright in more of its frames than the untrained policy (40 % vs "
        "20 %) but fewer of its frames than the default pose (40 % vs 60 %).")
    assert paragraph("The policy", {"trained": values["trained"]}, ["time_to_fall_s"]) is None  # no baselines


def test_too_short_to_judge_against_the_preset_budget():
    assert PRESET_BUDGETS["paper"] == PRESET_BUDGETS["tiny"] == REFERENCE_ENV_STEPS == 192_000_000
    note = too_short_to_judge("tiny", 20_000)
    assert note.startswith("Too short to judge: 20,000 env steps are 0.01 % of the tiny preset's budget "
                           "(192,000,000") and "9,600,000" in note
    assert too_short_to_judge("paper", int(JUDGE_FRACTION * REFERENCE_ENV_STEPS)) is None
    assert too_short_to_judge("my-preset", 1_000) is not None  # an unnamed preset gets the reference's budget
