"""Truth generation: whole flights, the default profile's shape, consistency of the interval
averages with the truth increments, and detection of flights that go wrong."""
import functools
import math

import numpy as np
import pytest

from bench import truth as bench_truth
from bench.fdm import Start
from bench.profile import DEFAULT_PROFILE, PROFILE_DIR, load_profile
from bench.records import TRUTH_DTYPE
from bench.truth import _ROW, FlightError, _Checks, bare_flight
from helpers import air_start
from nav.earth import E2, OMEGA_E, A, ecef_from_lla, gravity_down, mat_en, ned_offset
from nav.rotation import attitude_error, euler_from_quat, mat_from_quat, quat_from_rotvec

FAST = (DEFAULT_PROFILE, 'c172x-gps-outage-turns')
SLOW = tuple(sorted(p.stem for p in PROFILE_DIR.glob('*.toml') if p.stem not in FAST))

# JSBSim's gravitation (FGInertial: WGS-84 GM and J2, in its ft units), so that the consistency
# check sees only discretisation; nav.earth's normal gravity differs from it by up to
# 1.1e-4 m/s^2 (J4 and height terms), which would hide everything else.
FT = 0.3048
GM = 14.0764417572e15 * FT ** 3
J2 = 1.08262982e-3
A_JSBSIM = 20925646.32546 * FT



@functools.cache
def flight(name):
    """(profile, truth), each profile flown once per test session."""
    profile = load_profile(name)
    return profile, bench_truth.flight(profile)


@pytest.fixture(params=FAST)
def flown(request):
    return flight(request.param)


def check_whole_flight(profile, truth):
    rate = profile.imu.rate_hz
    n = round(profile.duration_s * rate) + 1
    assert truth.dtype == TRUTH_DTYPE and len(truth) == n
    # One record per IMU sample, both ends included, on the exact grid k / rate.
    assert np.array_equal(truth['t_s'], np.arange(n) / rate)
    for name in TRUTH_DTYPE.names:
        if name != 'on_ground':
            assert np.isfinite(truth[name]).all(), name
    q = truth['q_nb']
    # A rotation: unit quaternion (closed-form product of unit half-angle rotations).
    assert np.abs(np.linalg.norm(q, axis=1) - 1.0).max() < 1e-14
    assert (q[:, 0] >= 0.0).all()


def check_omega_dot(truth, rate):
    increments = np.diff(truth['omega_ib_b'], axis=0)
    # The mean angular acceleration of each interval integrates to JSBSim's own rate increment:
    # rectangular Euler, so only rounding differs (a few ulps of |omega| < 2 rad/s).
    assert np.abs(truth['omega_dot_ib_b'][1:] / rate - increments).max() < 1e-14


def velocity_residual(profile, truth):
    """dv_n/T - (mean C_nb f_b + g - (2 omega_ie + omega_en) x v_n) per interval (m/s^2, NED).

    The mean attitude is a second-order strapdown's: the body turns at omega(t), linear
    between samples (omega_dot is the interval's mean), the NED frame at omega_in.
    """
    T = 1.0 / profile.imu.rate_hz
    C = mat_from_quat(truth['q_nb'])
    w0, wdot = truth['omega_ib_b'][:-1], truth['omega_dot_ib_b'][1:]
    lat, lon, h, v = (0.5 * (truth[k][:-1] + truth[k][1:])
                      for k in ('lat_rad', 'lon_rad', 'h_m', 'v_n'))
    sl, cl = np.sin(lat), np.cos(lat)
    R_N = A / np.sqrt(1 - E2 * sl ** 2)
    R_M = R_N * (1 - E2) / (1 - E2 * sl ** 2)
    w_ie = OMEGA_E * np.stack([cl, 0 * cl, -sl], -1)
    w_en = np.stack([v[:, 1] / (R_N + h), -v[:, 0] / (R_M + h),
                     -v[:, 1] * sl / cl / (R_N + h)], -1)
    n = 8   # midpoint rule on the body's rotation: exact to ~(|omega| T / n)^2 / 24
    body = sum(_expm(w0 * tau + 0.5 * wdot * tau ** 2) for tau in (np.arange(n) + 0.5) * T / n) / n
    C_mean = _expm(-0.5 * T * (w_ie + w_en)) @ C[:-1] @ body
    predicted = (np.einsum('kij,kj->ki', C_mean, truth['f_b'][1:]) + _gravity_n(lat, lon, h)
                 - np.cross(2 * w_ie + w_en, v))
    return np.diff(truth['v_n'], axis=0) / T - predicted


def _expm(theta):
    """exp([theta x]) for (K, 3) rotation vectors."""
    return mat_from_quat(quat_from_rotvec(theta))


def _gravity_n(lat, lon, h):
    r = ecef_from_lla(lat, lon, h)
    R = np.linalg.norm(r, axis=1, keepdims=True)
    z2 = (r[:, 2:] / R) ** 2
    c = 1.5 * J2 * (A_JSBSIM / R) ** 2
    g = -GM / R ** 3 * r * (1 + c * (np.array([1.0, 1.0, 3.0]) - 5 * z2))
    w = np.array([0.0, 0.0, OMEGA_E])
    g -= np.cross(w, np.cross(w, r))   # the Earth-fixed frame's centrifugal term
    return np.einsum('kji,kj->ki', mat_en(lat, lon), g)


def check_velocity_consistency(profile, truth):
    res = velocity_residual(profile, truth)
    # What interval means cannot carry, at these profiles' extremes (|omega| <= 0.9 rad/s;
    # the c172x's roll reversals, where omega_dot changes by ~0.5 rad/s^2 per step, move f at
    # the 0.3 m lever arm by ~0.3 m/s^2 within an interval; |f| <= 30 m/s^2):
    # - one mean force for one mean attitude, although they co-vary inside the interval:
    #   ~|omega| T |df| / 12 <= 0.6 * 0.01 * 0.3 / 12 ~ 1.5e-4 at the worst instant;
    # - each step's force re-expressed with the interval's mean step rate: < 1e-6;
    # - the 8-point rule for the body's rotation over the interval: < 1e-8.
    # Typically the first term is ~1e-6 (FACTS.md measured 1e-5 m/s^2 rms).
    assert np.sqrt((res ** 2).mean(axis=0)).max() < 1e-5
    assert np.abs(res).max() < 2e-4


def test_whole_flight_no_nan_unit_quaternions(flown):
    check_whole_flight(*flown)


def test_omega_dot_averages_integrate_to_the_rate_increments(flown):
    profile, truth = flown
    check_omega_dot(truth, profile.imu.rate_hz)


def test_specific_force_averages_reproduce_the_velocity(flown):
    check_velocity_consistency(*flown)


def test_rates_integrate_to_the_attitude_from_mid_roll():
    profile, truth = flight(DEFAULT_PROFILE)
    T = 1.0 / profile.imu.rate_hz
    k0 = int(np.argmax(np.linalg.norm(truth['omega_ib_b'], axis=1)))   # the fastest roll
    window = truth[k0:k0 + int(60 / T) + 1]
    w, lat, v = window['omega_ib_b'], window['lat_rad'], window['v_n']
    R_N = A / np.sqrt(1 - E2 * np.sin(lat) ** 2)
    R_M = R_N * (1 - E2) / (1 - E2 * np.sin(lat) ** 2)
    w_in = np.stack([OMEGA_E * np.cos(lat) + v[:, 1] / (R_N + window['h_m']),
                     -v[:, 0] / (R_M + window['h_m']),
                     -OMEGA_E * np.sin(lat) - v[:, 1] * np.tan(lat) / (R_N + window['h_m'])], -1)
    # A second-order strapdown: rate linear over each interval (midpoint plus coning term),
    # the NED frame turning at omega_in.
    theta = T * (w[:-1] + w[1:]) / 2 + T ** 2 / 12 * np.cross(w[:-1], w[1:])
    body, nav = _expm(theta), _expm(-T * (w_in[:-1] + w_in[1:]) / 2)
    C = mat_from_quat(window['q_nb'][0])
    for k in range(len(theta)):
        C = nav[k] @ C @ body[k]
    eps = np.linalg.norm(attitude_error(C, mat_from_quat(window['q_nb'][-1])))
    # JSBSim's rectangle rule would leave dt/2 |omega| = 0.0025 * 0.57 = 1.4 mrad here;
    # with its half step undone, what is left is third order (rate not exactly linear
    # within intervals, Euler quaternion steps): ~1e-6 rad after 6000 intervals.
    assert eps < 1e-5


def test_default_profile_parks_for_the_alignment_then_flies_turns():
    profile, truth = flight(DEFAULT_PROFILE)
    t, v = truth['t_s'], np.linalg.norm(truth['v_n'], axis=1)
    parked = t <= profile.nav.alignment_s
    # The filter's zero-velocity alignment needs the aircraft still (the brief's 0.05 m/s).
    assert v[parked].max() < 0.05 and truth['on_ground'][parked].all()
    # Parked, the accelerometers feel the reaction to gravity only: |f| = g (JSBSim's J2
    # gravity vs the WGS-84 normal gravity: < 1.2e-4 m/s^2), and the body turns with the Earth.
    g = gravity_down(truth['lat_rad'][0], truth['h_m'][0])
    assert np.abs(np.linalg.norm(truth['f_b'][parked], axis=1) - g).max() < 1.2e-4
    assert np.abs(np.linalg.norm(truth['omega_ib_b'][parked], axis=1) - OMEGA_E).max() < 1e-7
    # It takes off and climbs well clear of the runway (300 m above it is commanded) ...
    assert not truth['on_ground'][-1] and truth['h_m'].max() - truth['h_m'][0] > 250
    # ... and joins straight legs by turns banked >= 20 deg (at least five of them).
    roll = np.degrees(euler_from_quat(truth['q_nb'])[0])
    banked = np.abs(roll) >= 20
    assert np.count_nonzero(np.diff(banked.astype(int)) == 1) >= 5
    assert np.mean(np.abs(roll[~truth['on_ground']]) < 3) > 0.5   # mostly straight legs


def test_lever_arm_shifts_position_and_velocity_rigidly(tmp_path):
    commands = [(0, 'heading_deg', 0), (0, 'altitude_m', 1000), (5, 'heading_deg', 60)]
    arm = (1.2, -0.5, 0.8)
    cg = bench_truth.flight(air_start(tmp_path, 'cg', commands))
    imu = bench_truth.flight(air_start(tmp_path, 'imu', commands, arm=arm))
    C = mat_from_quat(cg['q_nb'])
    # Same flight (the lever arm changes no dynamics), the IMU centre sits C_nb r from the CG.
    offset = ned_offset(cg['lat_rad'], cg['lon_rad'], cg['h_m'],
                        imu['lat_rad'], imu['lon_rad'], imu['h_m'])
    assert np.abs(offset - C @ np.array(arm)).max() < 1e-6   # lla <-> ECEF round trips: um
    # Its velocity adds C_nb (omega_eb x r); omega_eb = omega_ib - Earth rate (7e-5 rad/s),
    # which JSBSim resolves with its own attitude, half a step (< 1e-3 rad) from q_nb's.
    w_ie_b = np.einsum('kji,kj->ki', C, OMEGA_E * np.stack(
        [np.cos(cg['lat_rad']), 0 * cg['lat_rad'], -np.sin(cg['lat_rad'])], -1))
    dv = np.einsum('kij,kj->ki', C, np.cross(cg['omega_ib_b'] - w_ie_b, arm))
    assert np.abs(imu['v_n'] - cg['v_n'] - dv).max() < 7.3e-5 * 1e-3 * np.linalg.norm(arm)
    assert np.array_equal(imu['omega_ib_b'], cg['omega_ib_b'])


def test_stall_raises_flight_error_with_time_and_reason(tmp_path):
    # Power off and told to climb, the c310's altitude hold pulls until the wing stalls.
    profile = air_start(tmp_path, 'stall', [(0, 'throttle', 0), (0, 'heading_deg', 0),
                                            (0, 'altitude_m', 2500)], aircraft='c310', alt=1500.0,
                         kt=120)
    with pytest.raises(FlightError, match=r'^stall: t = \d+\.\d+ s: stall: angle of attack'):
        bench_truth.flight(profile)


def test_crash_raises_flight_error_with_time_and_reason(tmp_path):
    # Idle power from 60 m: the c172x glides into the ground within a few seconds.
    profile = air_start(tmp_path, 'crash', [(0, 'throttle', 0)], alt=60.0, kt=90)
    with pytest.raises(FlightError,
                       match=r'^crash: t = \d+\.\d+ s: ground contact while airborne'):
        bench_truth.flight(profile)


def test_nan_and_motion_while_parked_are_named():
    profile = load_profile(DEFAULT_PROFILE)
    check = _Checks(profile, Start(terrain_m=300.0, gear_agl_m=1.4))
    parked = dict.fromkeys(_ROW, 0.0) | {'gear/wow': 1.0, 'position/h-agl-ft': 4.3}

    def rows(*changes):
        return np.array([list((parked | c).values()) for c in changes])
    check(np.array([1.0, 1.01]), rows({}, {}))     # parked samples pass
    # A NaN is reported with the property it appeared in, at the first sample that has one.
    with pytest.raises(FlightError, match=r't = 2\.010 s: NaN in velocities/v-east-fps'):
        check(np.array([2.0, 2.01, 2.02]), rows({}, {'velocities/v-east-fps': math.nan},
                                                {'velocities/v-north-fps': math.nan}))
    # 0.1 m/s (0.33 ft/s) during the declared alignment breaks the filter's zero-velocity update.
    with pytest.raises(FlightError, match=r't = 3\.000 s: moving at 0\.101 m/s during the '
                                          r'parked alignment'):
        check(np.array([3.0]), rows({'velocities/v-north-fps': 0.33}))


def test_airborne_checks_start_after_the_take_off():
    profile = load_profile(DEFAULT_PROFILE)
    check = _Checks(profile, Start(terrain_m=300.0, gear_agl_m=1.4))
    t = np.array([100.0, 100.01, 100.02])
    # on the gear, then 10 m up (clear of gear height + AIRBORNE_MARGIN_M), then on the gear
    # again: the touch after lift-off is a crash, not a take-off roll
    heights_ft = [4.3, 10.0 / 0.3048, 4.3]
    rows = np.array([list((dict.fromkeys(_ROW, 0.0) | {'gear/wow': w, 'position/h-agl-ft': h})
                          .values()) for w, h in zip([1.0, 0.0, 1.0], heights_ft)])
    with pytest.raises(FlightError, match=r't = 100\.020 s: ground contact while airborne'):
        check(t, rows)
    # the state carries over to the next piece: still airborne
    with pytest.raises(FlightError, match=r't = 100\.030 s: ground contact while airborne'):
        check(np.array([100.03]), rows[:1])


def test_bare_stepping_flies_the_same_flight(tmp_path):
    # The benchmark's baseline must be the recorded flight minus the recording: reading
    # properties does not disturb JSBSim, so both end in the same state, bit for bit.
    profile = air_start(tmp_path, 'bare', [(0, 'heading_deg', 0), (10, 'heading_deg', 90)])
    last = bench_truth.flight(profile)[-1]
    fdm = bare_flight(profile)
    assert fdm['position/lat-geod-rad'] == last['lat_rad']
    assert fdm['position/long-gc-rad'] == last['lon_rad']
    assert [fdm[f'velocities/{a}i-rad_sec'] for a in 'pqr'] == list(last['omega_ib_b'])


def test_rows_hold_the_properties_jsbsim_reports(tmp_path):
    # What the recording keeps is JSBSim's own values, bit for bit: each sample's _SAMPLED
    # properties in their columns, and the interval sums of each step's forces over mass and
    # rate increments, here read by name (fdm[name], not the recording's cached readers) and
    # summed in Python floats in the recording's order (IEEE operations: the same bits). A
    # value packed into the wrong column, or a step lost between pieces (7 samples each
    # here), shows. Reading does not disturb the flight (test above), so both fly alike.
    profile = air_start(tmp_path, 'reads', [(0, 'heading_deg', 30)], duration=1)
    n_sub = round(profile.sim_rate_hz / profile.imu.rate_hz)
    n_rec = bench_truth.n_samples(profile)
    fdm, pilot, start = bench_truth._start(profile)
    rows = np.concatenate([r for _, r in bench_truth._record(fdm, pilot, start, profile, n_sub,
                                                             n_rec, chunk=7)])
    fdm, pilot, _ = bench_truth._start(profile)
    dt = 1.0 / profile.sim_rate_hz
    omega = [fdm[f'velocities/{a}i-rad_sec'] for a in 'pqr']
    samples, sums = [], []
    for k in range(n_rec):
        f_sum, w = [0.0] * 3, list(omega)
        for j in range((k - 1) * n_sub, k * n_sub):
            pilot.update(j * dt)
            mass = fdm['inertia/mass-slugs']
            f_sum = [s + fdm[f'forces/fb{a}-total-lbs'] / mass for s, a in zip(f_sum, 'xyz')]
            w = [x + dt * fdm[f'accelerations/{a}idot-rad_sec2'] for x, a in zip(w, 'pqr')]
            fdm.run()
        samples.append([fdm[name] for name in bench_truth._SAMPLED])
        sums.append(f_sum + [x - x0 for x, x0 in zip(w, omega)])
        omega = [fdm[f'velocities/{a}i-rad_sec'] for a in 'pqr']
    got = np.hstack([rows[:, :len(bench_truth._SAMPLED)], rows[:, bench_truth._F_SUM],
                     rows[:, bench_truth._OMEGA_INC]])
    assert got.tobytes() == np.hstack([samples, sums]).tobytes()


@pytest.mark.slow
@pytest.mark.parametrize('name', SLOW)
def test_every_other_profile_flies_its_whole_duration_consistently(name):
    profile = load_profile(name)
    truth = bench_truth.flight(profile)
    check_whole_flight(profile, truth)
    check_omega_dot(truth, profile.imu.rate_hz)
    check_velocity_consistency(profile, truth)
