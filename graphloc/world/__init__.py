"""The world: the line map and its file, the robot's motion, the scenario."""
