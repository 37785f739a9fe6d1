"""The gyro-based reference INS (nav.gyro_ins) on the engine it shares with the GF-INS.

Its F against a finite-difference linearisation of an independent continuous-time
mechanisation written here; G against F; the zero-rate pseudo-measurement's H for its
rate estimate; ideal-sensor closure on a JSBSim flight (the issue's 0.5 m / 0.01 m/s /
0.01 deg after 60 s); a parked alignment with ideal sensors, and one that cannot learn the
tilt it cannot see; consistency on the default profile (consumer gyros, the paper-grade
accelerometers of the run), `make test` on FAST_SEEDS, the slow-marked test on all 20; the
30 s GPS outage inside turns, which it coasts and the GF-INS does not; and the offline API
(pipeline.navigate(ins='gyro')).
"""
import numpy as np
import pytest

from bench.profile import DEFAULT_PROFILE, load_profile
from bench.sensors import GyroImuModel
from gfbench.eval.score import settle_time
from gfbench.eval.tracks import nav_track
from gfbench.offline import pipeline
from gfbench.offline.runs import runlog_from_offline
from helpers import bundled_copy, free_inertial_over_a_turn
from nav import earth, measurements
from nav.config import load_config
from nav.errormodel import gyro_noise_matrix, gyro_system_matrix
from nav.filter import ground_start
from nav.gyro_imu import GyroImu
from nav.gyro_ins import GyroIns, GyroModel
from nav.mechanisation import GyroStrapdown
from nav.rotation import (
    euler_from_quat,
    mat_from_euler,
    mat_from_quat,
    quat_from_rotvec,
    skew,
    wrap_angle,
)
from nav.sensor_spec import grade, gyro_grade
from nav.states import DB_ROW, DBA, DBG, DR, DV, EPS, GYRO_INS_STATES

N = GYRO_INS_STATES
RATE = 100.0
FAST_SEEDS = (1, 2, 3)
ALL_SEEDS = tuple(range(1, 21))

# Central-difference steps, as tests/nav/test_error_model.py chooses them (its comments say
# why): trigonometric latitude and attitude, 1 / (R + h) height; the error rate is linear in
# the bias errors, so their steps are free of truncation (a bias step of 1e-4 rad/s, 1e-3 m/s^2)
STEP = np.zeros(N)
STEP[DR] = 1e-5, 1e-5, 1.0
STEP[DV] = 1e-2
STEP[EPS] = 1e-4
STEP[DBG] = 1e-4
STEP[DBA] = 1e-3
RTOL = 1e-8                             # > 5x the largest truncation (attitude, 1.7e-9)
ROUNDING = 100 * np.finfo(float).eps    # a few tens of operations' rounding per evaluation


def nominal():
    """A manoeuvring state and the raw outputs u = [omega_tilde, f_tilde] it measures."""
    rng = np.random.default_rng(7)
    C = mat_from_euler(np.radians(25), np.radians(6), np.radians(40))
    b = np.r_[rng.normal(0, 0.01, 3), rng.normal(0, 0.2, 3)]
    u = np.r_[[0.3, 0.1, -0.2], [0.8, 1.1, -11.2]] + b
    return dict(lat=0.6, lon=-1.2, h=1500.0, v=np.array([50.0, 30.0, -5.0]), C=C, b=b), u


def derivative(s, u):
    """Continuous mechanisation in the local navigation frame: rates of (lat, lon, h), v_n
    and C_nb from the bias-compensated outputs."""
    lat, h, v, C = s['lat'], s['h'], s['v'], s['C']
    omega, f_b = u[:3] - s['b'][:3], u[3:] - s['b'][3:]
    R_N, R_M = earth.radii(lat)
    w_ie, w_en = earth.omega_ie_n(lat), earth.omega_en_n(lat, h, v)
    g = np.array([0, 0, earth.gravity_down(lat, h)])
    return dict(lat=v[0] / (R_M + h), lon=v[1] / ((R_N + h) * np.cos(lat)), h=-v[2],
                v=C @ f_b - np.cross(2 * w_ie + w_en, v) + g,
                C=C @ skew(omega) - skew(w_ie + w_en) @ C)


def perturb(s, x):
    return dict(lat=s['lat'] + x[DR][0], lon=s['lon'] + x[DR][1], h=s['h'] + x[DR][2],
                v=s['v'] + x[DV], C=mat_from_quat(quat_from_rotvec(-x[EPS])) @ s['C'],
                b=s['b'] + x[DB_ROW])


def error_rate(s, x, u):
    """d/dt of the error state for an error x at the nominal s (the biases are constant)."""
    t, hat = derivative(s, u), perturb(s, x)
    e = derivative(hat, u)
    # D = C_hat C^T = exp(-[eps x]);  eps' = -vee(D') to first order in eps
    Ddot = e['C'] @ s['C'].T + hat['C'] @ t['C'].T
    eps_dot = -0.5 * np.array([Ddot[2, 1] - Ddot[1, 2], Ddot[0, 2] - Ddot[2, 0],
                               Ddot[1, 0] - Ddot[0, 1]])
    return np.r_[e['lat'] - t['lat'], e['lon'] - t['lon'], e['h'] - t['h'], e['v'] - t['v'],
                 eps_dot, np.zeros(6)]


def test_F_matches_finite_differences():
    s, u = nominal()
    f_n = s['C'] @ (u[3:] - s['b'][3:])
    F = gyro_system_matrix(s['lat'], s['h'], s['v'], s['C'], f_n)
    F_fd = np.zeros_like(F)
    for j in range(N):
        dx = np.zeros(N)
        dx[j] = STEP[j]
        F_fd[:, j] = (error_rate(s, dx, u) - error_rate(s, -dx, u)) / (2 * dx[j])
    # per row, the size of the terms its rate is summed from (what rounding is relative to)
    d = derivative(s, u)
    w_in = earth.omega_ie_n(s['lat']) + earth.omega_en_n(s['lat'], s['h'], s['v'])
    sizes = np.zeros(N)
    sizes[DR] = np.abs([d['lat'], d['lon'], d['h']])
    sizes[DV] = np.linalg.norm(u[3:]) + earth.gravity_down(s['lat'], s['h'])
    sizes[EPS] = np.linalg.norm(u[:3]) + np.linalg.norm(w_in)
    tol = RTOL * np.abs(F) + ROUNDING * sizes[:, None] / STEP[None, :]
    bad = np.abs(F - F_fd) > tol
    assert not bad.any(), [(i, j, F[i, j], F_fd[i, j]) for i, j in zip(*np.nonzero(bad))]
    # and the sensor blocks are those of the textbook model: -C on dba, +C on dbg (in this
    # project's eps convention), the biases' rows zero (random walks)
    assert np.array_equal(F[DV, DBA], -s['C']) and np.array_equal(F[EPS, DBG], s['C'])
    assert not F[DB_ROW].any()


def test_G_maps_sensor_noise_like_the_biases():
    # an output's white noise enters as its bias does, with the opposite sign (x = b_hat - b)
    s, u = nominal()
    F = gyro_system_matrix(s['lat'], s['h'], s['v'], s['C'], np.zeros(3))
    G = gyro_noise_matrix(s['C'])
    assert np.array_equal(G[:, :6], -F[:, DB_ROW])
    assert np.array_equal(G[DB_ROW, 6:], np.eye(6)) and not G[:DB_ROW.start, 6:].any()


def test_zero_rate_H_observes_the_gyro_bias():
    """omega_hat = omega_tilde - bg_hat: the parked zero-rate measurement's H against
    finite differences of z in the error state."""
    s, u = nominal()
    model = GyroModel(load_config(gyro=gyro_grade("consumer")), RATE)

    class Ins:
        omega_mean = u[:3] - s['b'][:3]
    omega, H_omega, sigma = model.rate_measurement(Ins)

    def z_of(q):
        return measurements.zero_rate(u[:3] - q['b'][:3], H_omega, q['C'], q['lat'], sigma, N)[0]
    _, H, R = measurements.zero_rate(omega, H_omega, s['C'], s['lat'], sigma, N)
    H_fd = np.zeros_like(H)
    for j in range(N):
        dx = np.zeros(N)
        dx[j] = STEP[j]
        H_fd[:, j] = (z_of(perturb(s, dx)) - z_of(perturb(s, -dx))) / (2 * dx[j])
    # the model leaves out omega_ie's latitude dependence (as the GF-INS's: see
    # test_error_model), of norm omega_e: 4e-10 rad/s at the GPS position sigma
    H_fd[:, DR][:, 0] = 0.0
    assert np.abs(H - H_fd).max() < 1e-9, np.abs(H - H_fd).max()
    assert np.array_equal(H[:, DBG], -np.eye(3))
    # R adds the epoch mean's white noise (consumer: 0.022 deg/s) to the configured 0.01 deg/s
    assert sigma ** 2 == pytest.approx(np.radians(0.01) ** 2
                                       + gyro_grade("consumer").noise_density ** 2 / 0.2)


@pytest.fixture(scope="module")
def default_truth():
    return pipeline.truth_of(load_profile(DEFAULT_PROFILE))


def test_ideal_closure_after_60_s_of_turning_flight(default_truth):
    """Ideal gyros and accelerometers integrated from the true state reproduce the JSBSim
    flight over its 60 s window of largest heading change (a 180 deg turn)."""
    tr = default_truth
    A = GyroImuModel(gyro_grade("ideal"), grade("ideal"), RATE, len(tr),
                     np.random.default_rng(0)).outputs(tr)[0]
    e, dv, att = free_inertial_over_a_turn(tr, A, RATE, GyroStrapdown)
    # the bounds; measured 8 cm, 3 mm/s, 7e-5 deg (JSBSim's gravity model against
    # our normal gravity, and the integrators' differences, as for the GF array's closure)
    assert np.abs(e).max() < 0.5
    assert np.abs(dv).max() < 0.01
    assert np.degrees(np.abs(att).max()) < 0.01


def parked(seconds, spec):
    """A level reference IMU parked at 45 deg N heading north: ideal outputs, and those with
    the errors of gyro grade `spec` (ideal accelerometers), seeded."""
    lat, h = np.radians(45.0), 100.0
    n = int(seconds * RATE)
    rows = GyroImu.measure(np.tile(earth.omega_ie_n(lat), (n, 1)),
                           np.tile([0.0, 0.0, -earth.gravity_down(lat, h)], (n, 1)))
    model = GyroImuModel(spec, grade("ideal"), RATE, n, np.random.default_rng(21))
    fix = {'t_s': 0.0, 't_avail_s': 0.0, 'lat_rad': lat, 'lon_rad': 0.0, 'h_m': h,
           'v_n': np.zeros(3), 'sigma_lat_rad': 5e-6, 'sigma_lon_rad': 5e-6,
           'sigma_h_m': 30.0, 'sigma_v_mps': 0.1}
    return rows, model.gyro.apply(rows[:, :3]), model, fix


def test_parked_ideal_sensors_stay_at_numerical_level():
    # through the alignment (past it, the second-order means of an uncertain attitude move
    # the estimate by O(sigma^2), as they should: nav.errormodel.second_order_terms)
    cfg = load_config(grade_name="ideal", alignment_s=60.0, gyro=gyro_grade("ideal"))
    rows, _, _, fix = parked(59.0, gyro_grade("ideal"))
    state, P0 = ground_start(GyroModel(cfg, RATE), 0.0, fix, rows[:10], 0.0)
    ins = GyroIns(cfg, state, P0, RATE)
    ins.add_imu(rows)
    s = ins.states[-1]
    e = earth.position_error_ned(s['lat_rad'], s['lon_rad'], s['h_m'], fix['lat_rad'], 0.0,
                                 fix['h_m'])
    roll, pitch, heading = euler_from_quat(s['q_nb'])
    # exact inputs and a filter fed only zeros as innovations: every error is round-off
    assert np.abs(e).max() < 1e-6 and np.abs(s['v_n']).max() < 1e-8
    assert max(abs(roll), abs(pitch), abs(wrap_angle(heading))) < 1e-9
    assert np.abs(s['bias']).max() < 1e-10


def test_the_parked_alignment_estimates_the_gyro_biases():
    """Zero rate while parked observes the gyro biases: consumer gyros (0.5 deg/s turn-on)
    are known after the 60 s alignment to within 3 sigma of the filter's own sigma, and
    that sigma is far below the turn-on bias."""
    spec = gyro_grade("consumer")
    cfg = load_config(grade_name="ideal", alignment_s=60.0, gyro=spec)
    ideal, gyros, model, fix = parked(60.0, spec)
    rows = np.hstack([gyros, ideal[:, 3:]])
    state, P0 = ground_start(GyroModel(cfg, RATE), 0.0, fix, rows[:10], 0.0)
    ins = GyroIns(cfg, state, P0, RATE)
    ins.add_imu(rows)
    s = ins.states[-1]
    k = len(rows) - 1
    err = s['bias'][:3] - model.gyro.lumped_bias(ideal[k:, :3], k)[0]
    sigma = s['sigma_bias'][:3]
    assert np.all(np.abs(err) < 3 * sigma), (err, sigma)
    assert np.all(sigma < 0.01 * spec.bias_radps)


def errors(run, res, mode):
    """Per-channel (errors, sigmas) after take-off, as the scorer defines them: the gyro
    INS's records are the GF-INS's (nav_dtype), so the scorer reads them as they are."""
    nav = nav_track(runlog_from_offline(run, res, mode))
    t = nav.track.where(nav.track.t_s >= settle_time(nav)[0])
    groups = {"pos": "position", "vel": "velocity", "att": "attitude", "rate": "omega"}
    return {k: (t.error[:, t.columns(g)], t.sigma[:, t.columns(g)]) for k, g in groups.items()}


def check_seeds(seeds, band, position_band):
    profile = load_profile(DEFAULT_PROFILE)
    cfg = pipeline.nav_config(profile)
    inside = {k: [] for k in ("pos", "vel", "att", "rate")}
    for seed in seeds:
        run = pipeline.simulate(profile, seed, cfg=cfg)
        res = pipeline.navigate(run, cfg, ins='gyro', gyro_grade='consumer')
        summ = res.summary
        assert not summ["diverged"] and summ["realignments"] == 0, (seed, summ)
        # chi^2 with 6 dof has mean 6; over ~780 fixes the standard error of a seed's mean
        # is 0.12: the band leaves room for tuning, not for a wrong model (measured
        # 5.8-6.2 over 20 seeds)
        assert 5.0 <= summ["nis_mean"] <= 7.5, (seed, summ["nis_mean"])
        for k, (e, s) in errors(run, res, cfg.mode).items():
            inside[k].append((np.abs(e) < s).mean(0))
    for k, frac in inside.items():
        mean = np.mean(frac, 0)
        lo, hi = position_band if k == "pos" else band
        assert np.all((mean >= lo) & (mean <= hi)), (k, mean)


def test_default_profile_consistency_fast():
    # 3 seeds: a seed's fraction inside +-1 sigma swings with its realisation, most on
    # position (one seed's GPS errors averaging 2 m north over the run, seed 1 here, puts
    # its north channel at 0.36; measured per seed 0.17-0.98) and attitude (per seed
    # 0.2-0.9); the mean of three is held to 45-85 % (position 40-90 %), which a filter
    # 2x over- or underconfident misses by far (38 % / 95 % inside)
    check_seeds(FAST_SEEDS, (0.45, 0.85), (0.40, 0.90))


@pytest.mark.slow
def test_default_profile_consistency_20_seeds():
    # the bounds: 55-80 % within +-1 sigma (68 % for a consistent Gaussian filter)
    # on every channel, averaged over 20 seeds (measured: position 0.63 / 0.63 / 0.76,
    # velocity 0.71 / 0.71 / 0.73, attitude 0.69 / 0.59 / 0.75, rate 0.68-0.69)
    check_seeds(ALL_SEEDS, (0.55, 0.80), (0.55, 0.80))


def outage_errors(run, res, mode, end):
    """(|attitude error| in deg, horizontal error in m) of the last state before the first
    fix after an outage ending at `end` s."""
    nav = nav_track(runlog_from_offline(run, res, mode)).track
    i = int(np.searchsorted(nav.t_s, end - 1e-6)) - 1
    att = np.degrees(np.linalg.norm(nav.error[i, nav.columns('attitude')]))
    pos = nav.error[i, nav.columns('position')]
    return att, float(np.hypot(pos[0], pos[1]))


def test_the_gyro_ins_coasts_the_outage_in_turns_and_the_gf_ins_does_not(tmp_path):
    # c172x S-turns with 30 s of no GPS inside them (225-255 s), cut just after it. Consumer
    # MEMS gyros (0.5 deg/s turn-on bias, estimated in flight; 0.5 % scale factor over two
    # 120 deg reversals; ARW 0.42 deg/sqrt(h)): measured 0.25-1.0 deg and 3-14 m on seeds
    # 1-3 at the outage's end, bounded at 2 deg and 50 m. The GF-INS's rate is integrated
    # angular acceleration: ~0.016 sqrt(t) rad/s of random walk, ~17 deg of attitude after
    # 10 s (FACTS.md); measured 97-162 deg and > 1 km, bounded below at 20 deg
    path = bundled_copy(tmp_path, 'c172x-gps-outage-turns', 'duration_s = 480',
                        'duration_s = 260', duration_s=260)
    profile = load_profile(str(path))
    start, end = profile.gps.outages_s[0]
    cfg = pipeline.nav_config(profile)
    run = pipeline.simulate(profile, 1, cfg=cfg)
    gyro = pipeline.navigate(run, cfg, ins='gyro', gyro_grade='consumer')
    att, horizontal = outage_errors(run, gyro, cfg.mode, end)
    assert att < 2.0 and horizontal < 50.0, (att, horizontal)
    assert not gyro.summary["diverged"] and gyro.summary["realignments"] == 0
    gf_att, _ = outage_errors(run, pipeline.navigate(run, cfg), cfg.mode, end)
    assert gf_att > 20.0, gf_att


def test_the_offline_api_runs_either_ins_from_one_sensor_run(short_profile):
    """navigate(ins='gyro') is navigate_reference on reference_imu; the reference IMU is
    drawn from its own seed stream, so making it leaves the run's GF sensors, GPS and the
    GF-INS's output the same bits; and it is the same bits every time."""
    cfg = pipeline.nav_config(short_profile)
    run = pipeline.simulate(short_profile, 4, cfg=cfg)
    gf = pipeline.navigate(run, cfg)
    ref = pipeline.reference_imu(run, cfg, 'industrial')
    assert ref.imu.shape == (run.n_samples, 6) and ref.start == run.start   # a ground start
    assert ref.cfg.gyro == gyro_grade('industrial') and ref.cfg.sensor == cfg.sensor
    again = pipeline.simulate(short_profile, 4, cfg=cfg)
    for name in ('imu', 'gps', 'lumped_bias'):
        assert getattr(again, name).tobytes() == getattr(run, name).tobytes()
    assert pipeline.navigate(run, cfg).states.tobytes() == gf.states.tobytes()
    a = pipeline.navigate(run, cfg, ins='gyro', gyro_grade='industrial')
    b = pipeline.navigate_reference(run, pipeline.reference_imu(run, cfg, 'industrial'))
    assert a.states.tobytes() == b.states.tobytes() and a.states.dtype == gf.states.dtype
    assert a.summary["started"] and not a.summary["diverged"]
    # the reference stream is none of the run's three (GF sensors, GPS, air start)
    assert pipeline.REFERENCE_STREAM not in range(3)
    with pytest.raises(ValueError, match="unknown INS"):
        pipeline.navigate(run, cfg, ins='laser')



def test_the_parked_alignment_does_not_learn_the_tilt_it_cannot_see():
    """Parked, the tilt and the horizontal accelerometer biases are inseparable: levelling
    makes the tilt their specific force over g, and the velocity updates see only their
    sum. 20 seeds of tactical gyros (whose heading the Earth rate corrects while parked) and
    paper-grade accelerometers (20 mg), 60 s of alignment at 45 deg N heading east: the
    tilt error over its sigma has rms 1 for a consistent filter, and its 40 samples' (2
    axes) mean square is chi^2(40) / 40, inside [0.56, 1.55] at 95 % (rms [0.75, 1.25]).
    Linearised about the estimate, the filter took its own corrections for information on
    the split: rms 2.2 (1.2 and 2.9 per axis), sigma ~0.5 deg after 60 s; measured now 0.84,
    the sigma the levelling's, 1.1 deg."""
    spec, accel = gyro_grade("tactical"), grade("paper")
    cfg = load_config(alignment_s=60.0, gyro=spec)
    lat, h, n = np.radians(45.0), 100.0, int(60 * RATE)
    C = mat_from_euler(0.0, 0.0, np.pi / 2)
    rows = GyroImu.measure(np.tile(C.T @ earth.omega_ie_n(lat), (n, 1)),
                           np.tile(C.T @ [0.0, 0.0, -earth.gravity_down(lat, h)], (n, 1)))
    fix = parked(1.0, spec)[3]
    z = []
    for seed in range(20):
        model = GyroImuModel(spec, accel, RATE, n, np.random.default_rng(seed))
        out = np.hstack([model.gyro.apply(rows[:, :3]), model.accel.apply(rows[:, 3:])])
        state, P0 = ground_start(GyroModel(cfg, RATE), 0.0, fix, out[:10], np.pi / 2)
        ins = GyroIns(cfg, state, P0, RATE)
        ins.add_imu(out)
        E = np.eye(3) - ins.ins.C_nb @ C.T          # [eps x] to first order
        eps = np.array([E[2, 1], E[0, 2]])
        z.append(eps / np.sqrt(np.diag(ins.P)[EPS][:2]))
    rms = np.sqrt(np.mean(np.square(z)))
    assert 0.75 < rms < 1.25, (rms, np.sqrt(np.mean(np.square(z), 0)))
