"""The offline pipeline: profile -> truth -> sensors -> nav, all in one process.

The bus processes run exactly these pieces; `stream` is the single definition of the
order in which the bench delivers samples, so offline and bus runs are bit-identical.
See docs/bus.md (streaming, and the nav's order).
navigate() runs either INS of INS_KINDS on a SensorRun: 'gf' the GF-INS on the run's
array, 'gyro' the gyro reference INS on the run's reference IMU (reference_imu: the same
truth, gyros of a gyro grade, accelerometers of the run's grade, errors from a seed stream
of its own, so the run's GF sensors and GPS are the same bits with or without it).
"""
from dataclasses import dataclass, replace

import numpy as np

from bench.initial import air_start, gyro_air_start
from bench.sensors import (
    GpsModel,
    GpsReceiver,
    GyroImuModel,
    ImuModel,
    accel_spec,
    gyro_spec,
    imu_array,
)
from bench.truth import CHUNK_SAMPLES, flight_chunks, n_samples
from nav.config import DEFAULTS_FILE, load_config
from nav.gyro_imu import GyroImu
from nav.states import INS_KINDS, GroundStart

DEFAULT_GYRO_GRADE = 'consumer'
# the reference IMU's seed stream: SeedSequence(seed, spawn_key=(REFERENCE_STREAM,)), the
# child after the three SensorStream spawns (GF sensors, GPS, air start: keys 0, 1, 2)
REFERENCE_STREAM = 3


@dataclass(frozen=True)
class SensorRun:
    profile: object
    seed: int
    grade: str
    array: object
    truth: np.ndarray
    imu: np.ndarray             # (N, m) accelerometer outputs, one row per truth record
    gps: np.ndarray             # GPS_DTYPE fixes
    lumped_bias: np.ndarray     # (N, m) the true lumped bias of eq. (23) (ImuModel.lumped_bias)
    start: object               # GroundStart or AirStart
    receiver: GpsReceiver = GpsReceiver()

    @property
    def n_samples(self):
        return len(self.truth)

    @property
    def n_fixes(self):
        return len(self.gps)

    def whole(self):
        """The run as one SensorChunk (for what consumes a SensorStream's pieces)."""
        return SensorChunk(0, self.truth, self.imu, self.gps, self.lumped_bias)


@dataclass(frozen=True)
class SensorChunk:
    """Consecutive samples k0 .. k0 + len(truth) - 1 of a SensorStream, and the GPS fixes
    made at their times."""
    k0: int
    truth: np.ndarray
    imu: np.ndarray
    gps: np.ndarray
    lumped_bias: np.ndarray
    # the reference IMU's rows and their true lumped biases (ReferenceImu.outputs), when the
    # stream makes them
    ref_imu: np.ndarray | None = None
    ref_lumped_bias: np.ndarray | None = None


@dataclass(frozen=True)
class NavResult:
    states: np.ndarray
    innovations: np.ndarray
    summary: dict
    covariances: np.ndarray | None = None   # COVARIANCE_DTYPE, one per state (None: none)


_TRUTH_CACHE = {}


def _truth_key(profile):
    """What a flight depends on (bench.truth): the profile less its names and text and its
    [imu], [gps] and [nav] settings, but for the IMU's rate and lever arm and the parked
    alignment the flight is checked against; profiles that differ elsewhere (a sweep's
    sensor points) share one flight."""
    return (tuple((k, v) for k, v in vars(profile).items()
                  if k not in ('name', 'description', 'path', 'text', 'imu', 'gps', 'nav')),
            profile.imu.rate_hz, profile.imu.lever_arm_m, profile.nav.alignment_s)


def truth_of(profile):
    """The JSBSim truth of a profile, flown once per process (it is deterministic)."""
    key = _truth_key(profile)
    if key not in _TRUTH_CACHE:
        for _ in truth_chunks(profile):     # flies it, and caches it whole
            pass
    return _TRUTH_CACHE[key]


def clear_truth_cache():
    """Forget the flown truths (benchmarks time a cold start)."""
    _TRUTH_CACHE.clear()


def truth_chunks(profile, piece=CHUNK_SAMPLES):
    """The truth in bench.truth.flight_chunks' pieces of `piece` samples: cut from the cache
    when this process has flown the profile already, else flown now piece by piece (and
    cached when complete)."""
    key = _truth_key(profile)
    if key in _TRUTH_CACHE:
        truth = _TRUTH_CACHE[key]
        for k0 in range(0, len(truth), piece):
            yield truth[k0:k0 + piece]
        return
    parts = []
    for part in flight_chunks(profile, piece):
        parts.append(part)
        yield part
    _TRUTH_CACHE[key] = np.concatenate(parts)


def nav_config(profile, grade=None, mode=None, config_file=None):
    """The NavConfig a run of profile flies with: config_file (default nav/defaults.toml)
    with the profile's [nav] and the grade and mode given."""
    overrides = {"alignment_s": profile.nav.alignment_s,
                 "initial_bias_sigma_mps2": profile.nav.initial_bias_sigma_mps2,
                 **profile.nav.airframe()}
    if mode is not None:
        overrides["mode"] = mode
    return load_config(config_file or DEFAULTS_FILE, grade or profile.imu.grade,
                       sensor=accel_spec(profile.imu, grade), **overrides)


class SensorStream:
    """The truth and sensor outputs of one (profile, seed), made in pieces of `piece`
    samples as JSBSim flies (iterate: SensorChunks in order). Independent random streams
    per source and every error drawn up front, so the outputs are the same bits whatever
    the piece size and however they are consumed. `start` (GroundStart or AirStart, at the
    first GPS fix) is known once the first chunk is out. With a gyro grade, the chunks carry
    the reference IMU's rows too (ReferenceImu), and ref_start is the gyro INS's start."""

    def __init__(self, profile, seed, grade=None, cfg=None, piece=CHUNK_SAMPLES,
                 gyro_grade=None):
        self.profile, self.seed, self.piece = profile, seed, piece
        self.grade = grade or profile.imu.grade
        self.cfg = cfg or nav_config(profile, self.grade)
        rng_imu, rng_gps, self.rng_init = (np.random.default_rng(s) for s in
                                           np.random.SeedSequence(seed).spawn(3))
        self.array = imu_array(profile.imu)
        self.n_samples = n_samples(profile)
        self.receiver = GpsReceiver()
        self.imu_model = ImuModel(self.array, accel_spec(profile.imu, self.grade),
                                  profile.imu.rate_hz, self.n_samples, rng_imu)
        self.gps_model = GpsModel(profile.gps, self.receiver, rng_gps, profile.imu.rate_hz,
                                  self.n_samples)
        self.n_fixes = self.gps_model.count
        self.start = (GroundStart(profile.initial.heading_rad) if profile.initial.on_ground
                      else None)
        self.reference = (None if gyro_grade is None else
                          ReferenceImu(profile, seed, self.cfg, self.n_samples, gyro_grade))
        self.ref_start = self.start if self.reference else None

    def __iter__(self):
        held, k0, prev = [], 0, None
        for truth in truth_chunks(self.profile, self.piece):
            held.append(self._chunk(truth, k0, prev))
            k0, prev = k0 + len(truth), truth[-1]
            if self.start is None:
                # an air start begins at its first fix (later than t = 0 after an outage):
                # the host hands over the state of that fix's sample
                first = next((c for c in held if len(c.gps)), None)
                if first is None:
                    continue
                fix = first.gps[0]
                k = int(np.searchsorted(first.truth['t_s'], fix['t_s']))
                self.start = air_start(self.cfg, self.array, first.truth[k],
                                       first.lumped_bias[k], fix, self.rng_init)
                if self.reference:
                    self.ref_start = self.reference.start(self.start, first.ref_lumped_bias[k])
            yield from held
            held = []
        if held:
            raise ValueError(f"{self.profile.path}: an air start needs a GPS fix to start "
                             "from, and the whole flight has none (outages?)")

    def _chunk(self, truth, k0, prev):
        A_hat, A = self.imu_model.outputs(truth, k0, prev)
        ref = self.reference.outputs(truth, k0, prev) if self.reference else (None, None)
        return SensorChunk(k0, truth, A_hat, self.gps_model.fixes(truth, k0),
                           self.imu_model.lumped_bias(A, k0), *ref)


def simulate(profile, seed, grade=None, cfg=None):
    """Truth and sensor outputs of one (profile, seed), whole (a SensorStream gathered)."""
    stream = SensorStream(profile, seed, grade, cfg)
    chunks = list(stream)
    return SensorRun(profile, seed, stream.grade, stream.array,
                     *(np.concatenate([getattr(c, name) for c in chunks])
                       for name in ('truth', 'imu', 'gps', 'lumped_bias')),
                     stream.start, stream.receiver)


def gps_before(t_s, t_avail_s):
    """For samples at times t_s, how many fixes (available at t_avail_s, increasing) the nav
    applies before each: those available by the sample's time. This is the delivery order
    (see nav.runner), the bench's and the offline pipeline's alike."""
    return np.searchsorted(t_avail_s, np.asarray(t_s) + 1e-9, side='right')


def stream(run, imu=None):
    """Yield ('gps', fix) and ('imu', t_s, A) in delivery order (see nav.runner), the IMU
    samples in runs of consecutive ones: times (k,), outputs (k, m), a run between fixes;
    the outputs are the run's (its GF array's) unless imu (N, m') gives others."""
    imu = run.imu if imu is None else imu
    fixes, t_s = run.gps, run.truth['t_s']
    before = gps_before(t_s, fixes['t_avail_s'])
    # fix j goes just before the first sample that counts it; fixes no sample counts never go
    delivered = int(before[-1]) if len(before) else 0
    first = np.searchsorted(before, np.arange(1, delivered + 1))
    k = 0
    for j, k_j in enumerate(first):
        if k_j > k:
            yield ('imu', t_s[k:k_j], imu[k:k_j])
            k = k_j
        yield ('gps', fixes[j])
    if k < len(t_s):
        yield ('imu', t_s[k:], imu[k:])


@dataclass(frozen=True)
class ReferenceRun:
    """The gyro reference IMU of a SensorRun and what its INS starts from."""
    gyro_grade: str
    accel_grade: str
    cfg: object                 # the gyro INS's NavConfig (gyro_config)
    imu: np.ndarray             # (N, 6) rows of nav.gyro_imu: gyros (rad/s), accels (m/s^2)
    lumped_bias: np.ndarray     # (N, 6) the true lumped biases (GyroImuModel.lumped_bias)
    start: object               # GroundStart, or the AirStart beside the run's (gyro_air_start)


def gyro_config(cfg, imu_spec, gyro_grade=DEFAULT_GYRO_GRADE, accel_grade=None):
    """The gyro INS's NavConfig: cfg (the run's) with the gyros of a profile's [imu]
    (imu_spec: gyro_grade with its [imu.gyro_sensor] figures), and its accelerometers'
    grade if not cfg's."""
    sensor = cfg.sensor if accel_grade is None else accel_spec(imu_spec, accel_grade)
    return replace(cfg, gyro=gyro_spec(imu_spec, gyro_grade), sensor=sensor)


class ReferenceImu:
    """The gyro reference IMU of one (profile, seed) navigated with cfg: gyros of gyro_grade,
    accelerometers of accel_grade (default: cfg's, the run's grade), the errors and an air
    start's bias draws from the reference seed stream (REFERENCE_STREAM) of the seed, so
    the run's GF sensors and GPS are the same bits with or without it. Applied to the truth
    whole or in pieces (outputs), as the GF array's ImuModel is: the same bits either way."""

    def __init__(self, profile, seed, cfg, n, gyro_grade=DEFAULT_GYRO_GRADE, accel_grade=None):
        self.gyro_grade = gyro_grade
        self.cfg = gyro_config(cfg, profile.imu, gyro_grade, accel_grade)
        rng_imu, self._rng_init = (np.random.default_rng(s) for s in np.random.SeedSequence(
            seed, spawn_key=(REFERENCE_STREAM,)).spawn(2))
        self._model = GyroImuModel(self.cfg.gyro, self.cfg.sensor, profile.imu.rate_hz, n,
                                   rng_imu)

    def outputs(self, truth, k0=0, prev=None):
        """(rows (N, 6) of nav.gyro_imu with errors, their true lumped biases (N, 6)) of
        samples k0 .. k0+N-1 (prev: the record before truth[0], as for interval_rates)."""
        imu, ideal = self._model.outputs(truth, k0, prev)
        return imu, self._model.lumped_bias(ideal, k0)

    def start(self, gf_start, lumped_bias0):
        """The gyro INS's start beside the GF-INS's gf_start: the same GroundStart, or the
        AirStart at its time (gyro_air_start), whose sample's true lumped biases are given."""
        if isinstance(gf_start, GroundStart):
            return gf_start
        return gyro_air_start(self.cfg, gf_start, lumped_bias0, self._rng_init)


def reference_imu(run, cfg, gyro_grade=DEFAULT_GYRO_GRADE, accel_grade=None):
    """The ReferenceRun of a SensorRun navigated with cfg (ReferenceImu, whole)."""
    ref = ReferenceImu(run.profile, run.seed, cfg, run.n_samples, gyro_grade, accel_grade)
    imu, lumped = ref.outputs(run.truth)
    start = run.start
    k = 0 if isinstance(start, GroundStart) else int(np.searchsorted(run.truth['t_s'],
                                                                     start.state.t_s))
    return ReferenceRun(gyro_grade, accel_grade or run.grade, ref.cfg, imu, lumped,
                        ref.start(start, lumped[k]))


def navigate(run, cfg, ins='gf', gyro_grade=DEFAULT_GYRO_GRADE):
    """Run an INS of INS_KINDS over a SensorRun, offline: the GF-INS ('gf', cfg), or the
    gyro reference INS on reference_imu(run, cfg, gyro_grade) ('gyro')."""
    if ins == 'gyro':
        return navigate_reference(run, reference_imu(run, cfg, gyro_grade))
    if ins != 'gf':
        raise ValueError(f"unknown INS {ins!r}; expected one of {INS_KINDS}")
    # imported here: the bench process uses this module for its sensors and never loads
    # the filter's compiled kernels (numba, ~0.2 s)
    from nav.runner import NavRunner
    return _navigate(NavRunner(cfg, run.array, run.profile.imu.rate_hz, run.start), run)


def navigate_reference(run, ref):
    """Run the gyro reference INS over a SensorRun's reference IMU ref (ReferenceRun)."""
    from nav.runner import NavRunner
    runner = NavRunner(ref.cfg, GyroImu(), run.profile.imu.rate_hz, ref.start)
    return _navigate(runner, run, ref.imu)


def _navigate(runner, run, imu=None):
    """Feed the runner the run's stream (with the outputs imu if given); its NavResult."""
    for item in stream(run, imu):
        if item[0] == 'imu':
            runner.on_imu(item[1], item[2])
        else:
            runner.on_gps(item[1])
    f = runner.filter
    return NavResult(*runner.results(), None if f is None else f.covariances.copy())
