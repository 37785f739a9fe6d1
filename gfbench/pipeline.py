"""The offline pipeline: profile -> truth -> sensors -> nav, all in one process.

The bus processes run exactly these pieces; `stream` is the single definition of the
order in which the bench delivers samples, so offline and bus runs are bit-identical.
"""
from dataclasses import dataclass

import numpy as np

from bench.initial import air_start
from bench.sensors import GpsReceiver, gps_fixes, ideal_outputs, imu_array, imu_outputs
from bench.truth import fly
from nav.config import load_config
from nav.runner import GroundStart, NavRunner
from nav.sensor_spec import grade as sensor_grade


@dataclass(frozen=True)
class SensorRun:
    profile: object
    seed: int
    grade: str
    array: object
    truth: np.ndarray
    imu: np.ndarray             # (N, m) accelerometer outputs, one row per truth record
    gps: np.ndarray             # GPS_DTYPE fixes
    lumped_bias: np.ndarray     # (N, m) the true lumped error of eq. (23) minus noise, for scoring
    start: object               # GroundStart or AirStart


@dataclass(frozen=True)
class NavResult:
    states: np.ndarray
    innovations: np.ndarray
    summary: dict


_TRUTH_CACHE = {}


def truth_of(profile):
    """The JSBSim truth of a profile, flown once per process (it is deterministic)."""
    key = (profile.path, profile.text)
    if key not in _TRUTH_CACHE:
        _TRUTH_CACHE[key] = fly(profile)
    return _TRUTH_CACHE[key]


def nav_config(profile, grade=None, mode=None):
    overrides = {"alignment_s": profile.nav.alignment_s,
                 "initial_bias_sigma_mps2": profile.nav.initial_bias_sigma_mps2}
    if profile.nav.lateral_velocity_sigma_mps is not None:
        overrides["lateral_velocity_sigma_mps"] = profile.nav.lateral_velocity_sigma_mps
    if mode is not None:
        overrides["mode"] = mode
    return load_config(grade_name=grade or profile.imu.grade, **overrides)


def simulate(profile, seed, grade=None, cfg=None):
    """Truth and sensor outputs of one (profile, seed); independent streams per source."""
    grade = grade or profile.imu.grade
    cfg = cfg or nav_config(profile, grade)
    rng_imu, rng_gps, rng_init = (np.random.default_rng(s)
                                  for s in np.random.SeedSequence(seed).spawn(3))
    truth = truth_of(profile)
    array = imu_array(profile.imu)
    rate = profile.imu.rate_hz
    imu, errors = imu_outputs(array, truth, rate, sensor_grade(grade), rng_imu)
    fixes = gps_fixes(truth, profile.gps, GpsReceiver(), rng_gps, rate)
    lumped = errors.bias + errors.scale_factor * ideal_outputs(array, truth, rate)
    if profile.initial.on_ground:
        start = GroundStart(profile.initial.heading_rad)
    else:
        start = air_start(cfg, array, truth[0], lumped[0], fixes[0], rng_init)
    return SensorRun(profile, seed, grade, array, truth, imu, fixes, lumped, start)


def stream(run):
    """Yield ('gps', fix) and ('imu', t_s, A) in delivery order (see nav.runner)."""
    fixes, t_avail = run.gps, run.gps['t_avail_s']
    j = 0
    for k, t in enumerate(run.truth['t_s']):
        while j < len(fixes) and t_avail[j] <= t + 1e-9:
            yield ('gps', fixes[j])
            j += 1
        yield ('imu', float(t), run.imu[k])


def navigate(run, cfg):
    """Run the GF-INS over a SensorRun, offline."""
    runner = NavRunner(cfg, run.array, run.profile.imu.rate_hz, run.start)
    for item in stream(run):
        if item[0] == 'imu':
            runner.on_imu(item[1], item[2])
        else:
            runner.on_gps(item[1])
    return NavResult(*runner.results())
