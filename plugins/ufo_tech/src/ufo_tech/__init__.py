"""The TeCH agent plugin for ufo: a goal encoder φ whose latent distance follows temporal distance (TLDR's
constrained objective), and a z-conditioned policy trained on the goal-progress reward with a style
discriminator and an auxiliary critic. Public surface: `TeCHAgent`, `TeCHConfig`, `PRESETS`."""

__version__ = "0.1.0"
