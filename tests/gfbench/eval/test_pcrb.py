"""The posterior Cramer-Rao bound: the recursion it is, the noise-free run that computes it,
and an ensemble against it (gfbench.eval.pcrb)."""
import json
import math

import numpy as np
import pytest

from gfbench.cli import main as cli
from gfbench.eval import pcrb
from gfbench.eval.montecarlo import run_ensemble, summary
from gfbench.eval.tracks import NAV_CHANNELS, Track, nav_track
from gfbench.offline.pipeline import NavResult, stream
from gfbench.offline.runs import runlog_from_offline
from helpers import air_profile, write_profile
from nav import kalman
from nav.runner import NavRunner
from nav.states import NavState
from nav.stats import chi2_ppf

# An air start flying straight, then two 90 deg turns: the settled window (60 s after the
# start) holds a straight leg and both turns.
PCRB_PROFILE = air_profile('pcrb-air', 'air start at 1000 m, straight for 70 s, then two turns',
                           150, ((70, 90), (110, 0)))

BOUND_CHANNELS = [i for i, c in enumerate(NAV_CHANNELS) if c.group != 'euler']


@pytest.fixture(scope='module')
def profile(tmp_path_factory):
    return write_profile(tmp_path_factory.mktemp('profiles'), PCRB_PROFILE)


def window_rms(x, track, settle_s):
    """RMS over the window t >= settle_s, per column of x (samples, channels)."""
    return np.sqrt(np.mean(x[track.t_s >= settle_s] ** 2, axis=0))


# -- the recursion ------------------------------------------------------------------------
def test_a_random_walk_measured_directly_reaches_the_algebraic_riccati_bound():
    """x' = w (white, PSD q), z = x + v (variance r) every dt: the Kalman recursion of
    nav.kalman converges to the algebraic Riccati equation's posterior variance
    P+ = P- r / (P- + r), P- = (qd + sqrt(qd^2 + 4 qd r)) / 2 with qd = q dt (the positive
    root of P-^2 - qd P- - qd r = 0), and at every step its inverse is the PCRB's
    information recursion J' = (qd + 1 / J)^-1 + 1 / r (Tichavsky et al.)."""
    q, r, dt = 0.3, 2.0, 0.1
    Phi, Qd = kalman.discretise(np.zeros((1, 1)), np.eye(1), np.array([[q]]), dt)
    H, R = np.eye(1), np.array([[r]])
    P, J = np.array([[100.0]]), 1 / 100.0
    for _ in range(2000):
        P = kalman.predict(P, Phi, Qd)
        P = kalman.update(np.zeros(1), P, np.zeros(1), H, R)[1]
        J = 1 / (q * dt + 1 / J) + 1 / r
        assert P[0, 0] == pytest.approx(1 / J, rel=1e-12)
    qd = q * dt
    prior = (qd + math.sqrt(qd * qd + 4 * qd * r)) / 2
    assert P[0, 0] == pytest.approx(prior * r / (prior + r), rel=1e-12)


def test_the_kalman_covariance_is_the_information_recursion_of_a_coupled_model():
    """Position and velocity driven by white acceleration, position measured: Phi and Qd of
    nav.kalman.discretise are exact here (F^2 = 0 ends the series), and the Joseph-form
    covariance is the inverse of J' = (Qd + Phi J^-1 Phi^T)^-1 + H^T R^-1 H at every step."""
    F = np.array([[0.0, 1.0], [0.0, 0.0]])
    G = np.array([[0.0], [1.0]])
    Phi, Qd = kalman.discretise(F, G, np.array([[0.5]]), 0.1)
    H, R = np.array([[1.0, 0.0]]), np.array([[4.0]])
    P = np.diag([25.0, 4.0])
    J = np.linalg.inv(P)
    for _ in range(300):
        P = kalman.predict(P, Phi, Qd)
        P = kalman.update(np.zeros(2), P, np.zeros(1), H, R)[1]
        J = np.linalg.inv(Qd + Phi @ np.linalg.inv(J) @ Phi.T) + H.T @ H / R[0, 0]
        np.testing.assert_allclose(P, np.linalg.inv(J), rtol=1e-9)


# -- the noise-free run -------------------------------------------------------------------
def pinned_track(profile):
    """The GF-INS's truth-fed run with its solution set back onto the truth at the end of
    every epoch: the recursion linearised about the truth itself (what the no-hook
    design approximates)."""
    run, _, cfg = pcrb.truth_fed(profile)
    truth, rate = run.truth, profile.imu.rate_hz
    runner = NavRunner(cfg, run.array, rate, run.start)
    for item in stream(run):
        if item[0] == 'gps':
            runner.on_gps(item[1])
            continue
        for j in range(len(item[1])):       # sample by sample: each epoch's end is seen
            before = runner.filter.ins.t if runner.filter else None
            runner.on_imu(item[1][j:j + 1], item[2][j:j + 1])
            f = runner.filter
            if f is not None and f.ins.t != before:
                r = truth[int(round(f.ins.t * rate))]
                f.ins.set_state(NavState(f.ins.t, r['lat_rad'], r['lon_rad'], r['h_m'],
                                         r['v_n'].copy(), r['q_nb'].copy(),
                                         r['omega_ib_b'].copy(), np.zeros(run.array.size)))
    res = NavResult(*runner.results())
    return nav_track(runlog_from_offline(run, res, cfg.mode)).track


def test_the_noise_free_run_is_the_recursion_about_the_truth(profile):
    """The fixed-wing GF-INS's truth-fed run fuses every fix, and its solution is off the
    truth only by what the lateral-velocity aiding makes of the flight's true sideslip
    (position within 0.1 sigma: GPS fixes equal to the truth hold it; the attitude offset
    well inside MAX_OFFSET_RAD). Its sigma is that of the recursion pinned to the truth
    every epoch to within the attitude offset d (rad) of the window: F and H rotate with
    the attitude, so an offset d moves them, and the bound, by ~d of themselves at most."""
    bound = pcrb.pcrb(profile)
    assert bound.refused is None
    assert bound.summary['rejected'] == bound.summary['realignments'] == 0
    t = bound.track
    d = pcrb.attitude_offset_rms(t, bound.settle_s)
    assert d < pcrb.MAX_OFFSET_RAD / 5
    offset = window_rms(t.error / t.sigma, t, bound.settle_s)
    assert (offset[t.columns('position')] < 0.1).all(), offset
    pinned = pinned_track(profile)
    np.testing.assert_array_equal(pinned.t_s, t.t_s)
    cols = BOUND_CHANNELS
    ratio = (window_rms(t.sigma, t, bound.settle_s)[cols]
             / window_rms(pinned.sigma, pinned, bound.settle_s)[cols])
    assert np.abs(ratio - 1).max() <= d, dict(zip([NAV_CHANNELS[i].key for i in cols], ratio))


def test_without_pseudo_measurements_the_noise_free_run_stays_on_the_truth(profile):
    """The gyro INS aided by GPS alone: every measurement's value is then the truth's, so
    the truth-fed solution stays on the truth but for the fixes' MAVLink rounding (1 cm of
    metres of sigma) and the second-order mean of the specific force the filter adds from
    its own P (nav.errormodel.second_order_terms: the expected effect of errors it only
    believes in, 0.1-0.3 sigma of velocity and attitude measured). Position within 0.1
    sigma (RMS over the window), and the attitude, the linearisation point F and H turn
    with, within MAX_OFFSET_RAD / 20 (0.04 deg measured): the bound is then the
    recursion's about the truth to ~1e-3 of itself (the GF-INS's pinned test above)."""
    bound = pcrb.pcrb(profile, mode='paper', ins='gyro')
    assert bound.refused is None
    t = bound.track
    offset = window_rms(t.error / t.sigma, t, bound.settle_s)
    assert (offset[t.columns('position')] < 0.1).all(), offset
    assert pcrb.attitude_offset_rms(t, bound.settle_s) < pcrb.MAX_OFFSET_RAD / 20


def test_gyros_lower_the_attitude_bound(profile):
    """On the same flight, the consumer gyro INS's attitude bound is below the GF-INS's:
    its attitude integrates measured rates (white noise 0.01 deg/s/sqrt(Hz)) where the
    GF-INS's integrates twice an angular acceleration from accelerometers 0.1 m apart."""
    gf, gyro = pcrb.pcrb(profile), pcrb.pcrb(profile, ins='gyro')
    assert gf.refused is None and gyro.refused is None
    att = gf.track.columns('attitude')
    assert (window_rms(gyro.track.sigma, gyro.track, gyro.settle_s)[att]
            < window_rms(gf.track.sigma, gf.track, gf.settle_s)[att]).all()


def test_a_bound_is_refused_with_the_reason():
    """Gated or re-aligned fixes, a divergence, an attitude off the truth beyond
    MAX_OFFSET_RAD, or an empty window: each is refused, saying which."""
    n = 5
    t = np.arange(n, dtype=float)
    error, sigma = np.zeros((n, len(NAV_CHANNELS))), np.ones((n, len(NAV_CHANNELS)))
    track = Track(t, error, sigma, NAV_CHANNELS)
    clean = {'rejected': 0, 'realignments': 0, 'stale_fixes': 0, 'diverged': False}
    assert pcrb.refusal(track, 0.0, clean) is None
    assert 'realignments 2' in pcrb.refusal(track, 0.0, {**clean, 'realignments': 2})
    assert 'rejected 1' in pcrb.refusal(track, 0.0, {**clean, 'rejected': 1})
    why = pcrb.refusal(track, 0.0, {**clean, 'diverged': True, 'diverged_at_s': 3.0,
                                    'divergence_reason': 'mean NIS'})
    assert 'diverged at 3.0 s' in why and 'mean NIS' in why
    off = error.copy()
    off[:, track.index('eps_d_deg')] = 1.01 * pcrb.MAX_OFFSET_RAD
    assert 'off the truth' in pcrb.refusal(Track(t, off, sigma, NAV_CHANNELS), 0.0, clean)
    assert 'no sample in the window' in pcrb.refusal(track, n + 1.0, clean)
    # a refused bound gives no figures, only why
    doc = pcrb.ensemble_summary(None, pcrb.Bound(None, math.nan, clean, 'no solution'))
    assert doc['channels'] == {} and pcrb.lines({'pcrb': doc}) == ['PCRB: refused: no solution']


# -- an ensemble against it ---------------------------------------------------------------
SEEDS = 6


def test_an_ensemble_is_not_below_its_bound(profile):
    """The filter's RMS error over the seeds is not below sqrt(PCRB) beyond what SEEDS seeds
    allow, and the bound is the filter's own sigma to the linearisation's difference.

    An estimator whose errors have at least the bound's variance has, per channel, a mean
    square over n seeds (and the window) of at least PCRB chi^2(k) / k, k >= n: each seed's
    window mean is at least one independent chi^2(1), and more effective samples per seed
    only tighten it. So efficiency^2 >= chi^2_0.001(n) / n at 0.1 % per channel (12
    channels: ~1 % for the test) holds for any seed set, unless the bound is not one.
    The filter's P is the same recursion linearised about its own solution, ~its 2 deg of
    attitude error off the truth: F and H differ by ~sin 2 deg = 3.5 %, so the bound is
    within 5 % of the filter's RMS sigma, from below as much as from above."""
    bound = pcrb.pcrb(profile)
    ens = run_ensemble(profile, range(1, SEEDS + 1), workers=1)
    doc = summary(ens)
    assert doc['completed'] == SEEDS and doc['diverged'] == 0
    mc = pcrb.ensemble_summary(ens, bound)
    assert mc['refused'] is None
    floor = math.sqrt(chi2_ppf(0.001, SEEDS) / SEEDS)
    for key, c in mc['channels'].items():
        assert c['efficiency'] >= floor, (key, c)
        assert abs(c['sqrt_pcrb'] / doc['channels'][key]['rms_sigma'] - 1) <= 0.05, (key, c)


def test_montecarlo_reports_the_bound(profile, tmp_path, capsys):
    """`gfbench montecarlo` prints and writes the bound beside the RMS; --no-pcrb skips it."""
    out = tmp_path / 'mc'
    assert cli.main(['montecarlo', profile.path, '--runs', '1', '--workers', '1', '-o',
                     str(out)]) == 0
    text = capsys.readouterr().out
    assert 'sqrt PCRB' in text and 'eps_d_deg' in text
    doc = json.loads((out / 'montecarlo.json').read_text())['pcrb']
    assert doc['refused'] is None and set(doc['channels']) == {
        NAV_CHANNELS[i].key for i in BOUND_CHANNELS}
    assert 'posterior Cramer-Rao bound' in (out / 'index.html').read_text()
    assert cli.main(['montecarlo', profile.path, '--runs', '1', '--workers', '1', '-o',
                     str(out), '--no-pcrb', '--json']) == 0
    assert 'pcrb' not in json.loads(capsys.readouterr().out)
