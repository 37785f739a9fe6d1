"""Truth at the IMU rate, from a JSBSim flight of a profile.

fly(profile) returns one TRUTH_DTYPE record per IMU sample k = 0 .. K (K = duration x IMU
rate), t_s = k / rate, describing the IMU centre: the CG plus the profile's lever arm r
(imu.lever_arm_m, body axes). Frames and names as in the `nav` package docstring; SI.

  t_s             s
  lat_rad, lon_rad, h_m   geodetic latitude, longitude (rad) and height above the WGS-84
                  ellipsoid (m) of the IMU centre: the CG shifted by C_nb r (exactly, via ECEF)
  v_n (3)         NED velocity of the IMU centre w.r.t. the Earth: v_cg + C_nb (omega_eb_b x r)
  q_nb (4)        (w, x, y, z), w >= 0: the attitude at t_k (see below on JSBSim's half step)
  omega_ib_b (3)  body rate w.r.t. inertial space at t_k (rad/s)
  omega_dot_ib_b (3)  its mean over (t_{k-1}, t_k] (rad/s^2); equals
                  (omega_ib_b[k] - omega_ib_b[k-1]) x rate to rounding
  f_b (3)         specific force (gravity excluded) at the IMU centre, mean over
                  (t_{k-1}, t_k] of its body-axis value (m/s^2), what an ideal accelerometer
                  averages: f_cg + omega_dot x r + omega x (omega x r)
  on_ground       any wheel on the ground at t_k (gear/wow)

Averages, not samples: a strapdown integration of instantaneous samples of f and omega_dot
drifts far more than any sensor error we study (see /work/shared/FACTS.md), whereas
integrating these averages reproduces the truth increments.

Which JSBSim step goes with which interval: one fdm.run() first integrates the state with
the accelerations computed at the end of the previous run (rectangular Euler for the rates,
set in bench.fdm), then computes forces and accelerations at the new state. So the specific
force and angular acceleration read *before* a run drive that run's step, and the interval
(t_{k-1}, t_k] averages the values read before each of its N = sim rate / IMU rate runs
(omega then advances by exactly dt x omega_dot per step, so each step's omega is known
without reading it). Record 0's interval is the end of the ground settling, or one interval
flown right after an air start's trim.

JSBSim's half step: it also integrates the attitude by rectangular Euler, C[j+1] = C[j]
exp(dt omega[j]), so its attitude lags the continuous rotation of its own rates by
exp(dt/2 omega): a second-order strapdown started from JSBSim's attitude in a 0.6 rad/s
roll keeps a 1.4 mrad tilt error, 22 m after 60 s. So q_nb is JSBSim's attitude advanced by
that half step, and each step's force is re-expressed in these continuous body axes
(f - dt (omega + dt/6 omega_dot) x f); the lever-arm terms average omega x (omega x r) with
omega linear through each step. Integrated by a second-order strapdown these records
reproduce the v_n increments to ~1e-6 m/s^2 rms and, over 60 s, the attitude to ~1e-6
rad (tests/test_truth.py).

The flight is checked as it goes: FlightError names the profile, the time and the reason
(a NaN, ground contact or terrain penetration while airborne, a stall, moving during the
parked alignment).
"""
import math
import time

import jsbsim
import numpy as np

from bench.autopilot import Pilot, airframe
from bench.fdm import initialise, open_fdm, reader
from bench.units import FT
from nav.earth import ecef_from_lla, lla_from_ecef, mat_en
from nav.rotation import mat_from_quat

TRUTH_DTYPE = np.dtype([('t_s', 'f8'), ('lat_rad', 'f8'), ('lon_rad', 'f8'), ('h_m', 'f8'),
                        ('v_n', 'f8', (3,)), ('q_nb', 'f8', (4,)), ('omega_ib_b', 'f8', (3,)),
                        ('omega_dot_ib_b', 'f8', (3,)), ('f_b', 'f8', (3,)), ('on_ground', '?')])

PARKED_MPS = 0.05          # |v| bound during a ground start's alignment
AIRBORNE_MARGIN_M = 3.0    # wheels this far above the ground: the take-off is over

# Read once per IMU sample, in this order (the row layout below follows it).
_SAMPLED = ('position/lat-geod-rad', 'position/long-gc-rad', 'position/geod-alt-ft',
            'velocities/v-north-fps', 'velocities/v-east-fps', 'velocities/v-down-fps',
            'velocities/p-rad_sec', 'velocities/q-rad_sec', 'velocities/r-rad_sec',
            'velocities/pi-rad_sec', 'velocities/qi-rad_sec', 'velocities/ri-rad_sec',
            'attitude/phi-rad', 'attitude/theta-rad', 'attitude/psi-rad', 'gear/wow',
            'aero/alpha-rad', 'position/h-agl-ft')
_INTERVAL = ('mean specific force x', 'mean specific force y', 'mean specific force z',
             'omega_ib_b increment x', 'omega_ib_b increment y', 'omega_ib_b increment z',
             *(f'sum of omega[j+1] omega[j] {ab} terms' for ab in ('xx', 'yy', 'zz', 'yz', 'zx',
                                                                   'xy')))
_ROW = _SAMPLED + _INTERVAL


class FlightError(RuntimeError):
    pass


CHUNK_SAMPLES = 500        # records per piece of fly_chunks: what a consumer waits for first


def fly(profile):
    """The truth of the profile's flight: a TRUTH_DTYPE array, one record per IMU sample."""
    return np.concatenate(list(fly_chunks(profile)))


def n_samples(profile):
    """The number of truth records (IMU samples) of a profile's flight."""
    return round(profile.duration_s * profile.imu.rate_hz) + 1


def fly_chunks(profile, chunk=CHUNK_SAMPLES):
    """The same truth as fly(), in consecutive TRUTH_DTYPE pieces of `chunk` records, each
    yielded as soon as it is flown (so a consumer can work while JSBSim flies on). The
    pieces are always cut the same way, and fly() is their concatenation: whoever consumes
    the truth piecewise or whole sees the same numbers."""
    fdm, pilot, start = _start(profile)
    n_sub = round(profile.sim_rate_hz / profile.imu.rate_hz)
    prev = None
    for k0, rows in _record(fdm, pilot, start, profile, n_sub, n_samples(profile), chunk):
        out = _truth(np.array(rows), profile, n_sub, k0, prev)
        prev = out[-1]
        yield out


def bare_stepping_s(profile):
    """Wall seconds to fly the same profile (load, initialise, timeline) without recording."""
    t0 = time.perf_counter()
    fdm, pilot, _ = _start(profile)
    n_sub = round(profile.sim_rate_hz / profile.imu.rate_hz)
    dt = 1.0 / profile.sim_rate_hz
    run, update = fdm.run, pilot.update
    for s in range(-n_sub, round(profile.duration_s * profile.sim_rate_hz)):
        update(s * dt)
        run()
    return time.perf_counter() - t0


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
    """Steps the whole flight; yields (k0, rows) of `chunk` rows (see _ROW, one per IMU
    sample, sums not yet divided) starting at sample k0."""
    dt = 1.0 / profile.sim_rate_hz
    run, update = fdm.run, pilot.update
    fx, fy, fz = (reader(fdm, f'forces/fb{a}-total-lbs') for a in 'xyz')
    mass = reader(fdm, 'inertia/mass-slugs')
    ax, ay, az = (reader(fdm, f'accelerations/{a}idot-rad_sec2') for a in 'pqr')
    sampled = [reader(fdm, name) for name in _SAMPLED]
    check = _Checks(profile, start)
    wx, wy, wz = (reader(fdm, f'velocities/{a}i-rad_sec')() for a in 'pqr')
    rows = []
    for k in range(n_rec):
        w0x, w0y, w0z = wx, wy, wz
        sx = sy = sz = mxx = myy = mzz = myz = mzx = mxy = 0.0
        for j in range((k - 1) * n_sub, k * n_sub):
            update(j * dt)
            m = mass()
            sx += fx() / m
            sy += fy() / m
            sz += fz() / m
            # omega before (w) and after (v) this step: sum of sym(v w^T) for the lever arm
            vx, vy, vz = wx + dt * ax(), wy + dt * ay(), wz + dt * az()
            mxx += vx * wx
            myy += vy * wy
            mzz += vz * wz
            myz += vy * wz + vz * wy
            mzx += vz * wx + vx * wz
            mxy += vx * wy + vy * wx
            wx, wy, wz = vx, vy, vz
            if not run():
                raise FlightError(f"{profile.name}: t = {j * dt:.3f} s: JSBSim stopped")
        row = (*[read() for read in sampled], sx, sy, sz, wx - w0x, wy - w0y, wz - w0z,
               mxx, myy, mzz, myz, mzx, mxy)
        check(k / profile.imu.rate_hz, row)
        wx, wy, wz = row[9], row[10], row[11]   # JSBSim's own, equal to rounding
        rows.append(row)
        if len(rows) == chunk or k == n_rec - 1:
            yield k + 1 - len(rows), rows
            rows = []


class _Checks:
    """Raises FlightError when a sample shows the flight is no longer a valid regression case."""

    def __init__(self, profile, start):
        self.name = profile.name
        self.stall_alpha = airframe(profile.aircraft).stall_alpha_rad
        self.airborne = not profile.initial.on_ground
        self.takeoff_agl_m = start.gear_agl_m + AIRBORNE_MARGIN_M
        self.parked_until = profile.nav.alignment_s or -1.0

    def fail(self, t, reason):
        raise FlightError(f"{self.name}: t = {t:.3f} s: {reason}")

    def __call__(self, t, row):
        if not math.isfinite(sum(row)):
            bad = next(name for name, x in zip(_ROW, row) if not math.isfinite(x))
            self.fail(t, f"NaN in {bad}")
        wow, alpha, agl_m = row[15], row[16], row[17] * FT
        if agl_m < 0.0:
            self.fail(t, f"CG {-agl_m:.2f} m below the terrain")
        if self.airborne:
            if wow:
                self.fail(t, "ground contact while airborne")
            if alpha > self.stall_alpha:
                self.fail(t, f"stall: angle of attack {math.degrees(alpha):.1f} deg above "
                             f"{math.degrees(self.stall_alpha):.1f} deg")
        elif not wow and agl_m > self.takeoff_agl_m:
            self.airborne = True
        if t <= self.parked_until:
            speed = math.sqrt(row[3] ** 2 + row[4] ** 2 + row[5] ** 2) * FT
            if speed >= PARKED_MPS:
                self.fail(t, f"moving at {speed:.3f} m/s during the parked alignment "
                             f"(limit {PARKED_MPS} m/s)")


def _truth(a, profile, n_sub, k0=0, prev=None):
    """Rows of samples k0, k0 + 1, ... -> TRUTH_DTYPE: SI, interval means, continuous-time
    attitude, lever-arm terms; prev is the record before (None for k0 = 0)."""
    r = np.array(profile.imu.lever_arm_m)
    rate, dt = profile.imu.rate_hz, 1.0 / profile.sim_rate_hz
    omega_eb, omega_ib = a[:, 6:9], a[:, 9:12]
    omega_dot = a[:, 21:24] * rate
    # JSBSim's attitude lags the continuous one of its rates by half a step (see above).
    q_nb = _quat_mul(_quat_from_euler(a[:, 12], a[:, 13], a[:, 14]),
                     _quat_from_rotvec(0.5 * dt * omega_ib))
    q_nb *= np.where(q_nb[:, :1] < 0.0, -1.0, 1.0)
    C_nb = mat_from_quat(q_nb)
    # Each step's force re-expressed in the continuous body axes: f - dt (omega + dt/6
    # omega_dot) x f, here with the interval's mean step rate (their spread: < 1e-6 m/s^2).
    first = omega_ib[:1] - omega_dot[:1] / rate if prev is None else prev['omega_ib_b'][None]
    omega_0 = np.vstack([first, omega_ib[:-1]])
    omega_steps = omega_0 + 0.5 * (n_sub - 1) * dt * omega_dot
    f_js = a[:, 18:21] * (FT / n_sub)
    f_cg = f_js - dt * np.cross(omega_steps + dt / 6 * omega_dot, f_js)
    # Mean of omega omega^T with omega linear through each step: sym(omega[j+1] omega[j]^T)
    # + dt^2/3 omega_dot omega_dot^T; omega x (omega x r) = (Q - tr Q) r.
    s = a[:, 24:30] / n_sub
    Q = np.stack([np.stack([s[:, 0], s[:, 5] / 2, s[:, 4] / 2], -1),
                  np.stack([s[:, 5] / 2, s[:, 1], s[:, 3] / 2], -1),
                  np.stack([s[:, 4] / 2, s[:, 3] / 2, s[:, 2]], -1)], -2)
    Q += dt ** 2 / 3 * np.einsum('ki,kj->kij', omega_dot, omega_dot)
    lat, lon, h = a[:, 0], a[:, 1], a[:, 2] * FT
    if r.any():
        r_e = ecef_from_lla(lat, lon, h) + np.einsum('kij,kj->ki', mat_en(lat, lon), C_nb @ r)
        lat, lon, h = lla_from_ecef(r_e)
    out = np.zeros(len(a), TRUTH_DTYPE)
    out['t_s'] = np.arange(k0, k0 + len(a)) / rate
    out['lat_rad'], out['lon_rad'], out['h_m'] = lat, lon, h
    out['v_n'] = a[:, 3:6] * FT + np.einsum('kij,kj->ki', C_nb, np.cross(omega_eb, r))
    out['q_nb'] = q_nb
    out['omega_ib_b'] = omega_ib
    out['omega_dot_ib_b'] = omega_dot
    out['f_b'] = (f_cg + np.cross(omega_dot, r) + Q @ r
                  - np.trace(Q, axis1=1, axis2=2)[:, None] * r)
    out['on_ground'] = a[:, 15] != 0.0
    return out


def _quat_from_euler(phi, theta, psi):
    """q_nb for C_nb = Rz(psi) Ry(theta) Rx(phi) (closed form, vectorised)."""
    cr, sr = np.cos(phi / 2), np.sin(phi / 2)
    cp, sp = np.cos(theta / 2), np.sin(theta / 2)
    cy, sy = np.cos(psi / 2), np.sin(psi / 2)
    return np.stack([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                     cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy], -1)


def _quat_from_rotvec(theta):
    """Quaternions of rotation vectors (K, 3)."""
    half = 0.5 * np.linalg.norm(theta, axis=1)
    # sin(half) / (2 half), without 0 / 0
    k = 0.5 * np.sinc(half / np.pi)
    return np.hstack([np.cos(half)[:, None], k[:, None] * theta])


def _quat_mul(p, q):
    """Hamilton products p * q of (K, 4) quaternions."""
    pw, px, py, pz = p.T
    qw, qx, qy, qz = q.T
    return np.stack([pw * qw - px * qx - py * qy - pz * qz, pw * qx + px * qw + py * qz - pz * qy,
                     pw * qy - px * qz + py * qw + pz * qx, pw * qz + px * qy - py * qx + pz * qw],
                    -1)
