"""Filter configuration: NavConfig, loaded from TOML in human units and converted once."""
import math
from dataclasses import dataclass, replace
from pathlib import Path

from .sensor_spec import G0, SensorSpec, grade
from .tomlconfig import ConfigError, REQUIRED, read_toml, take

DEFAULTS_FILE = Path(__file__).with_name("defaults.toml")
MODES = ("fixed-wing", "paper")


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
    def initial_bias_sigma(self):
        """1-sigma of the initial bias estimate (m/s^2): air-start knowledge or the datasheet."""
        if self.initial_bias_sigma_mps2 is not None:
            return self.initial_bias_sigma_mps2
        # the turn-on bias plus what the scale factor makes of gravity (lumped, eq. (23))
        return math.hypot(self.sensor.bias_mps2, self.sensor.scale_factor * G0)


_SPEC = {
    "mode": (str, REQUIRED), "epoch_s": (float, REQUIRED), "output_rate_hz": (float, REQUIRED),
    "bias_walk_ug_per_rts": (float, REQUIRED),
    "sigma_velocity_mps": (float, REQUIRED), "sigma_tilt_deg": (float, REQUIRED),
    "sigma_heading_deg": (float, REQUIRED), "sigma_rate_dps": (float, REQUIRED),
    "air_start_sigma_tilt_deg": (float, REQUIRED), "air_start_sigma_heading_deg": (float, REQUIRED),
    "air_start_sigma_rate_dps": (float, REQUIRED),
    "lateral_velocity_sigma_mps": (float, REQUIRED), "zupt_sigma_mps": (float, REQUIRED),
    "zero_rate_sigma_dps": (float, REQUIRED), "motion_threshold_mg": (float, REQUIRED),
    "realign_after_rejections": (int, REQUIRED), "realign_min_speed_mps": (float, REQUIRED),
    "realign_sigma_tilt_deg": (float, REQUIRED), "realign_sigma_heading_deg": (float, REQUIRED),
    "realign_sigma_rate_dps": (float, REQUIRED),
    "gps_gate_probability": (float, REQUIRED), "divergence_window_fixes": (int, REQUIRED),
    "divergence_nis_factor": (float, REQUIRED), "divergence_rejections": (int, REQUIRED),
}


def load_config(path=DEFAULTS_FILE, grade_name="paper", **overrides):
    """NavConfig from a TOML file; overrides are NavConfig fields in SI (e.g. mode=...)."""
    where = str(path)
    t = take(read_toml(path), _SPEC, where)
    if t["mode"] not in MODES:
        raise ConfigError(f"{where}: key 'mode' must be one of {MODES}, got {t['mode']!r}")
    for key in ("epoch_s", "output_rate_hz", "lateral_velocity_sigma_mps", "zupt_sigma_mps",
                "zero_rate_sigma_dps", "sigma_velocity_mps", "sigma_tilt_deg",
                "sigma_heading_deg", "sigma_rate_dps", "motion_threshold_mg",
                "air_start_sigma_tilt_deg", "air_start_sigma_heading_deg", "air_start_sigma_rate_dps",
                "realign_after_rejections", "realign_sigma_tilt_deg", "realign_sigma_heading_deg",
                "realign_sigma_rate_dps"):
        if not t[key] > 0:
            raise ConfigError(f"{where}: key {key!r} must be > 0, got {t[key]}")
    if not 0 < t["gps_gate_probability"] < 1:
        raise ConfigError(f"{where}: key 'gps_gate_probability' must be in (0, 1)")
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
