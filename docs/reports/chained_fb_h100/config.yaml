algo: fb
robot: g1
preset: paper
data: /tmp/ufo-chain-fb/lafan1.yaml
env:
  num_envs: 1024
  backend: mujoco
  physics_hz: 200.0
  control_hz: 50.0
  episode_s: 10.0
  history_length: 4
  lie_down_prob: 0.3
  lie_down_height_fraction: 0.64
  fall_height_fraction: null
  noise:
    enabled: true
    base_ang_vel: 0.2
    projected_gravity: 0.05
    dof_pos: 0.01
    dof_vel: 0.5
  domain_rand:
    push: true
    push_interval_s:
    - 1.0
    - 3.0
    push_lin_vel: 0.5
    push_ang_vel: 0.5
    com_offset: true
    com_offset_m: 0.02
    link_mass: true
    link_mass_scale:
    - 0.95
    - 1.05
    friction: true
    friction_range:
    - 0.5
    - 1.25
    default_pose_offset: true
    default_pose_offset_rad: 0.02
  seed: 0
  check_every: 100
  threads: null
  colliders: capsules
  actuator: dc-motor
train:
  env_steps: 102400000
  seed_steps: 10240
  update_every: 1024
  num_updates: 16
  buffer_size: 5120000
  buffer_gb: null
  buffer_dtype: float32
  log_every: 10240
  checkpoint_every: 102400000
  checkpoint_buffer: true
  keep_checkpoints: 1
  max_seconds: 110.0
  seed: 4728
  device: auto
  torch_threads: null
  tf32: true
  cuda_graphs: true
  precision: bfloat16
  compile: false
  gpu_memory_gb: null
  eval_every: 131072
  eval_segments: 256
  prioritize: true
  dist_timeout_s: 1800.0
  tensorboard: false
  wandb: false
  wandb_project: ufo
agent:
  z_dim: 256
  actor:
    hidden: 2048
    depth: 6
    embed_depth: 2
    keys:
    - state
    - last_action
    - history_actor
  critic:
    hidden: 2048
    depth: 6
    embed_depth: 6
    ensemble: 2
    keys:
    - state
    - privileged_state
    - last_action
    - history_actor
  aux_critic:
    hidden: 2048
    depth: 6
    embed_depth: 6
    ensemble: 2
    keys:
    - state
    - privileged_state
    - last_action
    - history_actor
  discriminator:
    hidden: 1024
    hidden_layers: 3
    keys:
    - state
    - privileged_state
  normalizer_momentum: 0.01
  batch_size: 1024
  discount: 0.98
  lr_actor: 0.0003
  lr_critic: 0.0003
  lr_aux_critic: 0.0003
  lr_discriminator: 1.0e-05
  clip_grad_norm: 0.0
  critic_target_tau: 0.005
  actor_pessimism: 0.5
  critic_pessimism: 0.5
  aux_critic_pessimism: 0.5
  actor_std: 0.05
  stddev_clip: 0.3
  train_goal_ratio: 0.2
  expert_asm_ratio: 0.6
  relabel_ratio: 0.8
  seq_length: 8
  use_mix_rollout: true
  update_z_every_step: 100
  z_buffer_size: 8192
  rollout_expert_trajectories: true
  rollout_expert_length: 250
  rollout_expert_fraction: 0.5
  grad_penalty: 10.0
  reg_coeff_aux: 0.02
  scale_reg: true
  aux_reward_scaling:
    action_rate: -0.1
    feet_ori: -0.4
    ankle_roll: -4.0
    limits_dof_pos: -10.0
    slippage: -2.0
    undesired_contact: -1.0
    torques: 0.0
    limits_torque: 0.0
  aux_reward_tau: 0.99
  forward:
    hidden: 2048
    depth: 6
    embed_depth: 6
    ensemble: 2
    keys:
    - state
    - privileged_state
    - last_action
    - history_actor
  backward:
    hidden: 256
    hidden_layers: 1
    keys:
    - state
    - privileged_state
  lr_f: 0.0003
  lr_b: 1.0e-05
  fb_target_tau: 0.01
  ortho_coef: 100.0
  fb_pessimism: 0.0
  reg_coeff: 0.05
  inference_batch_size: 500000
