"""The filter's model of its errors beyond the linear filter of eq. (26)-(28): the
scale-factor states, the second-order means and variances, the sideslip's correlation,
and the checks of a re-aligned or drifting attitude. Each against an independent
computation: Monte Carlo over seeded Gaussian errors, exact closed forms, constructed
attitudes."""
from dataclasses import replace

import numpy as np
import pytest

from bench.sensors import gauss_markov
from nav import measurements, realign
from nav.accel_array import cube
from nav.config import load_config
from nav.control import AttitudeCheck, LateralAiding
from nav.errormodel import second_order_terms
from nav.filter import GfIns
from nav.measurements import gm_white_sigma
from nav.mechanisation import GyroStrapdown, Strapdown
from nav.rotation import mat_from_euler, mat_from_quat, quat_from_mat, quat_from_rotvec
from nav.sensor_spec import bias_walk_psd
from nav.states import DW, EPS, NavState, initial_covariance


def random_covariance(rng, n, scales):
    A = rng.normal(size=(n, n))
    Q, _ = np.linalg.qr(A)
    corr = Q @ np.diag(rng.uniform(0.1, 1.5, n)) @ Q.T
    return np.diag(scales) @ corr @ np.diag(scales)


def true_rotations(eps):
    """C_nb C_nb_hat^T of attitude errors eps (k, 3) as the nav package defines them: the
    tilt (eps_N, eps_E, 0), then the heading eps_D about D."""
    tilt = eps.copy()
    tilt[:, 2] = 0.0
    heading = np.zeros_like(eps)
    heading[:, 2] = eps[:, 2]
    return np.array([mat_from_quat(quat_from_rotvec(h)) @ mat_from_quat(quat_from_rotvec(t))
                     for h, t in zip(heading, tilt)])


def test_the_specific_force_second_order_terms_match_monte_carlo():
    # the truth about a fixed estimate: C_nb = R(eps_D e_D) R(eps_t) C_nb_hat, f_b = f_b_hat
    # - df_b, errors drawn from P (2e5 draws: the mean's standard error ~0.3 % of the term)
    rng = np.random.default_rng(3)
    C_hat = mat_from_euler(0.4, 0.1, 1.0)
    fb_hat = np.array([0.5, 0.2, -9.6])
    fn_hat = C_hat @ fb_hat
    n = 12                                   # [dr, dv, eps, df_b]: w = C_hat df_b
    F = np.zeros((n, n))
    F[3:6, 9:12] = C_hat
    P = random_covariance(rng, n, np.r_[np.full(6, 0.1), np.full(3, 0.05), np.full(3, 0.3)])
    X = rng.multivariate_normal(np.zeros(n), P, 200_000)
    eps, dfb = X[:, 6:9], X[:, 9:12]
    C = true_rotations(eps) @ C_hat
    f_true = np.einsum('kij,kj->ki', C, fb_hat - dfb)
    second = f_true - fn_hat - (np.cross(eps, fn_hat) - dfb @ C_hat.T)
    se = second.std(0) / np.sqrt(len(second))
    mean, cov = second_order_terms(P, F, fn_hat)
    assert np.all(np.abs(second.mean(0) - mean) < 4 * se)
    # the spread: a quadratic form's covariance, sampling error ~sqrt(2 / N) x ~3 (its
    # kurtosis) ~1 % of the largest term, the third-order rest (|eps| ~0.05) ~1 %
    # (measured 0.5 %)
    assert np.allclose(cov, np.cov(second.T), rtol=0, atol=0.02 * np.abs(cov).max())


def test_the_lateral_velocity_second_order_terms_match_monte_carlo():
    rng = np.random.default_rng(5)
    C_hat = mat_from_euler(0.3, 0.05, 0.7)
    v_hat = C_hat @ np.array([50.0, 0.0, 3.0])
    P = random_covariance(rng, 6, np.r_[np.full(3, 0.3), np.full(3, 0.03)])
    X = rng.multivariate_normal(np.zeros(6), P, 200_000)
    dv, eps = X[:, :3], X[:, 3:]
    y_true = true_rotations(eps) @ C_hat[:, 1]
    z = C_hat[:, 1] @ v_hat - np.einsum('ki,ki->k', y_true, v_hat - dv)
    _, H, _ = measurements.lateral_velocity(v_hat, C_hat, 1.0, 9)
    rest = z - dv @ H[0, 3:6] - eps @ H[0, 6:9]
    full = np.zeros((9, 9))                  # the velocity and attitude errors: states 3-8
    full[3:, 3:] = P
    mean, var = measurements.lateral_velocity_second_order(v_hat, C_hat, full)
    se = rest.std() / np.sqrt(len(rest))
    assert abs(rest.mean() - mean) < 4 * se
    # the variance of a quadratic form: its own sampling error, ~sqrt(2 / N) x 3 (kurtosis)
    assert var == pytest.approx(rest.var(), rel=0.03)


def test_the_sideslip_information_has_its_two_limits():
    sigma, tau, dt = 0.15, 5.0, 0.1
    # over a window T >> tau, a Gauss-Markov error averages down as white noise of
    # sigma sqrt(2 tau / dt); over one sample it is one sample's worth, sigma
    assert gm_white_sigma(sigma, tau, dt, 1e6) == pytest.approx(sigma * np.sqrt(2 * tau / dt),
                                                                rel=1e-5)
    assert gm_white_sigma(sigma, tau, dt, np.inf) == sigma * np.sqrt(2 * tau / dt)
    assert gm_white_sigma(sigma, tau, dt, dt) == pytest.approx(sigma, rel=0.02)
    # and between them it grows with the window
    T = np.array([0.1, 0.5, 2.0, 10.0, 100.0])
    s = [gm_white_sigma(sigma, tau, dt, x) for x in T]
    assert np.all(np.diff(s) > 0)


def side_force_aiding(**fields):
    cfg = replace(load_config(mode="fixed-wing"), **fields)
    return LateralAiding(cfg, DW), cfg


def test_the_sideslip_sigma_grows_with_the_side_force_about_its_trim():
    """The manoeuvres' sideslip sigma is hypot(sigma, k df_y), df_y the body-y specific
    force about its exponential mean over the trim time: at the first epoch df_y = 0; a step
    D of f_y then leaves D e^(-m dt / tau) after m epochs (the mean's closed form); without a
    trim time the whole f_y counts."""
    aiding, cfg = side_force_aiding(lateral_velocity_side_force_trim_s=20.0)
    sigma, k, dt = cfg.lateral_velocity_sigma_mps, cfg.lateral_velocity_side_force_s, cfg.epoch_s
    assert aiding._manoeuvre_sigma(0.3) == pytest.approx(sigma, rel=1e-12)
    step = 0.5
    for m in range(1, 31):
        s = aiding._manoeuvre_sigma(0.3 + step)
        assert s == pytest.approx(np.hypot(sigma, k * step * np.exp(-m * dt / 20.0)), rel=1e-9)
    plain, _ = side_force_aiding(lateral_velocity_side_force_trim_s=0.0)
    for f_y in (0.0, 0.2, -1.5):
        assert plain._manoeuvre_sigma(f_y) == pytest.approx(np.hypot(sigma, k * f_y), rel=1e-12)


def test_the_side_force_is_read_in_the_body_frame_from_the_outputs():
    """The aiding's f_y: ideal cube outputs of a known body specific force at a constant
    rate (the lever arms' centripetal part in every output) give that f_b back, to
    round-off; in a roll the block's mean f_n turned back by its end attitude would not."""
    array = cube(0.1)
    f_b, omega = np.array([0.4, -1.3, -9.6]), np.array([0.9, -0.2, 0.3])
    A = array.measure(f_b, np.zeros(3), omega)
    state = NavState(0.0, 0.7, 0.1, 1000.0, np.array([50.0, 0, 0]), quat_from_mat(np.eye(3)),
                     omega, np.zeros(6))
    assert np.allclose(Strapdown(array, state).specific_force_b(A), f_b, atol=1e-12)
    gyro = GyroStrapdown(replace(state, b=np.full(6, 0.01)))
    row = np.r_[omega, f_b] + 0.01
    assert np.allclose(gyro.specific_force_b(row), f_b, atol=1e-12)


def test_a_gauss_markov_instability_is_walked_with_its_driving_noise():
    # the bench's Gauss-Markov bias (sigma 10 ug, tau 300 s, the tactical grade's): its
    # change over t << tau has the variance 2 sigma^2 (1 - e^(-t/tau)) ~ q t of the
    # filter's walk; 4000 channels x 20 s at 10 Hz: sampling error of the variance ~2 %
    sigma, tau, t = 10e-6 * 9.80665, 300.0, 20.0
    x = gauss_markov(201, 4000, sigma, tau, 0.1, np.random.default_rng(7))
    change = x[-1] - x[0]
    assert np.var(change) == pytest.approx(bias_walk_psd(sigma, tau) * t, rel=0.1)


def level_ins(grade, mode):
    """A GF-INS flying north at 50 m/s, level, from a known state (1e-4 m/s^2 of bias)."""
    array = cube(0.1)
    cfg = load_config(grade_name=grade, mode=mode)
    state = NavState(0.0, 0.7, 0.1, 1000.0, np.array([50.0, 0.0, 0.0]),
                     quat_from_mat(np.eye(3)), np.zeros(3), np.zeros(6))
    P0 = initial_covariance(array, [1e-6, 1e-6, 10.0], 0.1, 0.01, 0.01, 0.01, 1e-4)
    return GfIns(cfg, array, state, P0, 100.0, align=False), array


def test_the_scale_factors_move_the_biases_coherently():
    """eq. (23)'s b_j = dbr_j + dsr_j A_j with a constant dsr_j: two steps of the outputs
    A0 -> A1 -> A2 add sigma_s^2 (A2 - A0)^2 to a bias's variance, not the sum of the steps'
    squares (the old per-epoch bump: a tenth of it over a 1 s roll-in); the other states
    and the white noise put nothing into the bias rows (they are random walks of the
    datasheet's zero instability for the paper grade), and no measurement comes (paper
    mode, no fix)."""
    ins, array = level_ins("paper", "paper")
    sf = ins.cfg.sensor.scale_factor
    g = 9.80665
    A0 = array.measure(np.array([0.0, 0.0, -g]), np.zeros(3), np.zeros(3))
    A1 = array.measure(np.array([0.0, 0.0, -1.1 * g]), np.zeros(3), np.zeros(3))
    A2 = array.measure(np.array([0.0, 0.0, -1.2 * g]), np.zeros(3), np.zeros(3))
    b = np.arange(ins.n_model)[ins.model.BIAS]
    ins.add_imu(np.tile(A0, (10, 1)))
    P0 = np.diag(ins.P)[b].copy()
    ins.add_imu(np.tile(A1, (10, 1)))
    ins.add_imu(np.tile(A2, (10, 1)))
    gained = np.diag(ins.P)[b] - P0
    assert gained == pytest.approx(sf ** 2 * (A2 - A0) ** 2, rel=1e-9)
    assert not np.allclose(gained, sf ** 2 * ((A1 - A0) ** 2 + (A2 - A1) ** 2), rtol=0.05)


def test_the_track_angle_and_the_realignment_check_refuse_a_reversed_attitude():
    v_n = np.array([40.0, 30.0, -2.0])
    heading = np.arctan2(v_n[1], v_n[0])
    f_b = np.array([0.3, 0.0, -9.8])
    forward = mat_from_euler(0.1, 0.05, heading)
    reversed_ = mat_from_euler(-0.1, -0.05, heading + np.pi)
    assert realign.track_angle(forward, v_n) < np.radians(10)
    assert realign.track_angle(reversed_, v_n) > np.radians(170)
    limit, tol = np.radians(30), 1.0
    f_n = forward @ f_b
    assert realign.check(forward, f_b, f_n, v_n, limit, tol) is None
    assert "off the ground track" in realign.check(reversed_, f_b, f_n, v_n, limit, tol)
    # a measured specific force 2 m/s^2 off the GPS one (biases lost): refused
    assert "disagree" in realign.check(forward, f_b * 1.2, f_n, v_n, limit, tol)


def test_a_reversed_heading_is_caught_within_the_fixes_of_the_rule():
    """Straight and level at 50 m/s with the heading 180 deg off and a 0.6 deg sigma
    (confident): the GPS velocity agrees and the lateral aiding too (a body axis
    reversed is still across the track), so the innovations cannot tell; the body x axis
    at 180 deg from the ground track can, realign_after_rejections fixes in a row."""
    cfg = load_config()
    check = AttitudeCheck(cfg, None)
    C_reversed = mat_from_euler(0.0, 0.0, np.pi)
    P = np.zeros((24, 24))
    P[EPS, EPS] = np.diag(np.radians([0.6, 0.6, 0.6]) ** 2)
    fix = {'v_n': np.array([50.0, 0.0, 0.0])}
    verdicts = [check.lost(C_reversed, P, fix) for _ in range(cfg.realign_after_rejections)]
    assert verdicts[:-1] == [None] * (cfg.realign_after_rejections - 1)
    assert "off the ground track" in verdicts[-1]
    # forward, the same check says nothing; below the re-alignment speed neither
    assert check.lost(mat_from_euler(0.0, 0.0, 0.0), P, fix) is None
    slow = {'v_n': np.array([5.0, 0.0, 0.0])}
    assert all(check.lost(C_reversed, P, slow) is None for _ in range(5))


def test_a_heading_correction_turns_the_tilt_error_with_it():
    """The nav package's attitude error: C_nb = R(psi e_D) R(eps_t) C_nb_hat. A feedback of
    x (heading part x_D) leaves the heading error psi - x_D and the tilt error turned by
    x_D about D: R(x) R(-eps_t) R(-x) = R(-R(x) eps_t), exactly. The INS's correction
    applies it so (to round-off), and turn_tilt is that turn's Jacobian on P: G P G^T with
    G the rotation of the tilt rows."""
    from nav.errormodel import turn_tilt
    from nav.mechanisation import GyroStrapdown

    def R(v):
        return mat_from_quat(quat_from_rotvec(np.asarray(v, float)))
    C = mat_from_euler(0.2, -0.1, 0.8)                      # the truth
    eps_t, psi, x = np.array([0.01, -0.02, 0.0]), 0.04, 0.03
    C_hat = R(-eps_t) @ R([0.0, 0.0, -psi]) @ C
    ins = GyroStrapdown(NavState(0.0, 0.7, 0.1, 100.0, np.zeros(3), quat_from_mat(C_hat),
                                 np.zeros(3), np.zeros(6)))
    dx = np.zeros(15)
    dx[EPS] = 0.0, 0.0, x
    ins.correct(dx)
    turned = R([0.0, 0.0, x]) @ eps_t
    assert np.allclose(R([0.0, 0.0, psi - x]) @ R(turned) @ ins.C_nb, C, rtol=0, atol=1e-15)
    P = random_covariance(np.random.default_rng(2), 24, np.full(24, 0.1))
    G = np.eye(24)
    G[EPS, EPS] = R([0.0, 0.0, x])
    expected = G @ P @ G.T
    turn_tilt(P, x)
    assert np.allclose(P, expected, rtol=0, atol=1e-15)
