"""What agents share and the trainer does not need: the latent actor-critic, latent schedules, CUDA-graph steps."""
