"""The vectorized humanoid environment: any RobotSpec, any backend, observations for any agent."""
