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
from gfbench.pipeline import nav_config, navigate, simulate
from nav import earth
from nav.accel_array import cube
from nav.config import load_config
from nav.filter import AlignmentError, GfIns, ground_start
from gfbench.offline import runlog_from_offline
from gfbench.score import settle_time
from gfbench.tracks import nav_track
from nav.rotation import euler_from_quat, wrap_angle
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
    return {k: (t.error[:, t.columns(g)], t.sigma[:, t.columns(g)]) for k, g in groups.items()}, t.t_s


def run_seed(profile, seed, mode=None):
    cfg = nav_config(profile, mode=mode)
    run = simulate(profile, seed, cfg=cfg)
    return run, navigate(run, cfg), cfg.mode


def check_seeds(seeds):
    profile = load_profile(DEFAULT_PROFILE)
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
        gps_h_sigma = np.hypot(5e-6 * R_M, 5e-6 * R_N * np.cos(lat))
        assert np.sqrt(np.mean(np.sum(e_r[:, :2] ** 2, 1))) <= gps_h_sigma / 3, seed
        att_rms = np.degrees(np.sqrt(np.mean(ch["att"][0] ** 2, 0)))
        assert att_rms[0] <= 3.0 and att_rms[1] <= 3.0, (seed, att_rms)
        assert att_rms[2] <= 1.5, (seed, att_rms)
    for k, frac in inside.items():
        mean = np.mean(frac, 0)
        lo, hi = (0.45, 0.90) if k == "pos" else (0.55, 0.80)
        assert np.all((mean >= lo) & (mean <= hi)), (k, mean)


def test_default_profile_consistency_fast():
    check_seeds(FAST_SEEDS)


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
    fix = np.zeros((), [('t_s', 'f8'), ('t_avail_s', 'f8'), ('lat_rad', 'f8'), ('lon_rad', 'f8'),
                        ('h_m', 'f8'), ('v_n', 'f8', 3), ('sigma_lat_rad', 'f8'),
                        ('sigma_lon_rad', 'f8'), ('sigma_h_m', 'f8'), ('sigma_v_mps', 'f8')])
    fix['lat_rad'], fix['h_m'] = lat, h
    fix['sigma_lat_rad'] = fix['sigma_lon_rad'] = 5e-6
    fix['sigma_h_m'], fix['sigma_v_mps'] = 30.0, 0.1
    return array, A, fix


def test_alignment_aborts_when_the_aircraft_moves():
    array, A, fix = parked_stream(30.0, move_at=20.0)
    cfg = load_config(grade_name="ideal", alignment_s=60.0)
    state, P0 = ground_start(cfg, array, 0.0, fix, A[:10], 0.0, 100.0)
    ins = GfIns(cfg, array, state, P0, 100.0)
    with pytest.raises(AlignmentError, match=r"t = 20\.\d+ s.*motion"):
        ins.add_imu(A)


def test_parked_ideal_sensors_stay_at_numerical_level():
    """Ideal sensors, parked, aligned with zero velocity / zero rate: nothing to estimate,
    so the filter's corrections stay at round-off and the solution does not move."""
    array, A, fix = parked_stream(120.0)
    cfg = load_config(grade_name="ideal", alignment_s=60.0)
    state, P0 = ground_start(cfg, array, 0.0, fix, A[:10], 0.0, 100.0)
    ins = GfIns(cfg, array, state, P0, 100.0)
    ins.add_imu(A)
    s = ins.states[-1]
    e = earth.position_error_ned(s['lat_rad'], s['lon_rad'], s['h_m'], fix['lat_rad'], 0.0, fix['h_m'])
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
    from nav.realign import triad
    from nav.rotation import mat_from_euler
    for roll, heading in [(0.0, 0.3), (np.radians(30), 2.0), (np.radians(-25), -2.5)]:
        C_nb = mat_from_euler(roll, 0.0, heading)
        # a level turn: lift along -z_b balances gravity and the centripetal acceleration
        f_n = C_nb @ np.array([0.0, 0.0, -9.81 / np.cos(roll)])
        f_b = C_nb.T @ f_n
        # exact pairs: the rotation is recovered to round-off
        assert np.allclose(triad(f_b, f_n, heading), C_nb, atol=1e-12)


def test_gps_outage_is_reported_and_survived():
    """The gyro-free INS cannot bridge the 30 s outage (the angular random walk of the
    integrated rate), so the filter must say so, re-align from GPS afterwards and be back
    to normal accuracy."""
    profile = load_profile("c172x-gps-outage-turns")
    run, res, mode = run_seed(profile, 1)
    summ = res.summary
    start, end = profile.gps.outages_s[0]
    # flagged, at the outage's end or later (before it the filter is consistent)
    assert summ["diverged"] and summ["diverged_at_s"] >= start
    # re-alignment only once GPS is back, and every rejected fix is counted
    assert summ["realignments"] >= 1 and all(t >= end for t in summ["realigned_at_s"])
    assert summ["rejected"] == int((~res.innovations['accepted']).sum()) > 0
    ch, t_s = errors(run, res, mode)
    late = t_s >= t_s[-1] - 60.0
    # the last minute, long after the recovery: as good as an uninterrupted flight (the
    # default profile's bounds: 10 m horizontal, 3 deg attitude)
    e_r = ch["pos"][0][late]
    assert np.sqrt(np.mean(np.sum(e_r[:, :2] ** 2, 1))) < 10.0
    assert np.degrees(np.sqrt(np.mean(ch["att"][0][late] ** 2, 0))).max() < 3.0
