"""Filter configuration: NavConfig, loaded from TOML in human units and converted once."""
import math
from dataclasses import dataclass, replace
from pathlib import Path

from .sensor_spec import G0, SensorSpec, grade
from .tomlconfig import ConfigError, REQUIRED, read_toml, take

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
    bias_walk_psd: float                # (m/s^2)^2 / s
    sigma_velocity_mps: float
    sigma_tilt_rad: float
    sigma_heading_rad: float
    sigma_rate_radps: float
    air_start_sigma_tilt_rad: float
    air_start_sigma_heading_rad: float
    air_start_sigma_rate_radps: float
    lateral_velocity_sigma_mps: float
    zupt_sigma_mps: float
    zero_rate_sigma_radps: float
    motion_threshold_mps2: float
    realign_after_rejections: int
    realign_min_speed_mps: float
    realign_sigma_tilt_rad: float
    realign_sigma_heading_rad: float
    realign_sigma_rate_radps: float
    gps_gate_probability: float
    divergence_window_fixes: int
    divergence_nis_factor: float
    divergence_rejections: int
    alignment_s: float | None = None            # ground start: parked alignment phase
    initial_bias_sigma_mps2: float | None = None  # air start: stated bias knowledge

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


# Every key of the file: its type and the values it may take, (test, what is expected).
_POSITIVE = (lambda v: math.isfinite(v) and v > 0, "a finite number > 0")
_COUNT = (lambda v: v >= 1, "an integer >= 1")
_KEYS = {
    "mode": (str, (lambda v: v in MODES, f"one of {MODES}")),
    # at most 1 s: the re-alignment averages the last second's epochs
    "epoch_s": (float, (lambda v: 0 < v <= 1, "a number of seconds in (0, 1]")),
    "output_rate_hz": (float, _POSITIVE),
    # 0 is a model (constant biases); the PSD is its square, so a sign would be lost
    "bias_walk_ug_per_rts": (float, (lambda v: math.isfinite(v) and v >= 0,
                                     "a finite number >= 0")),
    "sigma_velocity_mps": (float, _POSITIVE), "sigma_tilt_deg": (float, _POSITIVE),
    "sigma_heading_deg": (float, _POSITIVE), "sigma_rate_dps": (float, _POSITIVE),
    "air_start_sigma_tilt_deg": (float, _POSITIVE),
    "air_start_sigma_heading_deg": (float, _POSITIVE),
    "air_start_sigma_rate_dps": (float, _POSITIVE),
    "lateral_velocity_sigma_mps": (float, _POSITIVE), "zupt_sigma_mps": (float, _POSITIVE),
    "zero_rate_sigma_dps": (float, _POSITIVE), "motion_threshold_mg": (float, _POSITIVE),
    "realign_after_rejections": (int, _COUNT),
    # the re-alignment's heading comes from the GPS velocity: there must be one
    "realign_min_speed_mps": (float, _POSITIVE),
    "realign_sigma_tilt_deg": (float, _POSITIVE), "realign_sigma_heading_deg": (float, _POSITIVE),
    "realign_sigma_rate_dps": (float, _POSITIVE),
    "gps_gate_probability": (float, (lambda v: 0 < v < 1, "a probability in (0, 1)")),
    "divergence_window_fixes": (int, _COUNT),
    # a consistent filter's mean NIS is its dof: a factor <= 1 would flag it as diverged
    "divergence_nis_factor": (float, (lambda v: math.isfinite(v) and v > 1,
                                      "a finite number > 1")),
    "divergence_rejections": (int, _COUNT),
}


def whole_ratio(a, b):
    """a / b if it is a whole number >= 1 (to round-off), else None."""
    r = a / b
    if r < 1 - 1e-9 or abs(r - round(r)) > 1e-6:
        return None
    return int(round(r))


def load_config(path=DEFAULTS_FILE, grade_name="paper", **overrides):
    """NavConfig from a TOML file; overrides are NavConfig fields in SI (e.g. mode=...),
    checked where they come from (a profile's [nav])."""
    where = str(path)
    t = take(read_toml(path), {key: (typ, REQUIRED) for key, (typ, _) in _KEYS.items()}, where)
    for key, (_, (ok, expected)) in _KEYS.items():
        if not ok(t[key]):
            raise ConfigError(f"{where}: key {key!r} must be {expected}, got {t[key]!r}")
    if whole_ratio(1 / t["output_rate_hz"], t["epoch_s"]) is None:
        raise ConfigError(f"{where}: key 'output_rate_hz' must make the output interval a "
                          f"whole multiple of epoch_s = {t['epoch_s']:g} s, "
                          f"got {t['output_rate_hz']:g} Hz")
    d2r = math.pi / 180
    cfg = NavConfig(
        mode=t["mode"], epoch_s=t["epoch_s"], output_rate_hz=t["output_rate_hz"],
        sensor=grade(grade_name),
        bias_walk_psd=(t["bias_walk_ug_per_rts"] * 1e-6 * G0) ** 2,
        sigma_velocity_mps=t["sigma_velocity_mps"], sigma_tilt_rad=t["sigma_tilt_deg"] * d2r,
        sigma_heading_rad=t["sigma_heading_deg"] * d2r, sigma_rate_radps=t["sigma_rate_dps"] * d2r,
        air_start_sigma_tilt_rad=t["air_start_sigma_tilt_deg"] * d2r,
        air_start_sigma_heading_rad=t["air_start_sigma_heading_deg"] * d2r,
        air_start_sigma_rate_radps=t["air_start_sigma_rate_dps"] * d2r,
        lateral_velocity_sigma_mps=t["lateral_velocity_sigma_mps"],
        zupt_sigma_mps=t["zupt_sigma_mps"], zero_rate_sigma_radps=t["zero_rate_sigma_dps"] * d2r,
        motion_threshold_mps2=t["motion_threshold_mg"] * 1e-3 * G0,
        realign_after_rejections=t["realign_after_rejections"],
        realign_min_speed_mps=t["realign_min_speed_mps"],
        realign_sigma_tilt_rad=t["realign_sigma_tilt_deg"] * d2r,
        realign_sigma_heading_rad=t["realign_sigma_heading_deg"] * d2r,
        realign_sigma_rate_radps=t["realign_sigma_rate_dps"] * d2r,
        gps_gate_probability=t["gps_gate_probability"],
        divergence_window_fixes=t["divergence_window_fixes"],
        divergence_nis_factor=t["divergence_nis_factor"],
        divergence_rejections=t["divergence_rejections"])
    if overrides.get("mode", cfg.mode) not in MODES:
        raise ConfigError(f"filter mode must be one of {MODES}, got {overrides['mode']!r}")
    return replace(cfg, **overrides)
