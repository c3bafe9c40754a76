"""The checkerboard task and its learners, in plain numpy (no MuJoCo, no hardware)."""
