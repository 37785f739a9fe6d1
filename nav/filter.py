"""The aided-INS engine, and the GF-INS on it: mechanisation + error-state Kalman filter,
closed loop (Fig. 2).

AidedIns runs an INS given its model: GfModel here (18 states, eq. (8)-(28)), or
nav.gyro_ins.GyroModel (15 states). Feed IMU samples (`add_imu`, runs of any length) and
GPS fixes (`add_gps`) in time order. Every epoch (a block of IMU samples, 0.1 s by default)
the filter propagates (the INS integrates the block, the covariance goes with the model's
F and G: eq. (26)-(27) for the GF-INS), updates with the measurements due (GPS: eq.
(29)-(32); pseudo-measurements), feeds the estimated errors back into the INS and resets
them to zero. When each measurement is due, the gate, the re-alignment trigger and the
divergence rule are nav.control's; the Kalman algebra is nav.kalman's, each measurement's
(z, H, R) nav.measurements', the late fixes' mapping nav.history's: one engine for both.
A model supplies what differs: `imu` (sample width, a row's specific force), `cfg`, `n`,
`BIAS` (its bias states, one per IMU output), `strapdown`, `error_model` (F, G), `Q`,
`bias_bump` (its lumped scale factors), `rate_measurement`, `lateral_velocity_sigma_mps`,
`record_variances`, `RECORD_RATE` and `record_rate_variance` (the covariance record's rate
block) and its own states' sigmas at a start and a re-alignment.
Outputs accumulate in `states` (nav_dtype records), `covariances` (COVARIANCE_DTYPE records,
one per state) and `innovations` (INNOVATION_DTYPE records).
"""
from collections import deque

import numpy as np

from . import earth, kalman, measurements, realign
from .control import Alignment, AlignmentError, EpochBlocks, GpsControl, Health, pseudo_measurements
from .errormodel import noise_matrix, noise_psd, system_matrix
from .history import EpochHistory
from .mechanisation import Strapdown
from .output import StateLog
from .rotation import mat_from_euler, quat_from_mat
from .states import DB, DW, NavState, covariance, n_states, nav_sigmas

__all__ = ["AidedIns", "AlignmentError", "GfIns", "GfModel", "ground_start"]


class GfModel:
    """The GF-INS's parts for the engine: the accelerometer array, its strapdown, F and G
    of eq. (26)-(27), Q of eq. (28) and the 18-state layout of eq. (8)."""
    # the covariance record's rate block (nav.output): the rate state's, as it is
    RECORD_RATE, record_rate_variance = DW, 0.0

    def __init__(self, cfg, array):
        self.cfg, self.imu = cfg, array
        self.n = n_states(array.size)
        self.BIAS = DB
        m = array.size
        # the datasheet density is one-sided; the continuous-time model takes the two-sided PSD
        self.Q = noise_psd(np.full(m, cfg.sensor.noise_density ** 2 / 2),
                           np.full(m, cfg.bias_walk_psd))
        self._scale_factor = cfg.sensor.scale_factor
        self.lateral_velocity_sigma_mps = cfg.lateral_velocity_sigma_mps
        self.start_sigmas = ((DW, cfg.sigma_rate_radps), (DB, cfg.initial_bias_sigma))
        self.realign_sigmas = ((DW, cfg.realign_sigma_rate_radps),)
        self._H_omega = np.zeros((3, self.n))
        self._H_omega[:, DW] = np.eye(3)

    def strapdown(self, state):
        return Strapdown(self.imu, state)

    def error_model(self, ins, f_n, C_nb):
        """(F, G) after the INS ins propagated a block: its mean f_n, its attitude C_nb."""
        F = system_matrix(self.imu, ins.lat, ins.h, ins.v_n, C_nb, f_n, ins.omega_ib_b)
        return F, noise_matrix(self.imu, C_nb)

    def bias_bump(self, A, A_prev, b):
        """The variance the biases gain between epochs of mean outputs A_prev and A: eq.
        (23) lumps the scale factor into the bias, b_j = dbr_j + dsr_j A_j, so a change of
        A_j moves b_j by dsr_j dA_j, unknown with the datasheet's sigma (the change is the
        same with the bias estimates b removed)."""
        return (self._scale_factor * (A - A_prev)) ** 2

    def rate_measurement(self, ins):
        """(omega_hat, H_omega, sigma) for the parked zero-rate measurement: the rate state."""
        return ins.omega_ib_b, self._H_omega, self.cfg.zero_rate_sigma_radps

    @staticmethod
    def record_variances(P):
        """The variances of a nav_dtype record's 1-sigma fields: the layouts are the same."""
        return np.diag(P)


class AidedIns:
    """The filter: add_imu / add_gps in; states, innovations and summary() out."""

    def __init__(self, model, state0: NavState, P0, imu_rate_hz, align=True):
        self.model = model
        self.cfg = cfg = model.cfg
        self.imu = model.imu
        self.ins = model.strapdown(state0)
        self.n = model.n
        self.P = np.array(P0, dtype=float)
        self.dt = 1.0 / imu_rate_hz
        self.blocks = EpochBlocks(cfg.epoch_s, imu_rate_hz, self.imu.size)
        self.alignment = Alignment(cfg, self.imu, state0.t_s, align)
        self.health = Health(cfg)
        self.gps = GpsControl(cfg, self.health)
        self.history = EpochHistory(self.n, self.dt, self.ins)
        self._A_prev = None                   # the previous block's mean outputs
        # the last second's block mean outputs, bias-compensated (for re-alignment)
        self._recent_A = deque(maxlen=int(round(1.0 / cfg.epoch_s)))
        self._bias_idx = np.arange(self.n)[model.BIAS]
        # the biases and their covariance at the last good fix
        self._bias_accepted = (self.ins.b.copy(), self.P[model.BIAS, model.BIAS].copy())
        self.log = StateLog(self.imu.size, cfg.epochs_per_output, model.record_variances,
                            model.RECORD_RATE, model.record_rate_variance)
        self.log.write(self.ins, self.P, self.aligning)

    # -- inputs ------------------------------------------------------------------------
    def add_imu(self, A):
        """Consecutive IMU samples A (k, m), any k: each epoch runs once its block is whole."""
        for block in self.blocks.split(A):
            self._epoch(block)

    def add_gps(self, fix):
        self.gps.add(fix)

    # -- outputs -----------------------------------------------------------------------
    @property
    def states(self):
        """The nav_dtype records output so far (a view: copy to keep)."""
        return self.log.records

    @property
    def covariances(self):
        """The COVARIANCE_DTYPE records beside the states (a view: copy to keep)."""
        return self.log.covariances

    @property
    def aligning(self):
        return self.alignment.active(self.ins.t)

    innovations = property(lambda self: self.gps.innovations)
    rejected = property(lambda self: self.gps.rejected)
    stale_fixes = property(lambda self: self.gps.stale_fixes)
    realignments = property(lambda self: self.gps.realignments)
    diverged_at = property(lambda self: self.health.diverged_at)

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

    # -- one epoch ---------------------------------------------------------------------
    def _epoch(self, block):
        ins = self.ins
        A_mean = block.sum(0) / len(block)
        self.alignment.check_parked(A_mean, ins.t)
        C_nb = self._propagate(block, A_mean)
        x = np.zeros(self.n)
        for fix in self.gps.due(ins.t, self.history):
            x = self._update_gps(x, fix)
        for z, H, R in pseudo_measurements(self.model, self.aligning, ins, C_nb):
            x, self.P = kalman.update(x, self.P, z, H, R)
        self._feedback(x)
        self.health.after_epoch(ins.t, self.P, ins.lat)
        self.log.end_epoch(ins, self.P, self.aligning)

    def _propagate(self, block, A_mean):
        """The INS over the block and P with its Phi, Qd; returns the INS attitude C_nb."""
        cfg, ins, model = self.cfg, self.ins, self.model
        self._recent_A.append(A_mean - ins.b)
        f_n = ins.run(block, self.dt)
        C_nb = ins.C_nb
        F, G = model.error_model(ins, f_n, C_nb)
        Phi, Qd = kalman.discretise(F, G, model.Q, cfg.epoch_s)
        self.P = kalman.predict(self.P, Phi, Qd)
        if self._A_prev is not None:
            # the scale factors lumped into the biases (eq. (23))
            b = self._bias_idx
            self.P[b, b] += model.bias_bump(A_mean, self._A_prev, ins.b)
        self._A_prev = A_mean
        self.history.remember(ins, Phi)
        return C_nb

    def _update_gps(self, x, fix):
        """eq. (29)-(32) at the fix's own epoch, if the gate takes it; a rejection may
        re-align the INS instead. Returns the error state x after it."""
        past, A, b = self.history.state_at(fix['t_s'])
        z, H, R = measurements.gps(past, fix, self.n)
        # a late fix measures the error of its own epoch: e_then = A e_now + b
        z, H = z - H @ b, H @ A
        nu, S, nis = kalman.innovation(x, self.P, z, H, R)
        accepted, realign_from = self.gps.gate(fix, nis)
        if accepted:
            x, self.P = kalman.update(x, self.P, z, H, R)
            # biases as corrected by this fix (the epoch's feedback removes x[BIAS])
            bias = self.model.BIAS
            self._bias_accepted = (self.ins.b - x[bias], self.P[bias, bias].copy())
        elif realign_from is not None:
            x = self._realign(realign_from, fix)
        self.gps.record(self.ins.t, fix, nu, S, nis, accepted)
        return x

    def _realign(self, prev, fix):
        """Rebuild the solution from GPS (nav.realign) and restart the covariance. The bias
        estimates and their uncertainty go back to those of the last accepted fix: while
        the attitude was lost, the pseudo-measurements pushed its errors into the biases
        (a J1 combination a few mg off runs the rate away within a second of re-aligning).
        Returns the zero error state."""
        cfg, ins, model = self.cfg, self.ins, self.model
        # the last second's mean body specific force; without the GF array's centripetal
        # term, which needs the rate being re-aligned (< 0.01 m/s^2 at aircraft rates)
        f_b = self.imu.specific_force(np.mean(self._recent_A, 0))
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
        self.P = covariance(self.n, (
            *nav_sigmas([fix['sigma_lat_rad'], fix['sigma_lon_rad'], fix['sigma_h_m']],
                        fix['sigma_v_mps'], cfg.realign_sigma_tilt_rad,
                        cfg.realign_sigma_heading_rad), *model.realign_sigmas))
        self.P[model.BIAS, model.BIAS] = bias_P
        self.gps.realigned(ins.t)
        self.history.restart(ins)
        return np.zeros(self.n)

    def _feedback(self, x):
        """Closed loop (Fig. 2): remove the estimated errors from the INS; x resets to 0."""
        self.history.fed_back(x)
        self.ins.correct(x)


class GfIns(AidedIns):
    """The GF-INS: the engine on GfModel(cfg, array)."""

    def __init__(self, cfg, array, state0: NavState, P0, imu_rate_hz, align=True):
        super().__init__(GfModel(cfg, array), state0, P0, imu_rate_hz, align)


def ground_start(model, t0, first_fix, block, heading_rad):
    """The ground-start initial conditions of the INS of `model`: (NavState, P0).

    Position from the first GPS fix, velocity zero (parked), roll and pitch by levelling
    the mean specific force of the first block, heading as configured (the runway
    heading a pilot enters), rate = Earth rate, biases zero with the model's start sigmas.
    """
    cfg = model.cfg
    f_b = model.imu.specific_force(np.asarray(block, float).mean(0))
    roll = np.arctan2(-f_b[1], -f_b[2])
    pitch = np.arctan2(f_b[0], np.hypot(f_b[1], f_b[2]))
    C_nb = mat_from_euler(roll, pitch, heading_rad)
    lat = float(first_fix['lat_rad'])
    state = NavState(t0, lat, float(first_fix['lon_rad']), float(first_fix['h_m']), np.zeros(3),
                     quat_from_mat(C_nb), C_nb.T @ earth.omega_ie_n(lat),
                     np.zeros(model.imu.size))
    sig_r = [first_fix['sigma_lat_rad'], first_fix['sigma_lon_rad'], first_fix['sigma_h_m']]
    return state, covariance(model.n, (*nav_sigmas(sig_r, cfg.sigma_velocity_mps,
                                                   cfg.sigma_tilt_rad, cfg.sigma_heading_rad),
                                       *model.start_sigmas))
