"""Kinematics of the MiniARM read from its MJCF, MMC and mink inverse kinematics, cell tables."""
