"""The run configuration: what `ufo train` resolves from the preset, `--config FILE`, flags and `--set`
overrides, and writes into the run folder so that a run can be re-created or varied exactly.

Resolution order (later wins): core defaults → the agent's preset → `--config FILE` → `--set key=value`
→ explicit flags (`--num-envs`, `--env-steps`, `--seed`, `--backend`).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import Field, model_validator

from ufo_core import strict_yaml
from ufo_core.config import StrictModel
from ufo_core.env.config import EnvConfig
from ufo_core.errors import ConfigError

#: the `train` keys a resumed run may change: how long, how often and on what it trains, never what the saved
#: state was built with (the stored replay's size and dtype, the seed, the update schedule, the learner's
#: precision and compilation)
RESUMABLE_TRAIN_KEYS = ("env_steps", "max_seconds", "log_every", "checkpoint_every", "keep_checkpoints",
                        "eval_every", "tensorboard", "wandb", "wandb_project", "device", "gpu_memory_gb",
                        "dist_timeout_s", "cuda_graphs", "torch_threads", "tf32")


#: Environment steps a run of each preset needs before its policy can be judged: the reference's paper FB run
#: (192 M, dossier 1.3), for every preset, since the task does not get easier with a smaller network (`tiny` is a
#: pipeline check with no budget of its own). A preset not named here gets the reference's.
REFERENCE_ENV_STEPS = 192_000_000
PRESET_BUDGETS: dict[str, int] = {"paper": REFERENCE_ENV_STEPS, "24gb": REFERENCE_ENV_STEPS,
                                  "tiny": REFERENCE_ENV_STEPS}
#: a run shorter than this share of its preset's budget is reported as too short to judge
JUDGE_FRACTION = 0.05


def preset_budget(preset: str | None) -> int:
    return PRESET_BUDGETS.get(preset or "", REFERENCE_ENV_STEPS)


def too_short_to_judge(preset: str | None, env_steps: int) -> str | None:
    """A sentence saying the run is too short to judge, with the numbers, when `env_steps` is below
    `JUDGE_FRACTION` of the preset's budget; None otherwise."""
    budget = preset_budget(preset)
    if env_steps >= JUDGE_FRACTION * budget:
        return None
    return (f"Too short to judge: {env_steps:,} env steps are {100 * env_steps / budget:.2g} % of the "
            f"{preset or 'run'} preset's budget ({budget:,}, the reference's paper FB run); below "
            f"{100 * JUDGE_FRACTION:g} % of it ({int(JUDGE_FRACTION * budget):,}) losing to the baselines says nothing "
            "about the algorithm.")


class TrainConfig(StrictModel):
    """The algorithm-agnostic schedule. Defaults are the reference's single-GPU numbers (dossier 1.3-1.4)."""

    env_steps: int = Field(192_000_000, ge=1)  # transitions collected in total
    seed_steps: int = Field(10_240, ge=0)  # transitions of uniform random actions before the first update
    update_every: int = Field(1024, ge=1)  # transitions between update rounds
    num_updates: int = Field(16, ge=0)  # gradient steps per round
    buffer_size: int = Field(5_120_000, ge=2)  # replay capacity in transitions
    #: replay capacity in GiB instead (as many transitions as fit; overrides buffer_size when set)
    buffer_gb: float | None = Field(None, gt=0)
    buffer_dtype: Literal["float32", "bfloat16"] = "float32"  # storage precision of stored observations
    log_every: int = Field(320_000, ge=1)  # transitions between metric rows (reference: 384k, not a divisor)
    checkpoint_every: int = Field(3_200_000, ge=1)  # transitions between checkpoints (a multiple of log_every)
    checkpoint_buffer: bool = True  # save the replay buffer (exact resume) or not (smaller, approximate resume)
    keep_checkpoints: int = Field(2, ge=1)
    #: stop after the vector step that passes this much wall time (with a last metrics row and a checkpoint;
    #: `--resume` continues); None: off
    max_seconds: float | None = Field(None, gt=0)
    seed: int = 4728
    device: str = Field("auto", pattern=r"^(auto|cpu|cuda(:\d+)?)$")  # "auto": cuda when available, else cpu
    #: PyTorch CPU threads (None: torch's default, one per core). On a CPU the simulator's threads share the
    #: cores with the learner's; oversubscribed, small matmuls slow down many-fold, so the tiny presets use 1
    torch_threads: int | None = Field(None, ge=1)
    tf32: bool = True  # TF32 matmuls on CUDA (the reference's setting)
    #: replay each gradient step as a recorded CUDA graph (one launch instead of thousands; numerically the
    #: eager step). Used on CUDA by a single process; data-parallel runs and CPUs step eagerly
    cuda_graphs: bool = True
    #: the networks' hidden layers in "bfloat16" (output layers, losses and optimizer state stay float32;
    #: docs/benchmarks.md gives the measured speed and the numerics check) or "float32"
    precision: Literal["float32", "bfloat16"] = "float32"
    #: compile the networks for the gradient steps (torch.compile: fused elementwise kernels; the first
    #: updates take minutes to compile). Acting and evaluation stay eager
    compile: bool = False
    #: enqueue a vector step's gradient steps before simulating it, so that a CPU simulator steps while the GPU
    #: learns (the updates then read the replay without that step's transitions: one vector step older). False:
    #: simulate, store, then update, the reference's order (nothing overlaps)
    overlap_collection: bool = True
    #: cap this process's PyTorch GPU memory (e.g. 24 to check that a preset fits a 24 GB card); the
    #: simulator's own buffers (MuJoCo-Warp) are allocated outside PyTorch and are not counted
    gpu_memory_gb: float | None = Field(None, gt=0)
    #: transitions between tracking evaluations of the training clips (0: off), run with the first log row at
    #: or after each multiple; each sets the clip sampler's priorities from the clips' EMD within each dataset
    eval_every: int = Field(3_200_000, ge=0)
    eval_segments: int = Field(1024, ge=1)  # at most this many 10 s segments (worlds), evenly spread
    prioritize: bool = True  # priority = 2^(2·clip(EMD, 0.5, 2)), the reference's "exp" mode
    #: data-parallel runs (docs/distributed.md): seconds any collective may wait before the job ends with an
    #: error; it must cover rank 0's longest solo stretch (evaluation plus checkpoint) while the others wait
    dist_timeout_s: float = Field(1800.0, gt=0)
    tensorboard: bool = True
    wandb: bool = False
    wandb_project: str = "ufo"

    @model_validator(mode="after")
    def _cadence(self) -> TrainConfig:
        if self.checkpoint_every % self.log_every:
            raise ValueError(f"checkpoint_every ({self.checkpoint_every}) must be a multiple of log_every "
                             f"({self.log_every}) so that a resumed run logs the same rows")
        return self


class RunConfig(StrictModel):
    algo: str
    robot: str
    preset: str
    data: str | None = None  # manifest path; None: the robot's embedded synthetic motions
    env: EnvConfig = EnvConfig()
    train: TrainConfig = TrainConfig()
    agent: dict[str, Any] = {}  # validated by the agent's own Config


def deep_merge(base: dict[str, Any], override: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in override.items():
        out[k] = deep_merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def parse_override(text: str) -> dict[str, Any]:
    """`section.key=value` → {"section": {"key": value}}; the value is read as JSON, else YAML, else a string
    (so `1e-4` is a float, `[1, 2]` a list, `true` a bool)."""
    if "=" not in text:
        raise ConfigError(f"--set expects key.path=value, got '{text}'", field=text)
    key, raw = text.split("=", 1)
    try:
        value = json.loads(raw)
    except json.JSONDecodeError:
        try:
            value = yaml.safe_load(raw)
        except yaml.YAMLError:
            value = raw
    return _nested(key.strip(), value)


def load_config_file(path: Path) -> dict[str, Any]:
    try:
        data = strict_yaml.load(path.read_text(), path)
    except (OSError, yaml.YAMLError) as exc:
        raise ConfigError(f"cannot read config: {exc}", source=path) from None
    if not isinstance(data, dict):
        raise ConfigError("a run config must be a mapping", source=path)
    return data


def resolve_run_config(*, algo: str, robot: str, preset: str, presets: dict[str, dict[str, Any]],
                       agent_config: type[StrictModel], data: str | None = None, config_file: Path | None = None,
                       sets: list[str] = (), flags: dict[str, Any] | None = None) -> RunConfig:
    """Defaults → preset → config file → `--set` overrides → flags; the agent section is validated by the
    agent's own config so an error names e.g. `agent.lr_f`."""
    if preset not in presets:
        raise ConfigError(f"unknown preset '{preset}' for algorithm '{algo}'; choose from {sorted(presets)}",
                          field="preset")
    names: dict[str, Any] = {"algo": algo, "robot": robot, "preset": preset}
    data_dict = deep_merge(names | {"data": data}, presets[preset])
    if config_file is not None:  # the names given here win over the file's (the caller took its defaults)
        file_data = load_config_file(config_file)
        if file_data.get("algo", algo) != algo and file_data.get("agent"):
            raise ConfigError(f"the file configures a '{file_data['algo']}' agent, not '{algo}': drop --algo to "
                              f"train {file_data['algo']}, or remove the file's agent section", field="algo",
                              source=config_file)
        data_dict = deep_merge(data_dict, file_data) | names
        if data is not None:
            data_dict["data"] = data
    for text in sets:
        data_dict = deep_merge(data_dict, parse_override(text))
    for key, value in (flags or {}).items():
        if value is not None:
            data_dict = deep_merge(data_dict, _nested(key, value))
    cfg = RunConfig.from_data(data_dict, source=config_file or "run config")
    try:
        agent = agent_config.from_data(cfg.agent)
    except ConfigError as exc:
        raise ConfigError(exc.message, field=f"agent.{exc.field}" if exc.field else "agent",
                          source=config_file or "run config") from None
    return cfg.model_copy(update={"agent": agent.model_dump(mode="json")})


def _nested(key: str, value: Any) -> dict[str, Any]:
    out: dict[str, Any] = {}
    node = out
    parts = key.split(".")
    for p in parts[:-1]:
        node = node.setdefault(p, {})
    node[parts[-1]] = value
    return out
