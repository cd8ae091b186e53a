"""The cell model's run: a scene from a resolved config, the simulation, what a modeller reads off it."""
