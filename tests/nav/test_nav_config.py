"""The filter configuration: defaults.toml loads and converts once; every bad value is refused
at load with an error naming the file, the key and what was expected."""
import math
import re

import pytest

from nav.config import DEFAULTS_FILE, load_config
from nav.sensor_spec import G0
from nav.tomlconfig import ConfigError, read_toml


def test_defaults_load_and_convert_to_si():
    raw = read_toml(DEFAULTS_FILE)
    cfg = load_config()
    # one conversion of each kind: degrees, mg
    assert cfg.linear_range_rad == pytest.approx(math.radians(raw["linear_range_deg"]),
                                                 rel=1e-15)
    assert cfg.motion_threshold_mps2 == pytest.approx(raw["motion_threshold_mg"] * 1e-3 * G0,
                                                      rel=1e-15)
    # 10 Hz output of 0.1 s epochs: every epoch is output
    assert cfg.epochs_per_output == round(1 / (raw["output_rate_hz"] * raw["epoch_s"])) == 1


def edited(tmp_path, edits):
    """A copy of defaults.toml with each {key: value}'s line made `key = value` (None: gone)."""
    text = DEFAULTS_FILE.read_text()
    for key, value in edits.items():
        line = re.compile(rf"^{key} = .*$", re.M)
        assert len(line.findall(text)) == 1, key
        text = line.sub("" if value is None else f"{key} = {value}", text)
    path = tmp_path / "nav.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize("key, value, expected", [
    ("mode", '"rotorcraft"', "one of"),
    ("epoch_s", "0.0", "(0, 1]"),
    ("epoch_s", "2.0", "(0, 1]"),               # the re-alignment averages the last second
    ("output_rate_hz", "0.0", "> 0"),
    ("output_rate_hz", "3.0", "whole multiple of epoch_s"),    # 1/3 s is not 0.1 s epochs
    ("output_rate_hz", "20.0", "whole multiple of epoch_s"),   # faster than the epochs
    ("sigma_heading_deg", "nan", "finite number > 0"),
    ("linear_range_deg", "0.0", "(0, 90]"),
    ("max_track_angle_deg", "90.0", "(0, 90)"),                # a reversed heading would pass
    ("realign_specific_force_tolerance_mps2", "-1.0", "> 0"),
    ("zupt_sigma_mps", "inf", "finite number > 0"),
    ("zupt_sigma_mps", "0.0", "> 0"),
    ("air_start_sigma_rate_dps", "-0.05", "> 0"),
    ("realign_after_rejections", "0", "integer >= 1"),
    ("realign_min_speed_mps", "-15.0", "> 0"),
    ("realign_sigma_heading_deg", "0.0", "> 0"),
    ("gps_gate_probability", "1.0", "(0, 1)"),
    ("divergence_window_fixes", "0", "integer >= 1"),          # would disable the NIS rule
    ("divergence_window_fixes", "-5", "integer >= 1"),
    ("divergence_window_fixes", "30.0", "must be int"),
    ("divergence_nis_factor", "-3.0", "> 1"),
    ("divergence_nis_factor", "1.0", "> 1"),   # a consistent filter's mean NIS is its dof
    ("divergence_rejections", "0", "integer >= 1"),            # diverged at the first fix
    ("motion_threshold_mg", None, "missing key"),
])
def test_bad_value_is_refused_naming_file_and_key(tmp_path, key, value, expected):
    path = edited(tmp_path, {key: value})
    with pytest.raises(ConfigError) as e:
        load_config(path)
    msg = str(e.value)
    assert str(path) in msg and repr(key) in msg and expected in msg, msg


def test_unknown_key_is_refused(tmp_path):
    path = tmp_path / "nav.toml"
    path.write_text(DEFAULTS_FILE.read_text() + "divergence_window = 30\n")
    with pytest.raises(ConfigError,
                       match=rf"{re.escape(str(path))}: unknown key 'divergence_window'"):
        load_config(path)


@pytest.mark.parametrize("edits, per_output", [
    ({"linear_range_deg": "90.0"}, 1),          # no refusal short of a quarter turn
    ({"divergence_window_fixes": "1", "divergence_rejections": "1",
      "realign_after_rejections": "1"}, 1),
    ({"epoch_s": "1.0", "output_rate_hz": "1.0"}, 1),
    ({"epoch_s": "0.02", "output_rate_hz": "5.0"}, 10),
])
def test_edge_values_that_mean_something_load(tmp_path, edits, per_output):
    cfg = load_config(edited(tmp_path, edits))
    assert cfg.epochs_per_output == per_output
