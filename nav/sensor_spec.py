"""Sensor datasheets ("grades"), loaded from nav/grades.toml into SI once.

The file's top-level tables are the accelerometer grades (SensorSpec, the GF array's and
the reference IMU's accelerometers); its [gyro] table holds the gyro grades (GyroSpec, the
reference IMU's gyros), so grades() reads exactly what it read before gyros existed.
A grade table's figures are datasheet keys (ACCEL_KEYS, GYRO_KEYS); a flight profile's
[imu.sensor] and [imu.gyro_sensor] take the same keys to put figures of their own in a
grade's place (datasheet() reads them, with_figures() applies them).
"""
import math
from dataclasses import dataclass, replace
from functools import cache
from pathlib import Path

from .tomlconfig import REQUIRED, ConfigError, Table, read_toml

G0 = 9.80665                    # m/s^2 per g, for datasheet units
GRADES_FILE = Path(__file__).with_name("grades.toml")
GYRO_TABLE = "gyro"             # the table of gyro grades; every other table is an accelerometer's
DPH = math.pi / 180 / 3600      # rad/s per deg/h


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

    @property
    def bias_walk_psd(self):
        """(m/s^2)^2/s: the bias instability as the filter's random walk (bias_walk_psd)."""
        return bias_walk_psd(self.bias_instability_mps2, self.bias_correlation_s)


@dataclass(frozen=True)
class GyroSpec:
    """1-sigma gyro errors per axis, SI; the same error model as the accelerometers'
    (turn-on bias, scale factor, white noise, Gauss-Markov bias instability)."""
    name: str
    description: str
    bias_radps: float                   # turn-on bias
    scale_factor: float                 # dimensionless
    noise_density: float                # white rate noise, one-sided density (rad/s)/sqrt(Hz):
                                        # angle random walk ARW = noise_density / sqrt(2)
    bias_instability_radps: float       # first-order Gauss-Markov bias, steady-state sigma
    bias_correlation_s: float

    @property
    def bias_walk_psd(self):
        """(rad/s)^2/s: the bias instability as the filter's random walk (bias_walk_psd)."""
        return bias_walk_psd(self.bias_instability_radps, self.bias_correlation_s)


def bias_walk_psd(sigma, tau):
    """The PSD of the random walk a filter models a Gauss-Markov bias (steady-state sigma,
    correlation time tau) with: its driving noise, 2 sigma^2 / tau. Over t << tau the two
    grow alike (variance 2 sigma^2 t / tau); beyond, the walk's variance exceeds the
    Gauss-Markov's bound sigma^2, the conservative side. (A first-order Gauss-Markov state
    would decay the turn-on bias lumped into the same state with it.)"""
    return 2 * sigma ** 2 / tau


# datasheet key -> (spec field, datasheet unit to SI, default in a grade table); the
# conversions are written as they always were, so the grades' SI figures keep their bits
ACCEL_KEYS = {
    "bias_ug": ("bias_mps2", lambda x: x * 1e-6 * G0, REQUIRED),
    "scale_factor_ppm": ("scale_factor", lambda x: x * 1e-6, REQUIRED),
    "noise_density_ug_rthz": ("noise_density", lambda x: x * 1e-6 * G0, REQUIRED),
    "bias_instability_ug": ("bias_instability_mps2", lambda x: x * 1e-6 * G0, 0.0),
    "bias_tau_s": ("bias_correlation_s", float, 100.0),
}
GYRO_KEYS = {
    "bias_dph": ("bias_radps", lambda x: x * DPH, REQUIRED),
    "scale_factor_ppm": ("scale_factor", lambda x: x * 1e-6, REQUIRED),
    "noise_density_dps_rthz": ("noise_density", math.radians, REQUIRED),
    "bias_instability_dph": ("bias_instability_radps", lambda x: x * DPH, 0.0),
    "bias_tau_s": ("bias_correlation_s", float, 100.0),
}


def datasheet(t, keys, complete=False):
    """{spec field: SI value} of the datasheet figures (keys: ACCEL_KEYS or GYRO_KEYS) in
    Table t, each checked (>= 0; a correlation time > 0). complete: t is a grade, every
    figure there or defaulted; else only those t holds (a profile's, in a grade's place)."""
    out = {}
    for key, (field, to_si, default) in keys.items():
        if key == "bias_tau_s":
            value = t.get(key, float, "a correlation time in s, > 0", lambda x: x > 0,
                          default if complete else None)
        else:
            value = t.get(key, float, "a number >= 0", lambda x: x >= 0,
                          default if complete else None)
        if value is not None:
            out[field] = to_si(value)
    return out


def with_figures(spec, figures):
    """spec with the figures ((field, SI value) pairs, as datasheet() gives) in place of its
    own; spec itself when there are none."""
    return replace(spec, **dict(figures)) if figures else spec


def _grade_tables(top, keys):
    """(name, Table) of each grade table of `top` (a Table of named sub-tables)."""
    return [(name, top.table(name, ("description", *keys))) for name in top.data]


def _top():
    return Table(read_toml(GRADES_FILE), GRADES_FILE, None)


def _description(t):
    return t.get("description", str, "a string", default="")


@cache
def grades():
    """{name: SensorSpec} of the accelerometer grades in grades.toml."""
    top = _top()
    accel = Table({k: v for k, v in top.data.items() if k != GYRO_TABLE}, GRADES_FILE, None)
    return {name: SensorSpec(name, _description(t), **datasheet(t, ACCEL_KEYS, complete=True))
            for name, t in _grade_tables(accel, ACCEL_KEYS)}


@cache
def gyro_grades():
    """{name: GyroSpec} of the gyro grades, grades.toml's [gyro.<name>] tables."""
    return {name: GyroSpec(name, _description(t), **datasheet(t, GYRO_KEYS, complete=True))
            for name, t in _grade_tables(_top().table(GYRO_TABLE, None), GYRO_KEYS)}


def _pick(table, name, what):
    if name not in table:
        raise ConfigError(f"unknown {what} grade {name!r}; expected one of {sorted(table)} "
                          f"(defined in {GRADES_FILE})")
    return table[name]


def grade(name):
    return _pick(grades(), name, "sensor")


def gyro_grade(name):
    return _pick(gyro_grades(), name, "gyro")
