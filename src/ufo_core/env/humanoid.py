"""The vectorized humanoid environment (tensor API for the trainer).

One control step: the policy's action a ∈ [−1, 1]ⁿ becomes ã = clip·a (the processed action, observed as
`last_action`), the PD targets are q* = q_default + δ + s ⊙ ã (δ: randomised default-pose offset, s: the
spec's action scale), and the backend holds them for `decimation` physics steps. Episodes end by time-out
only, unless a fall height is configured; finished worlds are reset at once and the observation before the
reset is returned in `StepResult.final_observation`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ufo_core.env import observations as ob
from ufo_core.env import quat
from ufo_core.env.aux_terms import AUX_NAMES, AuxIndices, auxiliary_terms, soft_limits
from ufo_core.env.config import EnvConfig
from ufo_core.env.motion_states import MotionStates
from ufo_core.motion.library import LibraryClip, MotionLibrary
from ufo_core.robot.model import RobotModel
from ufo_core.sim.factory import make_backend
from ufo_core.sim.model_builder import build_sim_model


@dataclass
class StepResult:
    obs: dict[str, torch.Tensor]
    aux: dict[str, torch.Tensor]
    terminated: torch.Tensor  # (N,) bool
    truncated: torch.Tensor  # (N,) bool
    final_observation: dict[str, torch.Tensor] | None  # obs of the worlds that ended, before their reset
    contact_force: torch.Tensor  # (N, S, 3), bodies in env.sim.sensor_bodies


class HumanoidEnv:
    def __init__(self, robot: RobotModel, cfg: EnvConfig, library: MotionLibrary | None = None, *, backend=None,
                 sim=None, clips: list[LibraryClip] | None = None):
        """`clips`: the motion clips whose frames resets and reference observations index (`motions`); the
        library's training split by default. Evaluation passes the clips it scores, e.g. a test split."""
        self.cfg = cfg
        self.spec = robot.spec
        self.sim = sim or build_sim_model(robot, physics_hz=cfg.physics_hz, colliders=cfg.colliders,
                                              actuator=cfg.actuator)
        self.robot = RobotModel(spec=robot.spec, model=self.sim.model, mjcf_path=robot.mjcf_path)
        self.backend = backend or make_backend(self.sim, cfg.num_envs, cfg.backend, threads=cfg.threads)
        self.device = self.backend.device
        self.num_envs = cfg.num_envs
        self.decimation = cfg.decimation
        self.dt = 1.0 / cfg.control_hz
        self.generator = torch.Generator(device=self.device).manual_seed(cfg.seed)
        self._init_indices()
        self._init_buffers()
        self.library = library
        self.sampler = None
        if library is not None:
            self.sampler = (library.train_sampler(seed=cfg.seed, sampler=cfg.sampler) if clips is None
                            else library.sampler_over(clips, seed=cfg.seed, sampler=cfg.sampler))
            clips = library.split("train") if clips is None else clips
        self.clips = clips
        self.motions = MotionStates.from_clips(clips, self.device) if clips else None
        self._randomize_model()

    # ------------------------------------------------------------------ set-up
    def _init_indices(self) -> None:
        dev, spec, robot = self.device, self.spec, self.robot
        t = lambda x, dtype=torch.float32: torch.as_tensor(np.asarray(x), dtype=dtype, device=dev)  # noqa: E731
        self.qpos_addr = t(robot.qpos_addr, torch.long)
        self.dof_addr = t(robot.dof_addr, torch.long)
        self.default_pos = t(spec.default_pos)
        self.action_scale = t(spec.action_scale)
        self.default_qpos = t(robot.default_qpos())
        self.ext_parents = t([robot.body_index(e.parent) for e in spec.extended_bodies], torch.long)
        self.ext_offsets = t([e.offset for e in spec.extended_bodies]).reshape(-1, 3)
        kb = spec.key_bodies
        lo, hi = soft_limits(t(robot.joint_limits))
        feet = [spec.extended(b).parent if spec.extended(b) else b for b in (kb.left_foot, kb.right_foot)]
        self.aux_indices = AuxIndices(
            soft_lower=lo, soft_upper=hi, velocity_limit=t(spec.velocity_limit), effort_limit=t(spec.effort_limit),
            ankle_roll=t([spec.joint_names.index(j) for j in spec.ankle_roll_joints], torch.long),
            feet_bodies=t([robot.body_index(b) for b in feet], torch.long),
            feet_sensors=t([self.sim.contact_slot(b) for b in feet], torch.long),
            undesired_sensors=t([self.sim.contact_slot(b) for b in spec.undesired_contact_bodies], torch.long))
        self.torso_body = robot.body_index(spec.extended(kb.torso).parent if spec.extended(kb.torso) else kb.torso)

    def _init_buffers(self) -> None:
        n, N, dev = self.spec.num_joints, self.num_envs, self.device
        self.last_action = torch.zeros(N, n, device=dev)
        self.pose_offset = torch.zeros(N, n, device=dev)
        self.episode_step = torch.zeros(N, dtype=torch.long, device=dev)
        self.push_timer = torch.zeros(N, device=dev)
        self.steps_taken = 0
        dims = {"actions": n, "base_ang_vel": 3, "dof_pos": n, "dof_vel": n, "projected_gravity": 3}
        self.history = {k: torch.zeros(N, self.cfg.history_length, dims[k], device=dev) for k in ob.HISTORY_KEYS}

    def _uniform(self, shape, low: float, high: float) -> torch.Tensor:
        return low + (high - low) * torch.rand(shape, generator=self.generator, device=self.device)

    def _randomize_model(self) -> None:
        """Start-up randomisation of per-world model parameters (torso COM, link masses, friction).

        Friction, as the reference's (mjlab's geom_friction, absolute, axis 0): one uniform draw per world and
        robot geom. The training model's geoms have priority 0 (`build_sim_model`), so MuJoCo gives a
        robot-floor contact the larger of the geom's draw and the floor's 1.0: contacts stay in [1, 1.25]."""
        dr, N = self.cfg.domain_rand, self.num_envs
        if dr.com_offset:
            ipos = self.backend.model_field("body_ipos").to(self.device)
            ipos[:, self.torso_body + 1] += self._uniform((N, 3), -dr.com_offset_m, dr.com_offset_m)
            self.backend.set_model_field("body_ipos", ipos)
        if dr.link_mass:
            mass = self.backend.model_field("body_mass").to(self.device)
            mass[:, 1:] *= self._uniform((N, mass.shape[1] - 1), *dr.link_mass_scale)
            self.backend.set_model_field("body_mass", mass)
        if dr.friction:
            friction = self.backend.model_field("geom_friction").to(self.device)
            robot_geoms = torch.as_tensor(self.sim.model.geom_bodyid > 0, device=self.device)
            draw = self._uniform((N, int(robot_geoms.sum())), *dr.friction_range)
            friction[:, robot_geoms, 0] = draw.to(friction.dtype)
            self.backend.set_model_field("geom_friction", friction)

    # ------------------------------------------------------------------ API
    @property
    def observation_dims(self) -> dict[str, int]:
        return ob.observation_dims(self.spec.num_joints, self.cfg.history_length, len(self.robot.body_names))

    @property
    def aux_names(self) -> tuple[str, ...]:
        """Names of the auxiliary per-step terms in `StepResult.aux` (penalties are positive magnitudes)."""
        return AUX_NAMES

    def reset(self, ids: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """Reset worlds `ids` (all by default) and return the observation of every world; only the reset
        worlds' histories take in the new state."""
        ids = torch.arange(self.num_envs, device=self.device) if ids is None else ids.to(self.device)
        self._reset(ids)
        return self._observe(self.backend.state(), history_rows=ids)

    def observe(self) -> dict[str, torch.Tensor]:
        """The observation of the current state, leaving the history as it is (for inspection)."""
        return self._observe(self.backend.state(), history_rows=torch.zeros(0, dtype=torch.long, device=self.device))

    def step(self, action: torch.Tensor) -> StepResult:
        processed = (action.to(self.device).clamp(-1.0, 1.0) * self.spec.action.clip)
        target = self.default_pos + self.pose_offset + self.action_scale * processed
        self.backend.step(target, self.decimation)
        self.steps_taken += 1
        if self.steps_taken % self.cfg.check_every == 0:
            self.backend.check()
        self._push()
        state = self.backend.state()
        bodies = self._bodies(state)
        aux = auxiliary_terms(self.aux_indices, dof_pos=state.qpos[:, self.qpos_addr],
                              dof_vel=state.qvel[:, self.dof_addr], torque=state.actuator_force,
                              action=processed, last_action=self.last_action, body_quat=bodies[1],
                              body_lin_vel=bodies[2], contact_force=state.contact_force)
        self.last_action = processed
        self.episode_step += 1
        truncated = self.episode_step >= self.cfg.max_episode_steps
        terminated = torch.zeros_like(truncated)
        if self.cfg.fall_height_fraction is not None:
            terminated = state.qpos[:, 2] < self.cfg.fall_height_fraction * self.spec.standing_height
        obs = self._observe(state)
        done = torch.nonzero(terminated | truncated).flatten()
        final = None
        if done.numel():
            final = {k: v[done].clone() for k, v in obs.items()}
            self._reset(done)
            fresh = self._observe(self.backend.state(), history_rows=done)
            for k in obs:
                obs[k][done] = fresh[k][done]
        return StepResult(obs=obs, aux=aux, terminated=terminated, truncated=truncated, final_observation=final,
                          contact_force=state.contact_force)

    def state_dict(self) -> dict:
        """Everything a resumed run needs to step on exactly as before: every world's simulator state and
        domain-randomisation draws, the episode buffers, the random streams and the clip sampler."""
        return {"sim": self.backend.snapshot(), "last_action": self.last_action.clone(),
                "pose_offset": self.pose_offset.clone(), "episode_step": self.episode_step.clone(),
                "push_timer": self.push_timer.clone(), "steps_taken": self.steps_taken,
                "history": {k: v.clone() for k, v in self.history.items()},
                "generator": self.generator.get_state(),
                "sampler": self.sampler.state_dict() if self.sampler else None}

    def load_state_dict(self, state: dict) -> None:
        if state["last_action"].shape != self.last_action.shape:
            raise ValueError(f"environment state is for {tuple(state['last_action'].shape)} (worlds, joints), this "
                             f"environment has {tuple(self.last_action.shape)}: resume with the run's --num-envs")
        self.backend.restore(state["sim"])
        for name in ("last_action", "pose_offset", "episode_step", "push_timer"):
            getattr(self, name).copy_(state[name])
        for k, v in state["history"].items():
            self.history[k].copy_(v)
        self.steps_taken = int(state["steps_taken"])
        self.generator.set_state(state["generator"].cpu() if self.device.type == "cpu" else state["generator"])
        if self.sampler and state["sampler"] is not None:
            self.sampler.load_state_dict(state["sampler"])

    # ------------------------------------------------------------------ internals
    def reset_to(self, ids: torch.Tensor, flat_index: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """Reset worlds `ids` to given motion frames (flat indices into `motions`), or to the default standing
        pose when `flat_index` is None, never lying down; returns every world's observation. Evaluation and
        prompting start their episodes this way (domain randomisation applies as configured)."""
        ids = ids.to(self.device)
        qpos, qvel = self._default_state(ids.numel())
        if flat_index is not None:
            self._frame_state(qpos, qvel, flat_index.to(self.device))
        self._start_episodes(ids, qpos, qvel)
        return self._observe(self.backend.state(), history_rows=ids)

    def _default_state(self, n: int) -> tuple[torch.Tensor, torch.Tensor]:
        return self.default_qpos.expand(n, -1).clone(), torch.zeros(n, self.sim.model.nv, device=self.device)

    def frame_qpos(self, f: torch.Tensor) -> torch.Tensor:
        """Generalised positions (…, nq) of motion frames `f` (flat indices into `motions`) in the model's
        qpos layout: reset states, and the reference that evaluation scores and renders."""
        m = self.motions
        qpos = self.default_qpos.expand(*f.shape, -1).clone()
        qpos[..., :3], qpos[..., 3:7] = m.root_pos[f], m.root_quat[f]
        qpos[..., self.qpos_addr] = m.joint_pos[f]
        return qpos

    def _frame_state(self, qpos: torch.Tensor, qvel: torch.Tensor, f: torch.Tensor) -> None:
        """Write motion frames `f` into the (k, nq) / (k, nv) state rows."""
        m = self.motions
        qpos[:] = self.frame_qpos(f)
        qvel[:, :3] = m.root_lin_vel[f]
        qvel[:, 3:6] = quat.rotate_inverse(m.root_quat[f], m.root_ang_vel[f])  # free joint: local frame
        qvel[:, self.dof_addr] = m.joint_vel[f]

    def _reset(self, ids: torch.Tensor) -> None:
        """Start worlds `ids` from motion frames: the sampler draws a 10 s window per world (fixed dataset
        ratio, priority within), the frame is uniform inside it (the reference's draw, whose motions were
        such windows). A share `lie_down_prob` of them is laid down (`_lie_down`)."""
        n_ids = ids.numel()
        qpos, qvel = self._default_state(n_ids)
        if self.motions is not None:
            windows = torch.as_tensor(self.sampler.sample(n_ids), device=self.device)
            u = torch.rand(n_ids, generator=self.generator, device=self.device)
            flat = self.motions.flat_index(*self.motions.window_frames(windows, u))
            self._frame_state(qpos, qvel, flat)
            lying = torch.rand(n_ids, generator=self.generator, device=self.device) < self.cfg.lie_down_prob
            if lying.any():
                self._lie_down(qpos, qvel, lying, flat)
        self._start_episodes(ids, qpos, qvel)

    def _lie_down(self, qpos: torch.Tensor, qvel: torch.Tensor, lying: torch.Tensor, flat: torch.Tensor) -> None:
        """The reference's fall states: the root at `lie_down_height_fraction` of the standing height and
        turned by 90° about the world x axis, one sign (±) for every lying world of this reset call; joints,
        and the root's world-frame linear and angular velocities, stay the frame's."""
        sign = torch.where(torch.rand(1, generator=self.generator, device=self.device) < 0.5, -1.0, 1.0)
        tilt = quat.about_x(sign * torch.pi / 2)  # (1, 4)
        rows = torch.nonzero(lying).flatten()
        qpos[rows, 3:7] = quat.multiply(tilt.expand(rows.numel(), 4), qpos[rows, 3:7])
        qpos[rows, 2] = self.cfg.lie_down_height_fraction * self.spec.standing_height
        # the free joint's angular velocity is in the root frame: re-express the frame's world ω in the new one
        qvel[rows, 3:6] = quat.rotate_inverse(qpos[rows, 3:7], self.motions.root_ang_vel[flat[rows]])

    def _start_episodes(self, ids: torch.Tensor, qpos: torch.Tensor, qvel: torch.Tensor) -> None:
        n_ids = ids.numel()
        self.backend.set_state(ids, qpos, qvel)
        dr = self.cfg.domain_rand
        self.pose_offset[ids] = (self._uniform((n_ids, self.spec.num_joints), -dr.default_pose_offset_rad,
                                               dr.default_pose_offset_rad) if dr.default_pose_offset else 0.0)
        self.last_action[ids] = 0.0
        self.episode_step[ids] = 0
        self.push_timer[ids] = self._uniform((n_ids,), *dr.push_interval_s)
        for buf in self.history.values():
            buf[ids] = 0.0

    def _push(self) -> None:
        dr = self.cfg.domain_rand
        if not dr.push:
            return
        self.push_timer -= self.dt
        ids = torch.nonzero(self.push_timer <= 0).flatten()
        if ids.numel() == 0:
            return
        delta = torch.zeros(ids.numel(), self.sim.model.nv, device=self.device)
        delta[:, :2] = self._uniform((ids.numel(), 2), -dr.push_lin_vel, dr.push_lin_vel)
        delta[:, 3:6] = self._uniform((ids.numel(), 3), -dr.push_ang_vel, dr.push_ang_vel)
        self.backend.add_velocity(ids, delta)
        self.push_timer[ids] = self._uniform((ids.numel(),), *dr.push_interval_s)

    def _bodies(self, state):
        return ob.extend_bodies(state.body_pos, state.body_quat, state.body_lin_vel, state.body_ang_vel,
                                self.ext_parents, self.ext_offsets)

    def _observe(self, state, *, history_rows: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """Observations of every world; the current terms then enter the history of `history_rows` (all
        worlds by default), so that a world reset inside `step` starts its history like `reset` does."""
        dof_pos = state.qpos[:, self.qpos_addr]
        terms = ob.proprio_terms(dof_pos - self.default_pos - self.pose_offset, state.qvel[:, self.dof_addr],
                                 state.qpos[:, 3:7], state.qvel[:, 3:6])
        noise = self.cfg.noise
        if noise.enabled:
            terms = {k: v + self._uniform(v.shape, -getattr(noise, k), getattr(noise, k)) for k, v in terms.items()}
        current = {**terms, "base_ang_vel": ob.ANG_VEL_SCALE * terms["base_ang_vel"], "actions": self.last_action}
        history = torch.cat([self.history[k].flatten(1) for k in ob.HISTORY_KEYS], dim=-1)
        if self.cfg.history_length:
            rows = slice(None) if history_rows is None else history_rows
            for k in ob.HISTORY_KEYS:
                buf = self.history[k]
                buf[rows] = torch.cat([current[k][rows, None], buf[rows, :-1]], dim=1)
        return {"state": ob.state_vector(terms), "last_action": self.last_action.clone(), "history_actor": history,
                "privileged_state": ob.privileged_state(*self._bodies(state))}

    def reference_observations(self, flat_index: torch.Tensor, *, still: bool = False) -> dict[str, torch.Tensor]:
        """Observations of motion frames in the env layout: expert batches and inference targets
        (`MotionStates.observations`)."""
        return self.motions.observations(flat_index, self.default_pos, still=still)
