"""gfbench score: the errors, sigmas, consistency figures and divergence rules of a run.

The statistics are checked on a synthetic nav solution (the real truth plus errors drawn
with known sigmas), where what a correct scorer must find is known in advance; the real
filter's run is checked for the document the issue asks for and against what is physical
(GPS alone is as good as its receiver sigmas, the integrated solution better); MCAP files
are scored through mcaplog.read_run exactly like the offline run they record.
"""
import json
import math

import numpy as np
import pytest

from bench.profile import DEFAULT_PROFILE, load_profile
from gfbench.cli import main as cli
from gfbench.eval.score import DIVERGENCE_S, SETTLE_AIR_START_S, format_text, score
from gfbench.log.runlog import LogWriter, RunLog, read_run
from helpers import offline_run, write_log
from nav import earth
from nav.rotation import quat_from_rotvec, quat_mul
from nav.states import COVARIANCE_BLOCKS, COVARIANCE_DTYPE, INNOVATION_DTYPE, UPPER3, nav_dtype
from nav.stats import chi2_ppf

P1 = math.erf(1 / math.sqrt(2))
# the synthetic errors' 1-sigma per channel: north, east, down (m), vN, vE, vD (m/s),
# eps N, E, D (rad), omega x, y, z (rad/s)
SIGMA = np.array([3.0, 2.0, 4.0, 0.2, 0.2, 0.1, *np.radians([1.0, 1.0, 0.5]), 0.02, 0.02, 0.01])
SIGMA_KEYS = ('north_m', 'east_m', 'down_m', 'vn_mps', 've_mps', 'vd_mps', 'eps_n_deg',
              'eps_e_deg', 'eps_d_deg', 'omega_x_radps', 'omega_y_radps', 'omega_z_radps')


@pytest.fixture(scope='module')
def real():
    return offline_run(1)


@pytest.fixture(scope='module')
def mcap(real, tmp_path_factory):
    run, res, log = real
    return write_log(tmp_path_factory.mktemp('score') / 'run.mcap', run, res, log.meta['filter'])


# every block's correlation for the full-block NEES: |rho| = 0.9 between each pair, the
# third axis of the opposite sign (the signs must survive the position's N, E, D scaling);
# its eigenvalues are 1 + 2 rho, 1 - rho, 1 - rho
RHO = 0.9
CORRELATION = np.array([[1.0, RHO, -RHO], [RHO, 1.0, -RHO], [-RHO, -RHO, 1.0]])


def synthetic(log, seed=7, inflate=None, on_ground=True, correlation=None):
    """The run's truth at 10 Hz as a nav solution with N(0, SIGMA^2) errors, built here
    with the WGS-84 radii independently of the scorer; inflate = (t0, t1, factor). With a
    correlation matrix, each block's errors are N(0, D R D) (D: its SIGMA), and that
    covariance is recorded with them."""
    rng = np.random.default_rng(seed)
    T = log.truth[::10].copy()
    if not on_ground:
        T['on_ground'] = False
    n = len(T)
    e = rng.normal(size=(n, 12))
    if correlation is not None:
        L = np.linalg.cholesky(correlation)
        e = np.hstack([e[:, k:k + 3] @ L.T for k in range(0, 12, 3)])
    e *= SIGMA
    if inflate:
        t0, t1, factor = inflate
        e[(T['t_s'] >= t0) & (T['t_s'] < t1)] *= factor
    s2 = np.sin(T['lat_rad']) ** 2
    R_N = earth.A / np.sqrt(1 - earth.E2 * s2)
    R_M = R_N * (1 - earth.E2) / (1 - earth.E2 * s2)
    to_lat, to_lon = 1 / (R_M + T['h_m']), 1 / ((R_N + T['h_m']) * np.cos(T['lat_rad']))
    S = np.zeros(n, nav_dtype(6))
    S['t_s'] = T['t_s']
    S['lat_rad'] = T['lat_rad'] + e[:, 0] * to_lat
    S['lon_rad'] = T['lon_rad'] + e[:, 1] * to_lon
    S['h_m'] = T['h_m'] - e[:, 2]
    S['v_n'] = T['v_n'] + e[:, 3:6]
    # C_hat = exp(-[eps x]) C: a rotation by -eps in n, applied after C
    S['q_nb'] = [quat_mul(quat_from_rotvec(-eps), q) for eps, q in zip(e[:, 6:9], T['q_nb'])]
    S['omega_ib_b'] = T['omega_ib_b'] + e[:, 9:12]
    S['sigma_r'] = np.c_[SIGMA[0] * to_lat, SIGMA[1] * to_lon, np.full(n, SIGMA[2])]
    S['sigma_v'], S['sigma_eps'], S['sigma_omega'] = SIGMA[3:6], SIGMA[6:9], SIGMA[9:12]
    summary = {'fixes': 0, 'rejected': 0, 'nis_mean': None, 'diverged': False,
               'diverged_at_s': None, 'divergence_reason': None}
    cov = None
    if correlation is not None:
        cov = np.zeros(n, COVARIANCE_DTYPE)
        cov['t_s'] = T['t_s']
        for k, name in enumerate(COVARIANCE_BLOCKS):
            D = np.diag(SIGMA[3 * k:3 * k + 3])
            cov[name] = (D @ correlation @ D)[UPPER3]
    return RunLog('<synthetic>', log.meta, T, log.gps, 0, S, np.zeros(0, INNOVATION_DTYPE),
                  summary, log.messages, None, False, (), covariances=cov)


def binomial_slack(p, n, z=5.0):
    return z * math.sqrt(p * (1 - p) / n)


def test_known_gaussian_errors_are_scored_consistent(real):
    """Errors drawn independently from N(0, sigma^2) with the sigmas in the record: every
    channel's fraction within k sigma is the Gaussian one to within 5 binomial standard
    deviations, NEES means equal their dof to 5 standard errors (var chi^2_k = 2k), RMS
    equals sigma to 5 standard errors (1 / sqrt(2n) relative). A unit slip (rad for m,
    deg for rad, a radius) or a wrong eps convention moves these by far more."""
    doc = score(synthetic(real[2]))
    n = doc['samples']['settled']
    assert n > 5000
    cons = doc['consistency']
    for k in (1, 2, 3):
        p = math.erf(k / math.sqrt(2))
        for key in SIGMA_KEYS:
            assert abs(cons[f'within_{k}sigma'][key] - p) < binomial_slack(p, n), (k, key)
    for block, dof in (('position', 3), ('velocity', 3), ('attitude', 3), ('omega', 3),
                       ('combined', 9)):
        assert abs(doc['nees'][block]['mean'] - dof) < 5 * math.sqrt(2 * dof / n), block
        # per-sample NEES inside its chi^2 95 % band 95 % of the time
        assert abs(doc['nees'][block]['inside_band95'] - 0.95) < binomial_slack(0.95, n)
    for key, sigma in zip(SIGMA_KEYS, SIGMA):
        report_sigma = math.degrees(sigma) if key.endswith('_deg') else sigma
        assert abs(doc['rms'][key] / report_sigma - 1) < 5 / math.sqrt(2 * n), key
    assert not doc['diverged'] and doc['nees_kind'] == 'diagonal'


def test_full_block_nees_of_correlated_errors_is_chi2_and_the_diagonal_one_is_not(real):
    """Each block's errors drawn from N(0, D R D) (D the record's sigmas, R CORRELATION)
    and that covariance recorded: the full-block NEES e^T P^-1 e is chi^2(3) whatever R, so
    its mean is 3 to within 5 standard errors 5 sqrt(2 * 3 / n) (n ~ 7600 settled samples:
    +-0.14) and 95 % of the samples are inside its 95 % band (5 binomial sd: +-1.3 %). The
    diagonal NEES, sum (e_i / sigma_i)^2 = u^T R u = sum_k lambda_k chi^2(1) over R's
    eigenvalues (2.8, 0.1, 0.1), is unbiased in the mean (E (e_i / sigma_i)^2 = 1 whatever
    R: 3 to within 5 sqrt(2 sum lambda^2 / n), its variance 15.7 against chi^2(3)'s 6), but
    biased low in the typical sample: most of its mass is below chi^2(3)'s and its tail
    longer, so far fewer samples are inside the band, the fraction of sum lambda_k u_k^2
    (here drawn apart from the scorer, 1e6 seeded samples: ~0.82) to 5 binomial sd."""
    doc = score(synthetic(real[2], correlation=CORRELATION))
    n = doc['samples']['settled']
    assert n > 5000 and doc['nees_kind'] == 'full'
    lam = np.linalg.eigvalsh(CORRELATION)
    u = np.random.default_rng(11).normal(size=(1_000_000, 3))
    lo, hi = chi2_ppf(0.025, 3), chi2_ppf(0.975, 3)
    q = (u * u) @ lam
    p_diagonal = float(((q >= lo) & (q <= hi)).mean())
    assert p_diagonal < 0.85           # the case this test is about: far from 0.95
    for block in ('position', 'velocity', 'attitude', 'omega'):
        full, diagonal = doc['nees'][block], doc['nees_diagonal'][block]
        assert abs(full['mean'] - 3) < 5 * math.sqrt(2 * 3 / n), block
        assert abs(full['inside_band95'] - 0.95) < binomial_slack(0.95, n), block
        assert abs(diagonal['mean'] - 3) < 5 * math.sqrt(2 * np.sum(lam ** 2) / n), block
        assert abs(diagonal['inside_band95'] - p_diagonal) < binomial_slack(p_diagonal, n), block
    # the headline is the full blocks' combined figure (9 dof: the sum of three chi^2(3),
    # independent here); its kind is said in the text too
    assert doc['nees_dof'] == 9 and abs(doc['nees_mean'] - 9) < 5 * math.sqrt(2 * 9 / n)
    assert 'NEES attitude (3 dof, full 3x3 blocks)' in format_text(doc)


def test_euler_errors_follow_from_eps(real):
    """Roll/pitch/heading errors are Euler differences, not eps: to first order
    droll = -(cos psi eps_N + sin psi eps_E) / cos theta, dpitch = sin psi eps_N - cos psi
    eps_E, dheading = -eps_D + sin theta droll. With equal 1 deg tilt sigmas and pitch
    within +-15 deg, roll and pitch RMS are 1 deg to within the 1/cos^2 theta excess and
    sampling (10 %), heading RMS is 0.5 deg plus at most sin^2 15 deg x 1 deg^2 of
    variance (up to +25 %)."""
    doc = score(synthetic(real[2]))
    assert 0.95 < doc['rms']['roll_deg'] < 1.10
    assert 0.95 < doc['rms']['pitch_deg'] < 1.10
    assert 0.47 < doc['rms']['heading_deg'] < 0.5 * 1.25


def test_gps_alone_is_as_good_as_its_receiver_and_the_filter_better(real):
    """The GPS fixes are truth plus white noise of the receiver sigmas (bench.sensors):
    scored alone they are within 1 sigma 68.3 % of the time (5 binomial sd over the
    settled fixes) with RMS = sigma (5 standard errors). The integrated solution beats GPS
    alone (the paper's conclusion), by far on position."""
    run, res, log = real
    doc = score(log)
    n = len(log.gps[log.gps['t_s'] >= doc['settle_s']])
    lat = float(log.truth['lat_rad'][0])
    R_N, R_M = earth.radii(lat)
    h = float(np.mean(log.truth['h_m']))
    expected = {'north_m': 5e-6 * (R_M + h), 'east_m': 5e-6 * (R_N + h) * math.cos(lat),
                'down_m': 30.0, 'vn_mps': 0.1, 've_mps': 0.1, 'vd_mps': 0.1}
    for key, sigma in expected.items():
        assert abs(doc['consistency']['gps_within_1sigma'][key] - P1) < binomial_slack(P1, n), key
        assert abs(doc['gps_rms'][key] / sigma - 1) < 5 / math.sqrt(2 * n), key
    assert doc['rms']['horizontal_m'] < doc['gps_rms']['horizontal_m'] / 3
    assert doc['rms']['down_m'] < doc['gps_rms']['down_m'] / 3


def test_score_document_has_the_issue_keys(real):
    doc = json.loads(json.dumps(score(real[2]), allow_nan=False))   # strict JSON
    channels = ('north_m', 'east_m', 'down_m', 'horizontal_m', 'vn_mps', 've_mps', 'vd_mps',
                'roll_deg', 'pitch_deg', 'heading_deg')
    assert (doc['profile'], doc['seed'], doc['grade'], doc['filter']) == \
        (DEFAULT_PROFILE, 1, 'paper', 'fixed-wing')
    assert doc['duration_s'] == pytest.approx(load_profile(DEFAULT_PROFILE).duration_s)
    assert set(channels) <= set(doc['rms'])
    assert {'north_m', 'east_m', 'down_m', 'horizontal_m'} <= set(doc['gps_rms'])
    # every channel the filter has a sigma for, attitude as eps (its sigma is eps')
    assert set(SIGMA_KEYS) == set(doc['within_1sigma'])
    assert all(0 <= f <= 1 for f in doc['within_1sigma'].values())
    # the settled fixes' mean NIS, recomputed from the innovations
    inn = real[2].innovations
    assert doc['nis_mean'] == pytest.approx(inn['nis'][inn['t_s'] >= doc['settle_s']].mean())
    assert doc['nees_mean'] > 0 and isinstance(doc['diverged'], bool)
    assert set(doc['messages']) == {'published', 'received', 'lost', 'malformed'}


def test_settled_window_starts_at_take_off_or_after_an_air_start(real):
    log = real[2]
    doc = score(log)
    scored = log.truth[::10]        # the truth at the 10 Hz nav samples
    t, ground = scored['t_s'], scored['on_ground']
    k = int(np.searchsorted(t, doc['settle_s']))
    # the first scored sample off the ground; on it at every one before
    assert not ground[k] and ground[:k].all()
    air = score(synthetic(log, on_ground=False))
    assert air['settle_s'] == pytest.approx(log.truth['t_s'][0] + SETTLE_AIR_START_S)
    assert score(log, settle_s=200.0)['samples']['settled'] == np.sum(log.states['t_s'] >= 200)


def test_nees_divergence_needs_a_sustained_excess(real):
    """Errors 5x their sigma: the NEES is 25 chi^2(3), above the 99.9 % point 16.27 with
    probability P(chi^2(3) > 0.65) = 0.885. The rule (more than half of a DIVERGENCE_S
    window above) fires once 0.5 / 0.885 of a window has passed, within the window;
    an excess lasting 0.4 of a window (at most 35 % above) never does."""
    log = real[2]
    t0 = 300.0
    long = score(synthetic(log, inflate=(t0, t0 + 2 * DIVERGENCE_S, 5.0)))
    d = long['divergence']['nees']
    assert long['diverged'] and d['diverged']
    assert t0 + 0.5 * DIVERGENCE_S < d['at_s'] < t0 + DIVERGENCE_S
    assert 'NEES' in d['reason'] and '99.9' in d['rule']
    short = score(synthetic(log, inflate=(t0, t0 + 0.4 * DIVERGENCE_S, 5.0)))
    assert not short['diverged']


def test_mcap_log_scores_like_the_offline_run(real, mcap):
    """The bus carries the samples bit-identically (wire), so the score of the MCAP equals
    the offline one; only where the run came from and its message counts differ."""
    log = read_run(mcap)
    assert not log.truncated and not log.problems
    a, b = score(log), score(real[2])
    bus_only = {'run_id', 'source', 'path', 'messages', 'samples'}

    def common(doc):
        return {k: {n: common(d) for n, d in v.items()} if k == 'by_ins' else v
                for k, v in doc.items() if k not in bus_only}
    assert common(a) == common(b)
    # by_ins holds the main INS's document itself (the only INS here)
    assert list(a['by_ins']) == ['gf'] and common(a['by_ins']['gf']) == \
        {k: v for k, v in common(a).items() if k != 'by_ins'}
    m = a['messages']
    assert m['published'] == m['received'] > 0 and m['lost'] == m['malformed'] == 0


def test_a_log_without_covariances_scores_with_diagonal_nees_and_says_so(real, mcap, tmp_path):
    """A log from before the nav's covariance records (no nav/covariance channel) still
    loads and scores: its NEES is the diagonal one, the same figures as those beside the
    full-block ones of the log that has them, and the document and the text say why."""
    run, res, log = real
    old = read_run(write_log(tmp_path / 'old.mcap', run, res, log.meta['filter'],
                             covariance=False))
    assert old.covariances is None and not old.problems
    doc, new = score(old), score(read_run(mcap))
    assert new['nees_kind'] == 'full' and doc['nees_kind'] == 'diagonal'
    assert doc['nees'] == doc['nees_diagonal'] == new['nees_diagonal']
    assert doc['nees_mean'] == new['nees_diagonal']['combined']['mean']
    assert 'no nav/covariance' in doc['nees_basis']
    assert 'diagonal NEES only' in format_text(doc)


def test_truncated_mcap_is_scored_as_far_as_it_goes(mcap, tmp_path, capsys):
    cut = tmp_path / 'cut.mcap'
    data = mcap.read_bytes()
    cut.write_bytes(data[:len(data) // 2])
    doc = score(read_run(cut))
    assert doc['truncated'] and any('ends early' in p for p in doc['problems'])
    assert 0 < doc['duration_s'] < 0.8 * load_profile(DEFAULT_PROFILE).duration_s
    assert cli.main(['score', str(cut)]) == 0
    assert 'TRUNCATED' in capsys.readouterr().out


def test_a_file_that_is_not_a_run_log_is_a_clear_error(tmp_path, capsys):
    text = tmp_path / 'notes.mcap'
    text.write_text('not a log')
    assert cli.main(['score', str(text)]) == 2
    err = capsys.readouterr().err
    assert str(text) in err and 'not an MCAP' in err and 'Traceback' not in err
    empty = tmp_path / 'empty.mcap'
    writer = LogWriter(empty)
    writer.document('control', {'type': 'start', 'role': 'bench', 'run_id': 'x', 't_s': 0.0}, 0.0)
    writer.close()
    assert cli.main(['score', str(empty), '--json']) == 2
    err = capsys.readouterr().err
    assert str(empty) in err and 'truth' in err and 'nav/state' in err
