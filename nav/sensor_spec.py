"""Accelerometer datasheets ("grades"), loaded from nav/grades.toml into SI once."""
from dataclasses import dataclass
from functools import cache
from pathlib import Path

from .tomlconfig import REQUIRED, ConfigError, read_toml, take

G0 = 9.80665                    # m/s^2 per g, for datasheet units
GRADES_FILE = Path(__file__).with_name("grades.toml")


@dataclass(frozen=True)
class SensorSpec:
    """1-sigma accelerometer errors of eq. (36), per sensor, SI."""
    name: str
    description: str
    bias_mps2: float                    # turn-on bias dbr_j
    scale_factor: float                 # dsr_j (dimensionless)
    noise_density: float                # war_j white noise, one-sided density (m/s^2)/sqrt(Hz)
    bias_instability_mps2: float        # first-order Gauss-Markov bias, steady-state sigma
    bias_correlation_s: float


_SPEC = {
    "description": (str, ""),
    "bias_ug": (float, REQUIRED),
    "scale_factor_ppm": (float, REQUIRED),
    "noise_ug_per_rthz": (float, REQUIRED),
    "bias_instability_ug": (float, 0.0),
    "bias_correlation_s": (float, 100.0),
}


@cache
def grades():
    """{name: SensorSpec} from grades.toml."""
    raw = read_toml(GRADES_FILE)
    out = {}
    for name, table in raw.items():
        where = f"{GRADES_FILE}: [{name}]"
        if not isinstance(table, dict):
            raise ConfigError(f"{where}: expected a table")
        t = take(table, _SPEC, where)
        for key in ("bias_ug", "scale_factor_ppm", "noise_ug_per_rthz", "bias_instability_ug"):
            if t[key] < 0:
                raise ConfigError(f"{where}: key {key!r} must be >= 0, got {t[key]}")
        if not t["bias_correlation_s"] > 0:
            raise ConfigError(f"{where}: key 'bias_correlation_s' must be > 0")
        out[name] = SensorSpec(name, t["description"], t["bias_ug"] * 1e-6 * G0,
                               t["scale_factor_ppm"] * 1e-6, t["noise_ug_per_rthz"] * 1e-6 * G0,
                               t["bias_instability_ug"] * 1e-6 * G0, t["bias_correlation_s"])
    return out


def grade(name):
    g = grades()
    if name not in g:
        raise ConfigError(f"unknown sensor grade {name!r}; expected one of {sorted(g)} "
                          f"(defined in {GRADES_FILE})")
    return g[name]
