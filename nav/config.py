"""Filter configuration: NavConfig, loaded from TOML in human units and converted once.

whole_ratio is the one test of a whole multiple (epochs per output, samples per epoch,
IMU samples per fix, ...), for the bench's checks as for the filter's."""
import math
from dataclasses import dataclass, replace
from pathlib import Path

from .sensor_spec import G0, GyroSpec, SensorSpec, grade
from .tomlconfig import ConfigError, Table, read_toml

DEFAULTS_FILE = Path(__file__).with_name("defaults.toml")
MODES = ("fixed-wing", "paper")
# epochs of INS history the filter keeps for fixes that arrive late: the current one and
# HISTORY_EPOCHS - 1 back (so the longest latency it can take, in epochs)
HISTORY_EPOCHS = 64


@dataclass(frozen=True)
class NavConfig:
    mode: str                           # "fixed-wing" or "paper"
    epoch_s: float                      # covariance / pseudo-measurement interval (s)
    output_rate_hz: float
    sensor: SensorSpec                  # the accelerometer datasheet (its grade)
    sigma_velocity_mps: float
    sigma_heading_rad: float
    sigma_rate_radps: float
    air_start_sigma_tilt_rad: float
    air_start_sigma_heading_rad: float
    air_start_sigma_rate_radps: float
    lateral_velocity_sigma_mps: float
    lateral_velocity_correlation_s: float
    lateral_velocity_trim_sigma_mps: float
    lateral_velocity_trim_correlation_s: float
    lateral_velocity_side_force_s: float    # sideslip (m/s) per lateral specific force (m/s^2)
    lateral_velocity_side_force_trim_s: float   # its trim's averaging time (0: no trim)
    linear_range_rad: float             # the attitude sigma the linear error model holds to
    zupt_sigma_mps: float
    zero_rate_sigma_radps: float
    motion_threshold_mps2: float
    realign_after_rejections: int
    realign_min_speed_mps: float
    realign_sigma_heading_rad: float
    realign_sigma_rate_radps: float
    max_track_angle_rad: float          # body x axis to velocity over ground, airborne
    realign_specific_force_tolerance_mps2: float
    gps_gate_probability: float
    divergence_window_fixes: int
    divergence_nis_factor: float
    divergence_rejections: int
    alignment_s: float | None = None            # ground start: parked alignment phase
    initial_bias_sigma_mps2: float | None = None  # air start: stated bias knowledge
    gyro: GyroSpec | None = None        # the gyro datasheet: the gyro INS's (nav.gyro_ins)

    @property
    def epochs_per_output(self):
        """Epochs per nav output (a whole number: checked at load)."""
        return whole_ratio(1 / self.output_rate_hz, self.epoch_s)

    @property
    def initial_bias_sigma(self):
        """1-sigma of the initial bias estimate (m/s^2): air-start knowledge or the datasheet."""
        if self.initial_bias_sigma_mps2 is not None:
            return self.initial_bias_sigma_mps2
        # the turn-on bias plus what the scale factor makes of gravity (lumped, eq. (23))
        return math.hypot(self.sensor.bias_mps2, self.sensor.scale_factor * G0)

    @property
    def initial_gyro_bias_sigma_radps(self):
        """1-sigma of a gyro bias at power-up (rad/s): the turn-on bias plus the bias
        instability's stationary sigma. (What the scale factor makes of a parked rate, the
        Earth's, is < 1e-6 of it; in flight the filter takes rate changes as they come.)"""
        return math.hypot(self.gyro.bias_radps, self.gyro.bias_instability_radps)


# Every key of the file: its type and the values it may take, (what is expected, test);
# floats are finite (nav.tomlconfig)
_POSITIVE = ("a finite number > 0", lambda v: v > 0)
_NOT_NEGATIVE = ("a finite number >= 0", lambda v: v >= 0)
_COUNT = ("integer >= 1", lambda v: v >= 1)
_KEYS = {
    "mode": (str, f"one of {MODES}", lambda v: v in MODES),
    # at most 1 s: the re-alignment averages the last second's epochs
    "epoch_s": (float, "a number of seconds in (0, 1]", lambda v: 0 < v <= 1),
    "output_rate_hz": (float, *_POSITIVE),
    "sigma_velocity_mps": (float, *_POSITIVE),
    "sigma_heading_deg": (float, *_POSITIVE), "sigma_rate_dps": (float, *_POSITIVE),
    "air_start_sigma_tilt_deg": (float, *_POSITIVE),
    "air_start_sigma_heading_deg": (float, *_POSITIVE),
    "air_start_sigma_rate_dps": (float, *_POSITIVE),
    "lateral_velocity_sigma_mps": (float, *_POSITIVE),
    "lateral_velocity_correlation_s": (float, *_POSITIVE),
    "lateral_velocity_trim_sigma_mps": (float, *_POSITIVE),
    "lateral_velocity_trim_correlation_s": (float, *_POSITIVE),
    "lateral_velocity_side_force_s": (float, *_NOT_NEGATIVE),
    "lateral_velocity_side_force_trim_s": (float, *_NOT_NEGATIVE),
    "linear_range_deg": (float, "an angle in (0, 90] deg", lambda v: 0 < v <= 90),
    "zupt_sigma_mps": (float, *_POSITIVE),
    "zero_rate_sigma_dps": (float, *_POSITIVE), "motion_threshold_mg": (float, *_POSITIVE),
    "realign_after_rejections": (int, *_COUNT),
    # the re-alignment's heading comes from the GPS velocity: there must be one
    "realign_min_speed_mps": (float, *_POSITIVE),
    "realign_sigma_heading_deg": (float, *_POSITIVE),
    "realign_sigma_rate_dps": (float, *_POSITIVE),
    # beyond 90 deg a reversed heading would pass
    "max_track_angle_deg": (float, "an angle in (0, 90) deg", lambda v: 0 < v < 90),
    "realign_specific_force_tolerance_mps2": (float, *_POSITIVE),
    "gps_gate_probability": (float, "a probability in (0, 1)", lambda v: 0 < v < 1),
    "divergence_window_fixes": (int, *_COUNT),
    # a consistent filter's mean NIS is its dof: a factor <= 1 would flag it as diverged
    "divergence_nis_factor": (float, "a finite number > 1", lambda v: v > 1),
    "divergence_rejections": (int, *_COUNT),
}


def whole_ratio(a, b):
    """n = a / b if that is a whole number n >= 1 (to round-off), else None."""
    r = a / b
    n = round(r) if math.isfinite(r) else 0
    # A tolerance relative to n, 1e-9: round-off is relative (a ratio of decimal values read
    # from a file, 0.1 s or 1 / 400 Hz, is a few 1e-16 of itself off the whole number), so
    # 1e-9 of n passes any of it at any size, and a value off by a part in 1e9 is no value
    # anyone writes. (An absolute bound on the ratio is too strict for large ratios, and a
    # bound relative to `a` scales with the unit `b` chosen.)
    return n if n >= 1 and abs(r - n) <= 1e-9 * n else None


# a file's human units, by the key's suffix: the NavConfig field's suffix and value in SI
# (every other key is its field's, in SI already)
def _radians(v):
    return v * (math.pi / 180)


_TO_SI = {"_deg": ("_rad", _radians), "_dps": ("_radps", _radians),
          "_mg": ("_mps2", lambda v: v * 1e-3 * G0)}


def _si(key, value):
    """(NavConfig field, value in SI) of a file's key and value."""
    for suffix, (field_suffix, convert) in _TO_SI.items():
        if key.endswith(suffix):
            return key[:-len(suffix)] + field_suffix, convert(value)
    return key, value


def load_config(path=DEFAULTS_FILE, grade_name="paper", **overrides):
    """NavConfig from a TOML file; overrides are NavConfig fields in SI (e.g. mode=...),
    checked where they come from (a profile's [nav])."""
    table = Table(read_toml(path), path, _KEYS)
    t = {key: table.get(key, typ, expected, ok) for key, (typ, expected, ok) in _KEYS.items()}
    if whole_ratio(1 / t["output_rate_hz"], t["epoch_s"]) is None:
        table.bad("output_rate_hz", f"a rate in Hz whose interval is a whole multiple of "
                                    f"epoch_s = {t['epoch_s']:g} s", t["output_rate_hz"])
    cfg = NavConfig(sensor=grade(grade_name), **dict(_si(key, v) for key, v in t.items()))
    if overrides.get("mode", cfg.mode) not in MODES:
        raise ConfigError(f"filter mode must be one of {MODES}, got {overrides['mode']!r}")
    return replace(cfg, **overrides)
