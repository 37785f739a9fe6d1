"""The GF-INS on the bench's truth and sensors, offline: consistency and accuracy.

The issue's acceptance bounds (default profile, default fixed-wing mode, `paper` grade):
no divergence; each seed's mean NIS in [5, 7.5] (chi^2 with 6 dof has mean 6; over ~780
fixes the standard error of the mean is sqrt(12/780) = 0.12, so the band leaves room for
tuning, not for a wrong model); averaged over seeds 55-80 % of samples within +-1 sigma
after take-off on velocity, attitude and rate channels (68 % for a consistent Gaussian
filter), 45-90 % on position; horizontal position RMS <= 1/3 of the GPS horizontal sigma,
roll/pitch RMS <= 3 deg, heading RMS <= 1.5 deg.
`make test` runs FAST_SEEDS; the slow-marked test runs all 20.
"""
import numpy as np
import pytest

from bench.profile import DEFAULT_PROFILE, load_profile
from bench.records import GPS_DTYPE
from bench.sensors import GpsReceiver
from gfbench.eval.score import settle_time
from gfbench.eval.tracks import nav_track
from gfbench.offline.pipeline import nav_config, navigate, simulate, stream
from gfbench.offline.runs import runlog_from_offline
from helpers import bundled_copy
from nav import earth
from nav.accel_array import cube
from nav.config import load_config
from nav.filter import AlignmentError, GfIns, GfModel, ground_start
from nav.realign import triad
from nav.rotation import euler_from_quat, mat_from_euler, quat_from_mat, wrap_angle
from nav.runner import NavRunner
from nav.states import NavState, initial_covariance
from nav.stats import chi2_ppf

FAST_SEEDS = (1, 2, 3)
ALL_SEEDS = tuple(range(1, 21))


def errors(run, res, mode):
    """Per-channel (errors, sigmas) of the nav states against truth over the settled window
    (from take-off on a ground start), as the scorer defines them (gfbench.tracks), and the
    window's times."""
    nav = nav_track(runlog_from_offline(run, res, mode))
    t = nav.track.where(nav.track.t_s >= settle_time(nav)[0])
    groups = {"pos": "position", "vel": "velocity", "att": "attitude", "rate": "omega"}
    blocks = {k: (t.error[:, t.columns(g)], t.sigma[:, t.columns(g)]) for k, g in groups.items()}
    return blocks, t.t_s


def run_seed(profile, seed, mode=None):
    cfg = nav_config(profile, mode=mode)
    run = simulate(profile, seed, cfg=cfg)
    return run, navigate(run, cfg), cfg.mode


def check_seeds(seeds, band=(0.55, 0.80), profile=None):
    """The bounds above on the default profile (or on `profile`: its flight with another IMU)."""
    profile = profile or load_profile(DEFAULT_PROFILE)
    inside = {k: [] for k in ("pos", "vel", "att", "rate")}
    for seed in seeds:
        run, res, mode = run_seed(profile, seed)
        summ = res.summary
        assert not summ["diverged"], (seed, summ)
        assert 5.0 <= summ["nis_mean"] <= 7.5, (seed, summ["nis_mean"])
        ch, _ = errors(run, res, mode)
        for k, (e, s) in ch.items():
            inside[k].append((np.abs(e) < s).mean(0))
        e_r = ch["pos"][0]
        lat = float(run.truth['lat_rad'][0])
        R_N, R_M = earth.radii(lat)
        rx = run.receiver
        gps_h_sigma = np.hypot(rx.sigma_lat_rad * R_M, rx.sigma_lon_rad * R_N * np.cos(lat))
        assert np.sqrt(np.mean(np.sum(e_r[:, :2] ** 2, 1))) <= gps_h_sigma / 3, seed
        att_rms = np.degrees(np.sqrt(np.mean(ch["att"][0] ** 2, 0)))
        assert att_rms[0] <= 3.0 and att_rms[1] <= 3.0, (seed, att_rms)
        assert att_rms[2] <= 1.5, (seed, att_rms)
    for k, frac in inside.items():
        mean = np.mean(frac, 0)
        # the vertical velocity carries the tilt error's second-order specific force,
        # its mean and its spread (nav.errormodel.second_order_terms): measured 0.77
        # within 1 sigma over 20 seeds (0.45 with the mean only, 0.32 without either)
        lo, hi = (0.45, 0.90) if k == "pos" else band
        assert np.all((mean >= lo) & (mean <= hi)), (k, mean)


def test_default_profile_consistency_fast():
    # 3 seeds: a seed's fraction inside +-1 sigma swings with its realisation (tilt: per
    # seed 0.45-0.65 measured), so the mean of three is held to 45-85 %, which a filter 2x
    # over- or underconfident misses by far (38 % / 95 % inside)
    check_seeds(FAST_SEEDS, (0.45, 0.85))


@pytest.mark.slow
def test_default_profile_consistency_20_seeds():
    check_seeds(ALL_SEEDS)


def test_paper_mode_divergence_is_reported():
    """The paper's GPS-only filter on this flight: whatever it does, it is not hidden.

    The divergence rule is recomputed here from the recorded innovations; the filter's
    flag must agree with it, and a mean NIS far above chi^2's 95 % point must come flagged.
    """
    profile = load_profile(DEFAULT_PROFILE)
    run, res, _ = run_seed(profile, 1, mode="paper")
    cfg = nav_config(profile, mode="paper")
    nis = res.innovations['nis']
    accepted = res.innovations['accepted']
    w = cfg.divergence_window_fixes
    window_mean = np.convolve(nis, np.ones(w) / w, mode="valid")
    streak = max((len(s) for s in "".join("r" if not a else "." for a in accepted).split(".")),
                 default=0)
    expected = bool(np.any(window_mean > cfg.divergence_nis_factor * 6)
                    or streak >= cfg.divergence_rejections)
    assert res.summary["diverged"] == expected
    if nis.mean() > chi2_ppf(0.95, 6):
        assert res.summary["diverged"] and res.summary["divergence_reason"]
    assert res.summary["rejected"] == int((~accepted).sum())


def parked_stream(seconds, rate=100.0, move_at=None):
    """Ideal outputs of a level cube parked at 45 deg N heading north; optionally it
    starts accelerating forward at 0.5 m/s^2 at `move_at` s."""
    array = cube(0.1)
    lat, h = np.radians(45.0), 100.0
    n = int(seconds * rate)
    w_ie = earth.omega_ie_n(lat)
    f_b = np.tile([0.0, 0.0, -earth.gravity_down(lat, h)], (n, 1))
    if move_at is not None:
        f_b[int(move_at * rate):, 0] += 0.5
    A = array.measure(f_b, np.zeros((n, 3)), np.tile(w_ie, (n, 1)))
    fix = gps_fix(0.0, lat, 0.0, h, np.zeros(3))
    return array, A, fix


def gps_fix(t_s, lat, lon, h, v_n):
    """An exact GPS fix (GPS_DTYPE) with the bench receiver's stated sigmas, available at t_s."""
    rx = GpsReceiver()
    fix = np.zeros((), GPS_DTYPE)
    fix['t_s'] = fix['t_avail_s'] = t_s
    fix['lat_rad'], fix['lon_rad'], fix['h_m'], fix['v_n'] = lat, lon, h, v_n
    fix['sigma_lat_rad'], fix['sigma_lon_rad'] = rx.sigma_lat_rad, rx.sigma_lon_rad
    fix['sigma_h_m'], fix['sigma_v_mps'] = rx.sigma_h_m, rx.sigma_v_mps
    return fix


def test_alignment_aborts_when_the_aircraft_moves():
    array, A, fix = parked_stream(30.0, move_at=20.0)
    cfg = load_config(grade_name="ideal", alignment_s=60.0)
    state, P0 = ground_start(GfModel(cfg, array), 0.0, fix, A[:10], 0.0)
    ins = GfIns(cfg, array, state, P0, 100.0)
    with pytest.raises(AlignmentError, match=r"t = 20\.\d+ s.*motion"):
        ins.add_imu(A)


def test_parked_ideal_sensors_stay_at_numerical_level():
    """Ideal sensors, parked, aligning with zero velocity / zero rate: nothing to estimate,
    so the filter's corrections stay at round-off and the solution does not move. (Past
    the alignment the second-order means of an uncertain attitude move the estimate by
    O(sigma^2), as they should.)"""
    array, A, fix = parked_stream(59.0)
    cfg = load_config(grade_name="ideal", alignment_s=60.0)
    state, P0 = ground_start(GfModel(cfg, array), 0.0, fix, A[:10], 0.0)
    ins = GfIns(cfg, array, state, P0, 100.0)
    ins.add_imu(A)
    s = ins.states[-1]
    e = earth.position_error_ned(s['lat_rad'], s['lon_rad'], s['h_m'],
                                 fix['lat_rad'], 0.0, fix['h_m'])
    roll, pitch, heading = euler_from_quat(s['q_nb'])
    # exact inputs and a filter fed only zeros as innovations: every error is round-off
    assert np.abs(e).max() < 1e-6 and np.abs(s['v_n']).max() < 1e-8
    assert max(abs(roll), abs(pitch), abs(wrap_angle(heading))) < 1e-9
    assert np.abs(s['bias']).max() < 1e-8


def test_alignment_estimates_the_angular_bias_combination():
    """After the 60 s parked alignment the J1 combination (what drives omega_dot) is known
    to well under 1 mg-equivalent, so the attitude survives the take-off."""
    profile = load_profile(DEFAULT_PROFILE)
    cfg = nav_config(profile)
    run = simulate(profile, 4, cfg=cfg)
    res = navigate(run, cfg)
    S = res.states
    k = int(np.argmin(np.abs(S['t_s'] - profile.nav.alignment_s)))
    true_b = run.lumped_bias[int(round(S['t_s'][k] * profile.imu.rate_hz))]
    wdot_err = run.array.P_w @ (S['bias'][k] - true_b)
    # 1 mg on the 4 sensors of one J1 row, through 1/(2 sqrt 2 L), is this angular acceleration
    per_mg = 2 * 1e-3 * 9.80665 / (2 * np.sqrt(2) * profile.imu.half_size_m)
    assert np.abs(wdot_err).max() < 0.2 * per_mg, wdot_err / per_mg


def test_triad_recovers_the_attitude_exactly():
    """Noise-free vector pairs give back the attitude: level-pitch coordinated flight."""
    for roll, heading in [(0.0, 0.3), (np.radians(30), 2.0), (np.radians(-25), -2.5)]:
        C_nb = mat_from_euler(roll, 0.0, heading)
        # a level turn: lift along -z_b balances gravity and the centripetal acceleration
        f_n = C_nb @ np.array([0.0, 0.0, -9.81 / np.cos(roll)])
        f_b = C_nb.T @ f_n
        v_n = C_nb @ np.array([60.0, 0.0, 0.0])
        # exact pairs: the rotation is recovered to round-off
        assert np.allclose(triad(f_b, f_n, v_n), C_nb, atol=1e-12)


@pytest.mark.parametrize("bank_deg, gamma_deg", [(30, 5), (30, -5), (-30, 5), (-30, -5)])
def test_triad_in_a_climbing_or_descending_banked_turn(bank_deg, gamma_deg):
    """Coordinated turn with pitch, bank and flight-path angle: velocity axes at course
    chi, flight path gamma, bank mu about the velocity; body pitched alpha = 4 deg above
    it, no sideslip. The specific force has no body-y component (the ball centred): the
    turn's horizontal acceleration a is whatever makes it so."""
    chi, gamma, mu, alpha = 0.7, np.radians(gamma_deg), np.radians(bank_deg), np.radians(4.0)
    V, g = 60.0, 9.81
    C_nw = mat_from_euler(mu, gamma, chi)
    C_nb = C_nw @ mat_from_euler(0.0, alpha, 0.0)
    v_n = V * C_nw[:, 0]
    y_n = C_nb[:, 1]
    across = np.array([-np.sin(chi), np.cos(chi), 0.0])    # horizontal, to the right of the course
    a = g * y_n[2] / (across @ y_n)                        # f_n . y_n = 0
    f_n = a * across - [0.0, 0.0, g]
    f_b = C_nb.T @ f_n
    # the geometry is coordinated flight: neither f nor v has a body-y component
    assert abs(f_b[1]) < 1e-12 and abs((C_nb.T @ v_n)[1]) < 1e-12
    # ||C_hat - C||_2 = 2 sin(theta / 2), theta the attitude error, at any size (a rotation
    # vector of the error would read ~0 at 180 deg). Exact inputs: a few tens of rounded
    # operations on unit vectors, ~1e-15 rad; pairing body x with the horizontal course
    # instead errs 2.5 deg here (2.2 of it in heading)
    assert np.linalg.norm(triad(f_b, f_n, v_n) - C_nb, 2) < 1e-12


def straight_track(r0, v_n, t, steps=100):
    """(lat, lon, h) after t s at constant NED velocity from r0: eq. (5) in geodetic
    coordinates, integrated by RK4 (its error ~ (t / steps)^4 of the curvature terms)."""
    def rate(r):
        R_N, R_M = earth.radii(r[0])
        return np.array([v_n[0] / (R_M + r[2]), v_n[1] / ((R_N + r[2]) * np.cos(r[0])), -v_n[2]])
    r, dt = np.array(r0, float), t / steps
    for _ in range(steps):
        k1 = rate(r)
        k2 = rate(r + k1 * dt / 2)
        k3 = rate(r + k2 * dt / 2)
        k4 = rate(r + k3 * dt)
        r = r + (k1 + 2 * k2 + 2 * k3 + k4) * dt / 6
    return r


def test_realign_carries_the_fix_over_its_latency():
    """GPS fixes 0.3 s late, flying north-east and descending, an INS 6 km off with 1 mg of
    bias uncertainty (~0.035 rad/s^2 of omega_dot: its attitude sigma passes the 10 deg
    linear range within 2 s): the filter re-aligns at the second fix, the first with a
    predecessor, setting its position to the fix's carried along the fix velocity to the
    filter's time. The carry is linear, off by
    the second-order v_N v_E tan(lat) dt^2 / (2 R) ~ 2e-5 m; each axis left uncarried errs
    by v dt (28 m east, 9 m north, 0.6 m down) and the radius without h by 1.4 mm: a 1 mm
    bound tells them apart."""
    array = cube(0.1)
    cfg = load_config(grade_name="ideal")
    r0 = np.array([np.radians(45.0), np.radians(7.0), 1000.0])
    v_n, latency = np.array([30.0, 95.0, 2.0]), 0.3
    C_nb = mat_from_euler(0.0, 0.0, np.arctan2(v_n[1], v_n[0]))
    state = NavState(0.0, r0[0] + 1e-3, r0[1], r0[2], v_n, quat_from_mat(C_nb), np.zeros(3),
                     np.zeros(6))
    P0 = initial_covariance(array, [1e-6, 1e-6, 10.0], 0.1, 0.01, 0.01, 0.01, 0.01)
    ins = GfIns(cfg, array, state, P0, 100.0, align=False)
    for t_s in (1.0, 2.0, 3.0):
        fix = gps_fix(t_s, *straight_track(r0, v_n, t_s), v_n)
        fix['t_avail_s'] = t_s + latency
        ins.add_gps(fix)
    # level flight up to the epoch the third fix arrives in
    n = int(round((3.0 + latency) * 100))
    f_b = np.tile([0.0, 0.0, -earth.gravity_down(r0[0], r0[2])], (n, 1))
    ins.add_imu(array.measure(f_b, np.zeros((n, 3)), np.zeros((n, 3))))
    assert [t for t, _ in ins.realignments] == [pytest.approx(2.0 + latency)]
    assert "beyond the linear range" in ins.realignments[0][1]
    e = earth.position_error_ned(ins.ins.lat, ins.ins.lon, ins.ins.h,
                                 *straight_track(r0, v_n, ins.ins.t))
    assert np.abs(e).max() < 1e-3, e


def test_epoch_not_a_whole_number_of_imu_samples_is_refused():
    array, A, fix = parked_stream(1.0)
    cfg = load_config(grade_name="ideal")
    state, P0 = ground_start(GfModel(cfg, array), 0.0, fix, A[:10], 0.0)
    with pytest.raises(ValueError, match=r"epoch_s = 0\.1 s must be a whole multiple of the "
                                         r"IMU sample interval 1/25 Hz"):
        GfIns(cfg, array, state, P0, 25.0)     # 2.5 samples an epoch


def test_gps_outage_is_reported_and_survived():
    """The gyro-free INS cannot bridge the 30 s outage (the angular random walk of the
    integrated rate): the filter must say so (its attitude sigma grows past the linear
    range, the aiding beyond it is refused and counted), re-align from GPS afterwards and be
    back to normal accuracy."""
    profile = load_profile("c172x-gps-outage-turns")
    run, res, mode = run_seed(profile, 1)
    summ = res.summary
    start, end = profile.gps.outages_s[0]
    # re-alignment only once GPS is back, for the reason that the attitude was lost
    assert summ["realignments"] >= 1 and all(t >= end for t in summ["realigned_at_s"])
    assert "beyond the linear range" in summ["realign_reasons"][0]
    # the lateral aiding refused while the attitude was beyond the linear range: at
    # 10 Hz, most of the 30 s (it leaves the range within ~10 s: FACTS.md, 17 deg at 10 s)
    assert 100 <= summ["lateral_refused"] <= 10 * (end - start)
    assert summ["rejected"] == int((~res.innovations['accepted']).sum()) > 0
    ch, t_s = errors(run, res, mode)
    late = t_s >= t_s[-1] - 60.0
    # the last minute, long after the recovery: as good as an uninterrupted flight (the
    # default profile's bounds: 10 m horizontal, 3 deg attitude)
    e_r = ch["pos"][0][late]
    assert np.sqrt(np.mean(np.sum(e_r[:, :2] ** 2, 1))) < 10.0
    assert np.degrees(np.sqrt(np.mean(ch["att"][0][late] ** 2, 0))).max() < 3.0


def test_late_fixes_are_applied_as_the_errors_of_their_own_epoch(tmp_path):
    # the F16's 60 deg bank reversals at 10 Hz GPS, the fixes 0.5 s late: in a turn the
    # error grows within the latency, so a late fix is no measurement of the current error.
    # Taken for one (H as is), the solution lagged by about the latency (mean NIS ~290 at
    # 0.3 s); mapped back through the epochs' Phi it matches the no-latency filter (6.1 here)
    path = bundled_copy(tmp_path, 'f16-bank-reversals', '[gps]\n', '[gps]\nlatency_s = 0.5\n',
                        duration_s=45)
    profile = load_profile(str(path))
    run = simulate(profile, 2, cfg=nav_config(profile))
    inn = navigate(run, nav_config(profile)).innovations
    turning = inn['nis'][inn['t_s'] >= 20]          # the reversals start at 20 s
    # a consistent filter's mean NIS over these ~250 fixes (6 dof) lies below 6.7 with
    # probability 0.999; 7.5 leaves the linearisation its 0.1-0.2
    assert len(turning) > 240 and turning.mean() < 7.5, turning.mean()
    assert inn['accepted'].all()


def test_a_ground_start_waits_for_its_late_first_fix_with_the_samples_since_its_time(tmp_path):
    # the first fix (t = 0) arrives 0.5 s late: the INS starts at 0 all the same, with every
    # sample from then on; starting it on the samples after the fix's arrival put every
    # time tag 0.5 s behind its samples (NIS 180 once flying)
    path = bundled_copy(tmp_path, DEFAULT_PROFILE, '[gps]\n', '[gps]\nlatency_s = 0.5\n',
                        duration_s=70)
    profile = load_profile(str(path))
    run = simulate(profile, 1, cfg=nav_config(profile))
    runner = NavRunner(nav_config(profile), run.array, profile.imu.rate_hz, run.start)
    for item in stream(run):
        (runner.on_imu if item[0] == 'imu' else runner.on_gps)(*item[1:])
    ins = runner.filter.ins
    # every sample after t = 0 integrated: the INS clock is the last sample's time (to the
    # rounding of 7000 additions of 0.01 s)
    assert ins.t == pytest.approx(run.truth['t_s'][-1], abs=1e-9)
    assert runner.filter.states['t_s'][0] == 0.0
