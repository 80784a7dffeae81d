"""Entry point module. It implements no hook yet: `ufo plugins` lists the distribution as registering
nothing, which is the truth until the agent lands."""
