"""Unit conversions used at the edges only (TOML profiles, JSBSim's imperial properties)."""
import math

FT = 0.3048                 # m per foot
KT = 1852.0 / 3600.0        # m/s per knot
DEG = math.pi / 180.0       # rad per degree
UG = 9.80665e-6             # m/s^2 per micro-g (standard gravity 9.80665 m/s^2)
