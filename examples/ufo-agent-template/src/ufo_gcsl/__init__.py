"""GCSL for ufo: goal-conditioned supervised learning (hindsight behaviour cloning), a template for a
third-party algorithm plugin. Public surface: `ufo_gcsl.agent.GCSLAgent`, `ufo_gcsl.config.GCSLConfig`."""
