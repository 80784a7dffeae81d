"""The algorithm-agnostic off-policy trainer: replay, expert windows, latents, checkpoints, run logs."""
