"""Run config resolution with the real FB agent config: `--set` value parsing, the precedence of defaults,
preset, config file, `--set` and flags, errors that name the offending field, the train schedule check, and
the dump → load round trip."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import pydantic
import pytest
import yaml
from ufo_fb.config import PRESETS, FBConfig

from ufo_core.errors import ConfigError
from ufo_core.train.config import RunConfig, TrainConfig, parse_override, resolve_run_config


@pytest.mark.parametrize(("text", "expected"), [
    ("a.b.c=1e-4", {"a": {"b": {"c": 1e-4}}}),  # JSON: a float (YAML 1.1 alone would give a string)
    ("x=3", {"x": 3}),
    ("x=-2.5", {"x": -2.5}),
    ("x=[1, 2]", {"x": [1, 2]}),
    ("x=true", {"x": True}),
    ("x=false", {"x": False}),
    ("x=null", {"x": None}),
    ('x="3"', {"x": "3"}),
    ('x={"k": [1.5]}', {"x": {"k": [1.5]}}),
    ("x=hello", {"x": "hello"}),  # YAML: a plain string
    ("x=[a, b]", {"x": ["a", "b"]}),  # YAML, not JSON
    ("x={k: 2}", {"x": {"k": 2}}),  # YAML, not JSON
    ("x=bfloat16", {"x": "bfloat16"}),
    ("x=a=b", {"x": "a=b"}),  # only the first '=' splits
    ("x=[unclosed", {"x": "[unclosed"}),  # neither JSON nor YAML: the raw string
    (" env.num_envs =8", {"env": {"num_envs": 8}}),
])
def test_parse_override(text: str, expected: dict[str, Any]) -> None:
    out = parse_override(text)
    assert out == expected
    assert _types(out) == _types(expected)  # 1 == 1.0 == True would hide a wrong parse


def _types(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _types(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_types(v) for v in x]
    return type(x)


@pytest.mark.parametrize("text", ["agent.lr_f", "nothing", ""])
def test_parse_override_without_equals_names_the_argument(text: str) -> None:
    with pytest.raises(ConfigError) as info:
        parse_override(text)
    assert info.value.field == text
    assert f"'{text}'" in str(info.value)


def _resolve(presets: dict | None = None, preset: str = "p", **kw: Any) -> RunConfig:
    return resolve_run_config(algo="fb", robot="g1", preset=preset, presets=PRESETS if presets is None else presets,
                              agent_config=FBConfig, **kw)


_PRESET = {"p": {"env": {"num_envs": 100, "threads": 3}, "train": {"seed": 1, "num_updates": 5},
                 "agent": {"lr_f": 0.1, "z_dim": 16, "forward": {"hidden": 64}}}}


def _write(path: Path, data: dict) -> Path:
    path.write_text(yaml.safe_dump(data))
    return path


def test_precedence_defaults_preset_file_set_flags(tmp_path: Path) -> None:
    config_file = _write(tmp_path / "run.yaml", {"env": {"num_envs": 200}, "train": {"seed": 2, "num_updates": 6},
                                                 "agent": {"lr_f": 0.2, "forward": {"depth": 3}}})
    cfg = _resolve(_PRESET, config_file=config_file,
                   sets=["env.num_envs=300", "train.num_updates=7", "agent.lr_f=0.3"],
                   flags={"env.num_envs": 400, "train.seed": None, "env.backend": None})
    assert cfg.env.num_envs == 400  # flag over --set over file over preset
    assert cfg.train.num_updates == 7  # --set over file over preset
    assert cfg.train.seed == 2  # a None flag is ignored: the file's value stays
    assert cfg.agent["lr_f"] == 0.3
    assert cfg.env.threads == 3  # preset only
    assert cfg.agent["z_dim"] == 16  # preset only
    assert cfg.agent["forward"]["hidden"] == 64 and cfg.agent["forward"]["depth"] == 3  # merged, not replaced
    defaults_train, defaults_agent = TrainConfig(), FBConfig()
    assert cfg.train.update_every == defaults_train.update_every  # untouched defaults
    assert cfg.env.backend == RunConfig(algo="x", robot="y", preset="z").env.backend
    assert cfg.agent["lr_b"] == defaults_agent.lr_b
    assert cfg.agent["forward"]["ensemble"] == defaults_agent.forward.ensemble
    assert (cfg.algo, cfg.robot, cfg.preset, cfg.data) == ("fb", "g1", "p", None)
    # The agent section is complete: every FBConfig field, validated.
    assert FBConfig.from_data(cfg.agent).model_dump(mode="json") == cfg.agent


@pytest.mark.parametrize("layers", ["", "p", "pf", "pfs", "pfsl"])
def test_each_layer_wins_over_the_previous(layers: str, tmp_path: Path) -> None:
    """log_every set by every layer present (p: preset, f: file, s: --set, l: flag); the last one wins."""
    values = {"": TrainConfig().log_every, "p": 10, "f": 20, "s": 30, "l": 40}
    # checkpoint_every 1200 is a multiple of every log_every used here.
    presets = {"p": {"train": {"log_every": 10, "checkpoint_every": 1200}} if "p" in layers else {}}
    kw: dict[str, Any] = {"flags": {"train.log_every": 40 if "l" in layers else None}}
    if "f" in layers:
        kw["config_file"] = _write(tmp_path / "c.yaml", {"train": {"log_every": 20}})
    if "s" in layers:
        kw["sets"] = ["train.log_every=30"]
    cfg = _resolve(presets, **kw)
    assert cfg.train.log_every == values[layers[-1:]]


def test_real_presets_resolve_and_are_not_mutated() -> None:
    before = copy.deepcopy(PRESETS)
    for name in PRESETS:
        cfg = _resolve(preset=name)
        assert cfg.preset == name
        assert cfg.env.num_envs == PRESETS[name]["env"]["num_envs"]
        for key, value in PRESETS[name]["train"].items():
            assert getattr(cfg.train, key) == value, (name, key)
    tiny = _resolve(preset="tiny", sets=["agent.forward.hidden=64", "agent.z_dim=8"])
    # The tiny preset builds forward/critic/aux_critic from one shared dict: overriding one leaves the others.
    assert tiny.agent["forward"]["hidden"] == 64
    assert tiny.agent["critic"]["hidden"] == tiny.agent["aux_critic"]["hidden"] == 256
    assert tiny.agent["z_dim"] == 8
    assert before == PRESETS


def test_unknown_preset_lists_the_presets() -> None:
    with pytest.raises(ConfigError) as info:
        _resolve(preset="huge")
    assert info.value.field == "preset"
    assert "huge" in str(info.value)
    for name in PRESETS:
        assert name in str(info.value)


@pytest.mark.parametrize(("override", "field"), [
    ('agent.lr_f="fast"', "agent.lr_f"),
    ("agent.lr_f=-1", "agent.lr_f"),
    ("agent.nope=1", "agent.nope"),
    ("agent.forward.hidden=wide", "agent.forward.hidden"),
    ("agent.forward.nope=1", "agent.forward.nope"),
])
def test_bad_agent_field_is_named(override: str, field: str, tmp_path: Path) -> None:
    with pytest.raises(ConfigError) as info:
        _resolve(preset="tiny", sets=[override])
    assert info.value.field == field
    assert info.value.field.startswith("agent.")
    # Through a config file the error also names the file.
    config_file = _write(tmp_path / "c.yaml", parse_override(override))
    with pytest.raises(ConfigError) as info:
        _resolve(preset="tiny", config_file=config_file)
    assert info.value.field == field and info.value.source == str(config_file)


@pytest.mark.parametrize(("override", "field", "nearest"), [
    ("agent.lr_ff=1e-4", "agent.lr_ff", "'lr_f'"),
    ("agent.forward.hiden=64", "agent.forward.hiden", "'hidden'"),
    ("train.log_evry=10", "train.log_evry", "'log_every'"),
    ("trian.seed=1", "trian", "'train'"),
])
def test_unknown_key_names_the_nearest_valid_keys_and_the_fix(override: str, field: str, nearest: str) -> None:
    with pytest.raises(ConfigError) as info:
        _resolve(preset="tiny", sets=[override])
    assert info.value.field == field
    message = info.value.message
    assert f"unknown key '{field.rsplit('.', 1)[-1]}': did you mean {nearest}" in message, message
    assert "Rename it" in message and "valid keys here:" in message


def test_unknown_key_without_a_near_one_lists_the_valid_keys() -> None:
    with pytest.raises(ConfigError) as info:
        _resolve(preset="tiny", sets=["train.zzzzzz=1"])
    assert "did you mean" not in info.value.message
    assert "remove it or use one of the valid keys" in info.value.message
    assert all(k in info.value.message for k in TrainConfig.model_fields)


def test_agent_cross_field_check_names_the_agent_section() -> None:
    with pytest.raises(ConfigError) as info:
        _resolve(preset="tiny", sets=["agent.batch_size=100"])  # not a multiple of seq_length 8
    assert info.value.field is not None and info.value.field.split(".")[0] == "agent"


@pytest.mark.parametrize(("override", "field"), [("train.env_steps=0", "train.env_steps"),
                                                 ("train.nope=1", "train.nope"),
                                                 ("env.num_envs=many", "env.num_envs"),
                                                 ("algo=3", "algo")])
def test_bad_run_field_is_named(override: str, field: str) -> None:
    with pytest.raises(ConfigError) as info:
        _resolve(preset="tiny", sets=[override])
    assert info.value.field == field


def test_config_file_must_be_a_mapping(tmp_path: Path) -> None:
    (tmp_path / "list.yaml").write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError):
        _resolve(preset="tiny", config_file=tmp_path / "list.yaml")
    with pytest.raises(ConfigError):
        _resolve(preset="tiny", config_file=tmp_path / "missing.yaml")


def test_train_config_checkpoint_cadence() -> None:
    assert TrainConfig(log_every=1000, checkpoint_every=3000).checkpoint_every == 3000
    assert TrainConfig(log_every=1000, checkpoint_every=1000).checkpoint_every == 1000
    for every in (2500, 999, 1):
        with pytest.raises(pydantic.ValidationError, match="multiple of log_every"):
            TrainConfig(log_every=1000, checkpoint_every=every)
        with pytest.raises(ConfigError):
            TrainConfig.from_data({"log_every": 1000, "checkpoint_every": every})
    with pytest.raises(ConfigError) as info:
        _resolve(preset="tiny", sets=["train.checkpoint_every=1000"])  # tiny logs every 1024
    assert info.value.field == "train"


@pytest.mark.parametrize("suffix", [".yaml", ".json"])
def test_dump_load_round_trip(suffix: str, tmp_path: Path) -> None:
    cfg = _resolve(preset="tiny", data="data/manifest.json",
                   sets=["agent.lr_f=1e-4", "train.buffer_dtype=bfloat16", "env.threads=1"],
                   flags={"train.seed": 9})
    path = cfg.dump(tmp_path / f"config{suffix}")
    loaded = RunConfig.load(path)
    assert loaded == cfg
    assert loaded.model_dump() == cfg.model_dump()
    assert FBConfig.from_data(loaded.agent) == FBConfig.from_data(cfg.agent)
    # A dumped config used as --config with the same preset resolves to the same config.
    assert _resolve(preset="tiny", data="data/manifest.json", config_file=path) == cfg
