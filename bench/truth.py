"""Truth at the IMU rate, from a JSBSim flight of a profile.

flight(profile) returns one TRUTH_DTYPE record (bench.records) per IMU sample k = 0 .. K
(K = duration x IMU rate), t_s = k / rate, of the IMU centre: the CG plus the profile's
lever arm r (imu.lever_arm_m, body axes). Frames and names as in the `nav` package; SI.
  t_s                    s
  lat_rad, lon_rad, h_m  geodetic position: the CG shifted by C_nb r (exactly, via ECEF)
  v_n (3)                NED velocity w.r.t. the Earth: v_cg + C_nb (omega_eb_b x r)
  q_nb (4)               (w, x, y, z), w >= 0: attitude at t_k (JSBSim's, half a step on)
  omega_ib_b (3)         body rate w.r.t. inertial space at t_k (rad/s)
  omega_dot_ib_b (3)     mean over (t_{k-1}, t_k] (rad/s^2) = (omega[k] - omega[k-1]) x rate
  f_b (3)                specific force (gravity excluded), mean over (t_{k-1}, t_k] in body
                         axes (m/s^2): f_cg + omega_dot x r + omega x (omega x r)
  on_ground              any wheel on the ground at t_k (gear/wow)
FlightError names the profile, the time and the reason (a NaN, ground contact or terrain
penetration while airborne, a stall, moving during the parked alignment).
Why averages, and how JSBSim's steps and half-step lag are handled: docs/bench.md.
"""
import math
import struct
import time

import jsbsim
import numpy as np

from bench.airframes import airframe
from bench.autopilot import Pilot
from bench.fdm import initialise, open_fdm, reader
from bench.records import TRUTH_DTYPE
from bench.units import FT
from nav.earth import ecef_from_lla, lla_from_ecef, mat_en
from nav.rotation import (
    mat_from_quat,
    quat_from_euler,
    quat_from_rotvec,
    quat_mul,
    quat_w_nonnegative,
)

PARKED_MPS = 0.05          # |v| bound during a ground start's alignment
AIRBORNE_MARGIN_M = 3.0    # wheels this far above the ground: the take-off is over

# Read once per IMU sample, in this order (the row layout below follows it).
_SAMPLED = ('position/lat-geod-rad', 'position/long-gc-rad', 'position/geod-alt-ft',
            'velocities/v-north-fps', 'velocities/v-east-fps', 'velocities/v-down-fps',
            'velocities/p-rad_sec', 'velocities/q-rad_sec', 'velocities/r-rad_sec',
            'velocities/pi-rad_sec', 'velocities/qi-rad_sec', 'velocities/ri-rad_sec',
            'attitude/phi-rad', 'attitude/theta-rad', 'attitude/psi-rad', 'gear/wow',
            'aero/alpha-rad', 'position/h-agl-ft')
_INTERVAL = (*(f'sum of specific force {a}' for a in 'xyz'),
             'omega_ib_b increment x', 'omega_ib_b increment y', 'omega_ib_b increment z',
             *(f'sum of omega[j+1] omega[j] {ab} terms' for ab in ('xx', 'yy', 'zz', 'yz', 'zx',
                                                                   'xy')))
_ROW = _SAMPLED + _INTERVAL
# Read every JSBSim step, in this order.
_STEPPED = (*(f'forces/fb{a}-total-lbs' for a in 'xyz'), 'inertia/mass-slugs',
            *(f'accelerations/{a}idot-rad_sec2' for a in 'pqr'))


def _columns(layout, first, last=None):
    """The column of `first` in layout, or with `last` the slice of first .. last: found by
    name, so adding a property anywhere moves no group."""
    i = layout.index(first)
    return i if last is None else slice(i, layout.index(last) + 1)


# a row's columns (_SAMPLED comes first: its columns index a sample's values too)
_LLA = _columns(_ROW, 'position/lat-geod-rad', 'position/geod-alt-ft')
_V_NED = _columns(_ROW, 'velocities/v-north-fps', 'velocities/v-down-fps')
_OMEGA_EB = _columns(_ROW, 'velocities/p-rad_sec', 'velocities/r-rad_sec')
_OMEGA_IB = _columns(_ROW, 'velocities/pi-rad_sec', 'velocities/ri-rad_sec')
_EULER = _columns(_ROW, 'attitude/phi-rad', 'attitude/psi-rad')
_WOW = _columns(_ROW, 'gear/wow')
_ALPHA = _columns(_ROW, 'aero/alpha-rad')
_AGL = _columns(_ROW, 'position/h-agl-ft')
_F_SUM = _columns(_ROW, 'sum of specific force x', 'sum of specific force z')
_OMEGA_INC = _columns(_ROW, 'omega_ib_b increment x', 'omega_ib_b increment z')
_OMEGA_PAIRS = _columns(_ROW, 'sum of omega[j+1] omega[j] xx terms',
                        'sum of omega[j+1] omega[j] xy terms')
# a step's columns
_FORCE = _columns(_STEPPED, 'forces/fbx-total-lbs', 'forces/fbz-total-lbs')
_MASS = _columns(_STEPPED, 'inertia/mass-slugs')
_OMEGA_DOT = _columns(_STEPPED, 'accelerations/pidot-rad_sec2', 'accelerations/ridot-rad_sec2')


class FlightError(RuntimeError):
    pass


# Records per piece of flight_chunks. The numbers do not depend on it (tests/test_sensors.py);
# larger pieces spread numpy's per-call cost over more samples (500 -> 2000: -0.2 s of CPU
# on an 84,000-sample run), smaller ones are ready sooner (the bench's real time pieces).
CHUNK_SAMPLES = 2000


def flight(profile):
    """The truth of the profile's flight: a TRUTH_DTYPE array, one record per IMU sample."""
    return np.concatenate(list(flight_chunks(profile)))


def n_samples(profile):
    """The number of truth records (IMU samples) of a profile's flight."""
    return round(profile.duration_s * profile.imu.rate_hz) + 1


def flight_chunks(profile, chunk=CHUNK_SAMPLES):
    """The same truth as flight(), in consecutive TRUTH_DTYPE pieces of `chunk` records, each
    yielded as soon as it is flown (so a consumer can work while JSBSim flies on). flight() is
    their concatenation, and the numbers are the same whatever the piece size: whoever
    consumes the truth piecewise or whole sees the same bits."""
    fdm, pilot, start = _start(profile)
    n_sub = round(profile.sim_rate_hz / profile.imu.rate_hz)
    prev = None
    for k0, rows in _record(fdm, pilot, start, profile, n_sub, n_samples(profile), chunk):
        out = _truth(rows, profile, n_sub, k0, prev)
        prev = out[-1]
        yield out


def bare_stepping_s(profile):
    """Wall seconds to fly the same profile (load, initialise, timeline) without recording."""
    t0 = time.perf_counter()
    bare_flight(profile)
    return time.perf_counter() - t0


def bare_flight(profile):
    """The profile flown by JSBSim alone, exactly as flight() steps it but reading nothing; the
    FGFDMExec at the end (so a test can see that recording leaves the flight unchanged)."""
    fdm, pilot, _ = _start(profile)
    n_sub = round(profile.sim_rate_hz / profile.imu.rate_hz)
    dt = 1.0 / profile.sim_rate_hz
    run, update = fdm.run, pilot.update
    for s in range(-n_sub, round(profile.duration_s * profile.sim_rate_hz)):
        update(s * dt)
        run()
    return fdm


def _start(profile):
    fdm = open_fdm(profile.aircraft, profile.sim_rate_hz)
    try:
        start = initialise(fdm, profile.initial)
    except jsbsim.TrimFailureError:
        raise FlightError(f"{profile.name}: t = {-1 / profile.imu.rate_hz:g} s: JSBSim cannot "
                          f"trim the {profile.aircraft} at {profile.initial.airspeed_mps:.1f} "
                          f"m/s, {profile.initial.alt_m:g} m") from None
    return fdm, Pilot(fdm, profile, start), start


def _record(fdm, pilot, start, profile, n_sub, n_rec, chunk):
    """Steps the whole flight; yields (k0, rows) of up to `chunk` samples from sample k0:
    rows (n, len(_ROW)), each sample's _SAMPLED values then its interval's (_INTERVAL).

    Per step only the _STEPPED values are read, per sample the _SAMPLED ones (in their
    order), each by a call written out: JSBSim's Python module has no bulk read, and its CSV
    output directive (C++ writing properties at 18 digits) costs ~10x more per value before
    parsing; map(operator.call, readers) costs ~40 % more than calls written out. A step's
    or a sample's values go straight into the bytes of their doubles (one struct.pack per
    step or sample), joined once per piece for numpy to take as they are; an array('d') or
    a list took as much again as the calls in converting the floats. The interval sums are
    formed per piece in numpy, in the same order of operations as a per-step loop would, so
    the numbers do not depend on the piece size. docs/performance.md has the figures."""
    dt = 1.0 / profile.sim_rate_hz
    run, update = fdm.run, pilot.update
    fx, fy, fz, mass, ax, ay, az = (reader(fdm, name) for name in _STEPPED)
    (lat, lon, alt, v_n, v_e, v_d, p, q, r, p_i, q_i, r_i, phi, theta, psi, wow, alpha,
     agl) = (reader(fdm, name) for name in _SAMPLED)
    pack_step, pack_sample = (struct.Struct(f'={len(names)}d').pack
                              for names in (_STEPPED, _SAMPLED))
    check = _Checks(profile, start)
    omega = np.array([p_i(), q_i(), r_i()])
    k0 = 0
    while k0 < n_rec:
        n = min(chunk, n_rec - k0)
        steps, samples = [], []
        add_step, add_sample = steps.append, samples.append
        for k in range(k0, k0 + n):
            for j in range((k - 1) * n_sub, k * n_sub):
                update(j * dt)
                add_step(pack_step(fx(), fy(), fz(), mass(), ax(), ay(), az()))
                if not run():
                    raise FlightError(f"{profile.name}: t = {j * dt:.3f} s: JSBSim stopped")
            add_sample(pack_sample(lat(), lon(), alt(), v_n(), v_e(), v_d(), p(), q(), r(),
                                   p_i(), q_i(), r_i(), phi(), theta(), psi(), wow(), alpha(),
                                   agl()))
        s = np.frombuffer(b''.join(samples)).reshape(n, len(_SAMPLED))
        # NaN until filled: a column nothing fills fails the checks by its name
        rows = np.full((n, len(_ROW)), np.nan)
        rows[:, :len(_SAMPLED)] = s
        rows[:, _F_SUM], rows[:, _OMEGA_INC], rows[:, _OMEGA_PAIRS] = _interval_sums(
            np.frombuffer(b''.join(steps)).reshape(n, n_sub, len(_STEPPED)), omega,
            s[:, _OMEGA_IB], dt)
        check(np.arange(k0, k0 + n) / profile.imu.rate_hz, rows)
        omega = s[-1, _OMEGA_IB]
        yield k0, rows
        k0 += n


def _interval_sums(steps, omega_0, omega_ib, dt):
    """The _INTERVAL values of n samples from their steps' (n, n_sub, len(_STEPPED)) values:
    sums of f = F / m, the omega increment and the lever-arm sums of sym(omega[j+1]
    omega[j]^T). omega starts each interval at JSBSim's own value (omega_0, then omega_ib of
    the sample before) and advances by exactly dt x omega_dot per step, as JSBSim integrates
    it (rectangular Euler)."""
    f = steps[..., _FORCE] / steps[..., _MASS, None]
    w0 = np.vstack([omega_0, omega_ib[:-1]])
    w = w0
    s_f = np.zeros_like(w0)
    m = np.zeros((len(w0), 6))          # xx, yy, zz, yz, zx, xy
    for j in range(steps.shape[1]):
        s_f = s_f + f[:, j]
        v = w + dt * steps[:, j, _OMEGA_DOT]
        (wx, wy, wz), (vx, vy, vz) = w.T, v.T
        m += np.stack([vx * wx, vy * wy, vz * wz, vy * wz + vz * wy, vz * wx + vx * wz,
                       vx * wy + vy * wx], -1)
        w = v
    return s_f, w - w0, m


class _Checks:
    """Raises FlightError when a sample shows the flight is no longer a valid regression case:
    called with each piece's times and rows, in order, it names the first bad sample."""

    def __init__(self, profile, start):
        self.name = profile.name
        self.stall_alpha = airframe(profile.aircraft).stall_alpha_rad
        self.airborne = not profile.initial.on_ground
        self.takeoff_agl_m = start.gear_agl_m + AIRBORNE_MARGIN_M
        self.parked_until = profile.nav.alignment_s or -1.0

    def __call__(self, t, rows):
        wow, alpha, agl_m = rows[:, _WOW] != 0.0, rows[:, _ALPHA], rows[:, _AGL] * FT
        speed = np.sqrt((rows[:, _V_NED] ** 2).sum(1)) * FT
        if self.airborne:
            airborne = np.ones(len(t), bool)
        else:
            # airborne from the sample after the first one clear of the ground
            took_off = ~wow & (agl_m > self.takeoff_agl_m)
            airborne = np.cumsum(took_off) - took_off > 0
            self.airborne = bool(took_off.any())
        stall = math.degrees(self.stall_alpha)
        checks = (  # in order of precedence for one sample
            (~np.isfinite(rows).all(1), lambda i: "NaN in " + next(
                name for name, x in zip(_ROW, rows[i]) if not math.isfinite(x))),
            (agl_m < 0.0, lambda i: f"CG {-agl_m[i]:.2f} m below the terrain"),
            (airborne & wow, lambda i: "ground contact while airborne"),
            (airborne & (alpha > self.stall_alpha),
             lambda i: f"stall: angle of attack {math.degrees(alpha[i]):.1f} deg above "
                       f"{stall:.1f} deg"),
            ((t <= self.parked_until) & (speed >= PARKED_MPS),
             lambda i: f"moving at {speed[i]:.3f} m/s during the parked alignment "
                       f"(limit {PARKED_MPS} m/s)"))
        bad = np.any([mask for mask, _ in checks], 0)
        if bad.any():
            i = int(np.argmax(bad))
            reason = next(why for mask, why in checks if mask[i])(i)
            raise FlightError(f"{self.name}: t = {t[i]:.3f} s: {reason}")


def _truth(a, profile, n_sub, k0=0, prev=None):
    """Rows of samples k0, k0 + 1, ... -> TRUTH_DTYPE: SI, interval means, continuous-time
    attitude, lever-arm terms; prev is the record before (None for k0 = 0)."""
    r = np.array(profile.imu.lever_arm_m)
    rate, dt = profile.imu.rate_hz, 1.0 / profile.sim_rate_hz
    omega_eb, omega_ib = a[:, _OMEGA_EB], a[:, _OMEGA_IB]
    omega_dot = a[:, _OMEGA_INC] * rate
    # JSBSim's attitude lags the continuous one of its rates by half a step (see above).
    q_nb = quat_w_nonnegative(quat_mul(quat_from_euler(*a[:, _EULER].T),
                                       quat_from_rotvec(0.5 * dt * omega_ib)))
    C_nb = mat_from_quat(q_nb)
    # Each step's force re-expressed in the continuous body axes: f - dt (omega + dt/6
    # omega_dot) x f, here with the interval's mean step rate (their spread: < 1e-6 m/s^2).
    first = omega_ib[:1] - omega_dot[:1] / rate if prev is None else prev['omega_ib_b'][None]
    omega_0 = np.vstack([first, omega_ib[:-1]])
    omega_steps = omega_0 + 0.5 * (n_sub - 1) * dt * omega_dot
    f_js = a[:, _F_SUM] * (FT / n_sub)
    f_cg = f_js - dt * np.cross(omega_steps + dt / 6 * omega_dot, f_js)
    # Mean of omega omega^T with omega linear through each step: sym(omega[j+1] omega[j]^T)
    # + dt^2/3 omega_dot omega_dot^T; omega x (omega x r) = (Q - tr Q) r.
    s = a[:, _OMEGA_PAIRS] / n_sub
    Q = np.stack([np.stack([s[:, 0], s[:, 5] / 2, s[:, 4] / 2], -1),
                  np.stack([s[:, 5] / 2, s[:, 1], s[:, 3] / 2], -1),
                  np.stack([s[:, 4] / 2, s[:, 3] / 2, s[:, 2]], -1)], -2)
    Q += dt ** 2 / 3 * np.einsum('ki,kj->kij', omega_dot, omega_dot)
    lat, lon, alt_ft = a[:, _LLA].T
    h = alt_ft * FT
    if r.any():
        r_e = ecef_from_lla(lat, lon, h) + np.einsum('kij,kj->ki', mat_en(lat, lon), C_nb @ r)
        lat, lon, h = lla_from_ecef(r_e)
    out = np.zeros(len(a), TRUTH_DTYPE)
    out['t_s'] = np.arange(k0, k0 + len(a)) / rate
    out['lat_rad'], out['lon_rad'], out['h_m'] = lat, lon, h
    out['v_n'] = a[:, _V_NED] * FT + np.einsum('kij,kj->ki', C_nb, np.cross(omega_eb, r))
    out['q_nb'] = q_nb
    out['omega_ib_b'] = omega_ib
    out['omega_dot_ib_b'] = omega_dot
    out['f_b'] = (f_cg + np.cross(omega_dot, r) + Q @ r
                  - np.trace(Q, axis1=1, axis2=2)[:, None] * r)
    out['on_ground'] = a[:, _WOW] != 0.0
    return out
