"""Environment configuration (strict pydantic). Defaults are the reference's (dossier section 3)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from ufo_core.config import StrictModel


class ObservationNoise(StrictModel):
    """Uniform noise U(−n, n) added to each term before scaling; off during evaluation unless asked."""

    enabled: bool = True
    base_ang_vel: float = Field(0.2, ge=0)
    projected_gravity: float = Field(0.05, ge=0)
    dof_pos: float = Field(0.01, ge=0)
    dof_vel: float = Field(0.5, ge=0)


class DomainRandomization(StrictModel):
    """Each term switchable. Pushes add a random root velocity at random intervals; the model terms are
    drawn once per world at start-up; the default-pose offset is redrawn at every reset."""

    push: bool = True
    push_interval_s: list[float] = Field([1.0, 3.0], min_length=2, max_length=2)
    push_lin_vel: float = Field(0.5, ge=0)  # m/s, x and y
    push_ang_vel: float = Field(0.5, ge=0)  # rad/s, roll, pitch, yaw
    com_offset: bool = True
    com_offset_m: float = Field(0.02, ge=0)  # x, y, z of the torso's centre of mass
    link_mass: bool = True
    link_mass_scale: list[float] = Field([0.95, 1.05], min_length=2, max_length=2)
    friction: bool = True
    friction_range: list[float] = Field([0.5, 1.25], min_length=2, max_length=2)
    default_pose_offset: bool = True
    default_pose_offset_rad: float = Field(0.02, ge=0)

    @classmethod
    def off(cls) -> DomainRandomization:
        return cls(push=False, com_offset=False, link_mass=False, friction=False, default_pose_offset=False)


class EnvConfig(StrictModel):
    num_envs: int = Field(1024, ge=1)
    backend: Literal["auto", "mujoco", "mujoco-warp"] = "auto"
    physics_hz: float = Field(200.0, gt=0)
    control_hz: float = Field(50.0, gt=0)
    episode_s: float = Field(10.0, gt=0)
    history_length: int = Field(4, ge=0)
    lie_down_prob: float = Field(0.3, ge=0, le=1)
    #: root height of a lying-down start as a fraction of the standing height (reference: 0.5 m on G1)
    lie_down_height_fraction: float = Field(0.64, gt=0)
    #: terminate an episode when the root falls below this fraction of the standing height (None: time-out only)
    fall_height_fraction: float | None = None
    noise: ObservationNoise = ObservationNoise()
    domain_rand: DomainRandomization = DomainRandomization()
    seed: int = 0
    #: control steps between simulator health checks (overflow, non-finite state); each check waits for the GPU
    check_every: int = Field(100, ge=1)
    threads: int | None = None  # CPU backend threads (default: all cores)
    #: training-model colliders: "fitted" primitives, or "capsules" only (faster in MuJoCo-Warp; docs/environment.md).
    #: Capsules by default: on the 40 LAFAN1 G1 clips 22.5 % of frames self-penetrate by > 1 cm with them, 31.7 %
    #: with fitted primitives, 19.2 % with the reference's capsule G1 (benchmarks/env_parity.py)
    colliders: Literal["fitted", "capsules"] = "capsules"
    #: joint torque limit: "dc-motor" (the reference's: the limit falls linearly from the effort limit at rest
    #: to 0 at the velocity limit when pushing along the motion) or "clamped" (the effort limit at any speed)
    actuator: Literal["dc-motor", "clamped"] = "dc-motor"
    #: the registered sampler (`ufo plugins`) that draws each reset's 10 s window; expert windows follow its
    #: probabilities. The core's "fixed-ratio" keeps the manifest's dataset shares, priorities within each
    sampler: str = Field("fixed-ratio", min_length=1)

    @property
    def decimation(self) -> int:
        ratio = self.physics_hz / self.control_hz
        if abs(ratio - round(ratio)) > 1e-9:
            raise ValueError(f"physics_hz {self.physics_hz} must be a multiple of control_hz {self.control_hz}")
        return round(ratio)

    @property
    def max_episode_steps(self) -> int:
        return round(self.episode_s * self.control_hz)
