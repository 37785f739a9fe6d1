"""The bench: JSBSim flight truth, the gyro-free IMU and GPS it produces, and publishers.

Frames, names and units follow the conventions stated in the `nav` package docstring.
"""
import nav  # noqa: F401 (first: it sets up the process's numerics before numpy loads)
