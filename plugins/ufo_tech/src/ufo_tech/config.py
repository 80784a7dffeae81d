"""TeCH agent configuration and its presets.

`paper` is the reference's TeCH (`tldr_dist_aux`, dossier 2.5) number for number: a goal encoder φ with B's
architecture (256 × 1, on [state, privileged_state]) and no forward map; actor, critic, auxiliary critic and
discriminator as in FB's paper preset (≈305 M trainable parameters); 128 gradient steps per 1024 transitions.

What differs from the reference, on purpose (dossier section 10):

* The auxiliary critic's target is soft-updated like the critic's (item 1: the reference never updated it).
* log λ, the dual variable, is a parameter of the agent's networks: it is checkpointed and restored with its
  Adam state (item 2: the reference reset λ to its initial value on resume but restored its Adam moments).
* No discriminator term in the actor loss (item 4). The reference's −reg_coeff_disc·|Q|·mean(logit D(s, z))
  (reg_coeff_disc = 0.03) does not depend on the action, so its gradient for the actor is exactly zero: it only
  shifted the loss value. Giving it a gradient would take a critic of the discriminator reward (FB-CPR's), but
  the critic here already learns the value of `disc_reward_coef`·logit D (0.5) as part of its reward, so that
  critic would count style twice. Style regularisation therefore comes through the critic reward alone, which is
  what the reference trained too; there is no `reg_coeff_disc` field (a config that sets it is rejected).
* Normalizer statistics come from rollout observations only (train s and s'), like FB (item 11). The reference
  also fed expert s and s': expert frames have last_action = 0 (and no observation noise), which pulls the
  last_action mean to 0 and inflates its variance, and the actor is deployed on rollout-like inputs, so the
  normalizer should describe those. Expert observations are normalised with the same statistics.
* Reward prompting is FB's: `infer_reward` raises (item 3: the reference returned φ of every sample).

Options beyond the reference (the TeCH issue, items 3-5):

* `latent_geometry`: "sphere" (reference, `paper`) projects φ onto the sphere of radius √d and constrains the
  mean over dims of the squared one-step change to ≤ 1, i.e. ||Δφ||² ≤ d: one step may cross half the sphere's
  diameter, so latent distance saturates after about two steps. "free" is TLDR's unprojected form: no
  projection, ||φ(s') − φ(s)||² ≤ 1 (slack c = 1 − ||Δφ||²), so a distance of k means ≥ k steps. Random latents
  of the z mixture are sphere points of radius √d in both geometries.
* `pseudo_goals`: "in_batch" (reference) pairs (s_i, s'_i) with g_i = s'_{i−1}, another sample's next state, i.e.
  a random buffer state; "future" uses s_{t+k} of the same episode, k ≥ 1 geometric with mean `future_mean`
  (cut at the episode's last stored step).
* Tracking inference: z_t = Σ_{k=0}^{H} w_k φ(s_{t+k}), w_k ∝ γ_w^k, Σ w = 1 (H = `tracking_horizon`,
  γ_w = `tracking_discount`; frames past the end repeat the last one), projected in the sphere geometry. The
  defaults H = 7, γ_w = 1 make it the uniform mean over 8 frames, the window (`seq_length`) of the expert latents
  the policy is trained on. Expert-tracking rollouts use the same latents.

The TE-only pretraining phase is counted in env steps through the replay buffer: an update is TE-only while
`len(replay)` (transitions stored) is below `te_pretrain_env_steps`. Before the buffer is full that is the number
of env steps collected (the reference's count on one GPU), it needs no contract beyond `update(replay)`, and it
is part of the checkpoint with the buffer. Once RL updates have started the agent remembers it (checkpointed),
so a shrinking count (a resume without the replay buffer) does not restart pretraining. A threshold above the
buffer capacity is an error, since `len(replay)` never reaches it.
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import Field

from ufo_core.nn.config import EncoderConfig, LatentAgentConfig, small_networks


class TeCHConfig(LatentAgentConfig):
    latent_geometry: Literal["sphere", "free"] = "sphere"
    goal_encoder: EncoderConfig = EncoderConfig()  # φ; projected onto the √z_dim sphere in the sphere geometry

    lr_goal_encoder: float = Field(8e-7, gt=0)
    lr_actor: float = Field(5e-5, gt=0)
    lr_critic: float = Field(5e-5, gt=0)
    lr_aux_critic: float = Field(2e-5, gt=0)
    lr_discriminator: float = Field(2e-6, gt=0)
    lr_dual: float = Field(4e-5, gt=0)

    # temporal-distance (TE) representation
    pseudo_goals: Literal["in_batch", "future"] = "in_batch"
    future_mean: float = Field(10.0, ge=1)  # mean offset k of "future" pseudo-goals (k = 1: the next state)
    te_pretrain_env_steps: int = Field(200_000, ge=0)  # TE-only updates while len(replay) is below this; 0: none
    te_during_rl: bool = True  # keep training φ (and λ) after pretraining; false: φ is frozen then
    te_scale: float = Field(500.0, gt=0)  # S of −softplus_β(S − d): distances saturate near S
    te_beta: float = Field(0.01, gt=0)  # β of softplus_β(x) = log(1 + e^{βx}) / β
    dual_reg: bool = True  # learn λ; false: λ stays at dual_lam_init
    dual_lam_init: float = Field(3000.0, gt=0)
    dual_slack: float = Field(1.0, gt=0)  # c = min(c, dual_slack); 1.0 (the reference) never binds, TLDR used 1e-3

    # critics and actor
    progress_reward_scale: float = Field(1.0, gt=0)  # r = scale·(||z − φ(s)|| − ||z − φ(s')||) + coef·logit D
    disc_reward_coef: float = Field(0.5, ge=0)  # 0 turns the discriminator off
    reg_coeff_aux: float = Field(0.01, ge=0)  # λ_aux of the aux critic in the actor loss; 0 turns it off

    # latents
    relabel_ratio: float = Field(0.4, ge=0, le=1)
    tracking_horizon: int = Field(7, ge=0)  # H: tracking latents look at frames t .. t+H
    tracking_discount: float = Field(1.0, gt=0, le=1)  # γ_w of the tracking weights

    update_z_every_step: int = Field(10, ge=1)


#: Each preset is a partial run config: the agent's section and the trainer schedule it was tuned with.
PRESETS: dict[str, dict[str, Any]] = {
    # The reference's numbers (dossier 2.5, 1.4), one GPU with 1024 worlds: 128 updates per 1024 transitions.
    "paper": {"agent": {}, "env": {"num_envs": 1024},
              "train": {"num_updates": 128, "update_every": 1024, "seed_steps": 10_240,
                        "buffer_size": 5_120_000}},
    # The paper networks and schedule in 24 GB of GPU memory: as FB's 24gb, the replay buffer is what does not
    # fit (5.12 M transitions ≈ 25 GB in float32); 2 M in bfloat16 ≈ 5 GB. The networks (no forward map), their
    # targets and Adam states take ≈ 5 GB (estimated from the parameter count, not measured).
    "24gb": {"agent": {}, "env": {"num_envs": 1024},
             "train": {"num_updates": 128, "update_every": 1024, "seed_steps": 10_240, "buffer_size": 2_000_000,
                       "buffer_dtype": "bfloat16"}},
    # CPU in minutes: small networks, 16 worlds, a short TE-only phase (until the buffer holds 4096 transitions)
    # and learning rates raised for a run of ~600 updates. A quarter of the paper's update-to-data ratio (8 per
    # 256 transitions, vs 32): an RL update at this size took ≈ 0.3 s on a busy CPU core, so the paper's ratio
    # would make the 20k-step run ≈ 15 minutes. A 1024-step seed phase, so that a 2048-step smoke run trains.
    "tiny": {"agent": {**small_networks(256, 2, 128, 256, 2, ensembles=("critic", "aux_critic"),
                                        encoder="goal_encoder"), "z_dim": 32, "batch_size": 256,
                       "te_pretrain_env_steps": 4_096, "rollout_expert_length": 100, "z_buffer_size": 1024,
                       "lr_goal_encoder": 1e-4, "lr_actor": 3e-4, "lr_critic": 3e-4, "lr_aux_critic": 3e-4,
                       "lr_discriminator": 1e-4, "lr_dual": 1e-3},
             "env": {"num_envs": 16, "threads": 2},
             "train": {"env_steps": 20_000, "seed_steps": 1_024, "update_every": 256, "num_updates": 8,
                       "buffer_size": 20_000, "log_every": 1_024, "checkpoint_every": 10_240,
                       "eval_every": 10_240, "eval_segments": 64, "torch_threads": 1}},
}
