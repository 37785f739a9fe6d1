"""The GF-INS: mechanisation + 18-state error-state Kalman filter, closed loop (Fig. 2).

Feed IMU samples (`add_imu`, runs of any length) and GPS fixes (`add_gps`) in time order;
every epoch (a block of IMU samples, 0.1 s by default) the INS integrates the block, the
covariance is propagated with F of eq. (26) and G of eq. (27), the measurements due are
applied (GPS: eq. (29)-(32); alignment: zero velocity and zero rate; fixed-wing:
body-lateral velocity), and the estimated errors are fed back into the INS and reset to zero.
Outputs accumulate in `states` (a nav_dtype array) and `innovations` (INNOVATION_DTYPE
records).
"""
from collections import deque

import numpy as np
from numba import njit

from . import earth, kalman, measurements, realign
from .config import HISTORY_EPOCHS, whole_ratio
from .errormodel import noise_matrix, noise_psd, system_matrix
from .mechanisation import HGT, LAT, LON, POS, QUAT, RATE, VEL, Strapdown
from .rotation import mat_from_euler, quat_from_mat
from .sensor_spec import G0
from .states import (DB, DR, DV, DW, EPS, INNOVATION_DTYPE, NavState, initial_covariance,
                     n_states, nav_dtype)
from .stats import chi2_ppf


class AlignmentError(RuntimeError):
    """The declared parked alignment saw the aircraft move."""


class GfIns:
    def __init__(self, cfg, array, state0: NavState, P0, imu_rate_hz, align=True):
        self.cfg = cfg
        self.array = array
        self.ins = Strapdown(array, state0)
        self.n = n_states(array.size)
        self.P = np.array(P0, dtype=float)
        self.dt = 1.0 / imu_rate_hz
        self.block_len = whole_ratio(cfg.epoch_s, self.dt)
        if self.block_len is None:
            raise ValueError(f"nav config epoch_s = {cfg.epoch_s:g} s must be a whole multiple "
                             f"of the IMU sample interval 1/{imu_rate_hz:g} Hz = {self.dt:g} s")
        self.output_every = cfg.epochs_per_output
        # the datasheet density is one-sided; the continuous-time model takes the two-sided PSD
        self.Q = noise_psd(array, cfg.sensor.noise_density ** 2 / 2, cfg.bias_walk_psd)
        self.gate = chi2_ppf(cfg.gps_gate_probability, measurements.GPS_SIZE)
        self.align_until = state0.t_s + cfg.alignment_s if (align and cfg.alignment_s) else None
        self._buf = np.empty((self.block_len, array.size))     # an epoch's samples so far
        self._n_buf = 0
        self._gps = deque()
        # per epoch, for fixes that arrive late: [t, [lat, lon, h, v_n] before the epoch's
        # feedback, the Phi that propagated the errors into it, its feedback]
        self._history = deque(maxlen=HISTORY_EPOCHS)
        self.stale_fixes = 0                  # measured before a re-alignment, come after it
        self._epochs = 0
        self._f_ref = None
        self._recent_nis = deque(maxlen=cfg.divergence_window_fixes)
        self._reject_streak = 0
        self._prev_fix = None
        self._A_prev = None                   # the previous block's mean outputs
        self._bias_accepted = (self.ins.b.copy(), self.P[DB, DB].copy())   # at the last good fix
        # the last second's block mean outputs, bias-compensated (for re-alignment)
        self._recent_A = deque(maxlen=int(round(1.0 / cfg.epoch_s)))
        self._db_diagonal = (np.arange(self.n)[DB],) * 2    # P[DB, DB]'s diagonal
        self.rejected = 0
        self.realignments = []              # (t, reason) of each re-alignment from GPS
        self.diverged_at = None
        self._states = np.zeros(1024, nav_dtype(array.size))   # grows by doubling
        self._n_states = 0
        self.innovations = []
        self._remember(None)
        self._output()

    # -- inputs ------------------------------------------------------------------------
    def add_imu(self, A):
        """Consecutive IMU samples A (k, m), any k: each epoch runs once its block is whole."""
        A = np.ascontiguousarray(A, dtype=float)
        i = 0
        if self._n_buf:
            i = min(self.block_len - self._n_buf, len(A))
            self._buf[self._n_buf:self._n_buf + i] = A[:i]
            self._n_buf += i
            if self._n_buf < self.block_len:
                return
            self._n_buf = 0
            self._epoch(self._buf)
        while len(A) - i >= self.block_len:
            self._epoch(A[i:i + self.block_len])
            i += self.block_len
        self._n_buf = len(A) - i
        self._buf[:self._n_buf] = A[i:]

    def add_gps(self, fix):
        self._gps.append(fix)

    @property
    def states(self):
        """The nav_dtype records output so far (a view: copy to keep)."""
        return self._states[:self._n_states]

    @property
    def aligning(self):
        return self.align_until is not None and self.ins.t < self.align_until - 1e-9

    # -- one epoch ---------------------------------------------------------------------
    def _epoch(self, block):
        cfg, ins = self.cfg, self.ins
        A_mean = block.sum(0) / len(block)
        if self.aligning:
            self._check_motion(A_mean)
        self._recent_A.append(A_mean - ins.b)
        f_n = ins.run(block, self.dt)
        C_nb = ins.C_nb
        F = system_matrix(self.array, ins.lat, ins.h, ins.v_n, C_nb, f_n, ins.omega_ib_b)
        Phi, Qd = kalman.discretise(F, noise_matrix(self.array, C_nb), self.Q, cfg.epoch_s)
        self.P = kalman.predict(self.P, Phi, Qd)
        if self._A_prev is not None:
            # eq. (23) lumps the scale factor into the bias: b_j = dbr_j + dsr_j A_j, so a
            # change of A_j moves b_j by dsr_j dA_j, unknown with the datasheet's sigma
            self.P[self._db_diagonal] += (cfg.sensor.scale_factor * (A_mean - self._A_prev)) ** 2
        self._A_prev = A_mean
        self._epochs += 1
        self._remember(Phi)
        x = np.zeros(self.n)
        while self._gps and self._gps[0]['t_avail_s'] <= ins.t + 1e-9:
            x = self._gps_update(x, self._gps.popleft())
        n = self.n
        if cfg.mode == "fixed-wing" or self.aligning:
            if self.aligning:
                pseudo = [measurements.zero_velocity(ins.v_n, cfg.zupt_sigma_mps, n),
                          measurements.zero_rate(ins.omega_ib_b, C_nb, ins.lat,
                                                 cfg.zero_rate_sigma_radps, n)]
            else:
                pseudo = [measurements.lateral_velocity(ins.v_n, C_nb,
                                                        cfg.lateral_velocity_sigma_mps, n)]
            for z, H, R in pseudo:
                x, self.P = kalman.update(x, self.P, z, H, R)
        self._feedback(x)
        if not np.isfinite(self.P).all() or not np.isfinite(ins.lat):
            self._diverge("non-finite state or covariance")
        if self._epochs % self.output_every == 0:
            self._output()

    def _gps_update(self, x, fix):
        if fix['t_s'] < self._history[0][0] - 0.5 * self.dt and self.realignments:
            # its INS state was replaced by the re-alignment: no error to compare it with
            self.stale_fixes += 1
            return x
        past, A, b = self._state_at(fix['t_s'])
        z, H, R = measurements.gps(past, fix, self.n)
        # a late fix measures the error of its own epoch: e_then = A e_now + b
        z, H = z - H @ b, H @ A
        nu, S, nis = kalman.innovation(x, self.P, z, H, R)
        accepted = nis <= self.gate
        if accepted:
            x, self.P = kalman.update(x, self.P, z, H, R)
            self._reject_streak = 0
            # biases as corrected by this fix (the epoch's feedback removes x[DB])
            self._bias_accepted = (self.ins.b - x[DB], self.P[DB, DB].copy())
        else:
            self.rejected += 1
            self._reject_streak += 1
        prev, self._prev_fix = self._prev_fix, fix
        # the paper's filter has no re-alignment: `paper` mode shows what it does alone
        if (self.cfg.mode != "paper" and not accepted
                and self._reject_streak >= self.cfg.realign_after_rejections
                and prev is not None and fix['t_s'] - prev['t_s'] <= 1.5
                and np.hypot(*fix['v_n'][:2]) >= self.cfg.realign_min_speed_mps):
            x = self._realign(prev, fix)
        rec = np.zeros((), INNOVATION_DTYPE)
        rec['t_s'], rec['nu'], rec['S'], rec['nis'], rec['accepted'] = fix['t_s'], nu, S, nis, accepted
        self.innovations.append(rec)
        self._recent_nis.append(nis)
        cfg, dof = self.cfg, measurements.GPS_SIZE
        if self._reject_streak >= cfg.divergence_rejections:
            self._diverge(f"{self._reject_streak} GPS fixes in a row rejected by the gate")
        elif (len(self._recent_nis) == cfg.divergence_window_fixes
              and np.mean(self._recent_nis) > cfg.divergence_nis_factor * dof):
            self._diverge(f"mean NIS {np.mean(self._recent_nis):.1f} over the last "
                          f"{cfg.divergence_window_fixes} fixes exceeds "
                          f"{cfg.divergence_nis_factor:g} x {dof}")
        return x

    def _realign(self, prev, fix):
        """Rebuild the solution from GPS (nav.realign) and restart the covariance. The bias
        estimates and their uncertainty go back to those of the last accepted fix: while
        the attitude was lost, the pseudo-measurements pushed its errors into the biases
        (a J1 combination a few mg off runs the rate away within a second of re-aligning).
        Returns the zero error state."""
        cfg, ins = self.cfg, self.ins
        # the last second's mean body specific force; without the centripetal term, which
        # needs the rate being re-aligned (< 0.01 m/s^2 at aircraft rates)
        f_b = np.mean(self._recent_A, 0) @ self.array.P_f.T
        C_nb, omega_nb_n = realign.from_gps(f_b, prev, fix)
        lat, lon, h = float(fix['lat_rad']), float(fix['lon_rad']), float(fix['h_m'])
        v_n = np.array(fix['v_n'], float)
        omega_in = earth.omega_ie_n(lat) + earth.omega_en_n(lat, h, v_n)
        # the fix is dt_fix old (latency): its position carried to now along its velocity,
        # eq. (5) in geodetic coordinates
        dt_fix = ins.t - float(fix['t_s'])
        R_N, R_M = earth.radii(lat)
        lat_now = lat + v_n[0] * dt_fix / (R_M + h)
        lon_now = lon + v_n[1] * dt_fix / ((R_N + h) * np.cos(lat))
        bias, bias_P = self._bias_accepted
        ins.set_state(NavState(ins.t, lat_now, lon_now, h - v_n[2] * dt_fix, v_n,
                               quat_from_mat(C_nb), C_nb.T @ (omega_in + omega_nb_n), bias))
        self.P = initial_covariance(self.array, [fix['sigma_lat_rad'], fix['sigma_lon_rad'], fix['sigma_h_m']],
                                    fix['sigma_v_mps'], cfg.realign_sigma_tilt_rad,
                                    cfg.realign_sigma_heading_rad, cfg.realign_sigma_rate_radps, 0.0)
        self.P[DB, DB] = bias_P
        self._reject_streak = 0
        self._recent_nis.clear()
        self.realignments.append((ins.t, f"{self.cfg.realign_after_rejections} GPS fixes in a row "
                                         "rejected: attitude rebuilt from GPS"))
        # a new state: the errors of the old one's epochs say nothing of its errors
        self._history.clear()
        self._remember(None)
        return np.zeros(self.n)

    def _diverge(self, reason):
        if self.diverged_at is None:
            self.diverged_at = (self.ins.t, reason)

    def _state_at(self, t):
        """The INS (lat, lon, h, v_n) at the past epoch t, before its feedback, and (A, b)
        with e_t = A e_now + b relating its error to the current one. An epoch back,
        e_(i-1) = xhat_(i-1) + Phi_i^-1 e_i: its feedback added back, its propagation undone
        (the process noise in between neglected). Taking the fix for the current error
        instead (A = I) lagged the solution by the latency in a turn: F16, 0.3 s, NIS 290."""
        A, b = np.eye(self.n), np.zeros(self.n)
        for k, (t_k, r_v, Phi, xhat) in enumerate(reversed(self._history)):
            if k:
                b = b + xhat
            if abs(t_k - t) < 0.5 * self.dt:
                return (r_v[0], r_v[1], r_v[2], r_v[3:]), A, b
            if Phi is None:         # the start, or a re-alignment: nothing before it
                break
            A, b = np.linalg.solve(Phi, A), np.linalg.solve(Phi, b)
        raise ValueError(f"GPS fix at t = {t:.3f} s is not at an epoch of the last "
                         f"{len(self._history)} epochs (latency too large or not on the epoch grid)")

    def _remember(self, Phi):
        ins = self.ins
        self._history.append([ins.t, np.concatenate([ins.x[POS], ins.x[VEL]]), Phi, None])

    def _feedback(self, x):
        """Closed loop (Fig. 2): remove the estimated errors from the INS; x resets to 0."""
        self._history[-1][3] = x.copy()
        self.ins.correct(x[DR], x[DV], x[EPS], x[DW], x[DB])

    def _check_motion(self, A_mean):
        f_b = A_mean @ self.array.P_f.T
        if self._f_ref is None:
            self._f_ref = f_b
        elif np.max(np.abs(f_b - self._f_ref)) > self.cfg.motion_threshold_mps2:
            raise AlignmentError(
                f"alignment aborted at t = {self.ins.t:.2f} s: the accelerometers show motion "
                f"(specific force changed by {np.max(np.abs(f_b - self._f_ref)) * 1e3 / G0:.1f} mg, "
                f"limit {self.cfg.motion_threshold_mps2 * 1e3 / G0:.1f} mg); "
                "the aircraft must stay parked for the declared alignment_s")

    # -- outputs -----------------------------------------------------------------------
    def _output(self):
        if self._n_states == len(self._states):
            self._states = np.concatenate([self._states, np.zeros_like(self._states)])
        _write_state(self._states, self._n_states, self.ins.t, self.ins.x, self.ins.b, self.P,
                     self.aligning)
        self._n_states += 1

    def summary(self):
        nis = np.array([r['nis'] for r in self.innovations])
        return {"fixes": len(nis), "rejected": self.rejected,
                "realignments": len(self.realignments),
                "realigned_at_s": [t for t, _ in self.realignments],
                "stale_fixes": self.stale_fixes,
                "nis_mean": float(nis.mean()) if len(nis) else float("nan"),
                "diverged": self.diverged_at is not None,
                "diverged_at_s": self.diverged_at[0] if self.diverged_at else None,
                "divergence_reason": self.diverged_at[1] if self.diverged_at else None}


@njit(cache=True)
def _write_state(states, i, t, x, b, P, aligning):
    """states[i] (nav_dtype) from the INS state x, its biases b and the covariance P."""
    # compiled: a structured record's 14 fields cost numpy more than the filter's algebra
    out = states[i]
    sig = np.sqrt(np.diag(P))
    out['t_s'] = t
    out['lat_rad'], out['lon_rad'], out['h_m'] = x[LAT], x[LON], x[HGT]
    out['v_n'][:] = x[VEL]
    out['q_nb'][:] = x[QUAT]
    out['omega_ib_b'][:] = x[RATE]
    out['bias'][:] = b
    out['sigma_r'][:] = sig[DR]
    out['sigma_v'][:] = sig[DV]
    out['sigma_eps'][:] = sig[EPS]
    out['sigma_omega'][:] = sig[DW]
    out['sigma_bias'][:] = sig[DB]
    out['aligning'] = aligning


def ground_start(cfg, array, t0, first_fix, block, heading_rad, imu_rate_hz):
    """The ground-start initial conditions: (NavState, P0).

    Position from the first GPS fix, velocity zero (parked), roll and pitch by levelling
    the mean specific force of the first block, heading as configured (the runway
    heading a pilot enters), rate = Earth rate, biases zero with the datasheet sigma.
    """
    f_b = np.asarray(block, float).mean(0) @ array.P_f.T
    roll = np.arctan2(-f_b[1], -f_b[2])
    pitch = np.arctan2(f_b[0], np.hypot(f_b[1], f_b[2]))
    C_nb = mat_from_euler(roll, pitch, heading_rad)
    lat = float(first_fix['lat_rad'])
    state = NavState(t0, lat, float(first_fix['lon_rad']), float(first_fix['h_m']), np.zeros(3),
                     quat_from_mat(C_nb), C_nb.T @ earth.omega_ie_n(lat), np.zeros(array.size))
    sig_r = [first_fix['sigma_lat_rad'], first_fix['sigma_lon_rad'], first_fix['sigma_h_m']]
    return state, initial_covariance(array, sig_r, cfg.sigma_velocity_mps, cfg.sigma_tilt_rad,
                                     cfg.sigma_heading_rad, cfg.sigma_rate_radps,
                                     cfg.initial_bias_sigma)
