"""The aided-INS engine, and the GF-INS on it: mechanisation + error-state Kalman filter,
closed loop (Fig. 2).

AidedIns runs an INS given its model: GfModel here (18 states, eq. (8)-(28)), or
nav.gyro_ins.GyroModel (15 states). Feed IMU samples (`add_imu`, runs of any length) and
GPS fixes (`add_gps`) in time order. Every epoch (a block of IMU samples, 0.1 s by default)
the filter propagates (the INS integrates the block, the covariance goes with the model's
F and G: eq. (26)-(27) for the GF-INS), updates with the measurements due (GPS: eq.
(29)-(32); pseudo-measurements), feeds the estimated errors back into the INS and resets
them to zero. When each measurement is due, the gate, the re-alignment trigger, the
attitude check and the divergence rule are nav.control's; the Kalman algebra is
nav.kalman's, each measurement's (z, H, R) nav.measurements', the late fixes' mapping
nav.history's: one engine for both.
The engine appends to the model's error states one scale-factor error per IMU output
(SCALE): eq. (23) lumps dsr_j A_j into the bias, and a constant dsr_j moves it by dsr_j dA_j
whenever the output changes, coherently over a turn's entry (a noise per epoch summed to a
tenth of it over a 1 s roll-in). The velocity takes the second-order mean of its specific
force (nav.errormodel.attitude_rectification).
A model supplies what differs: `imu` (sample width, a row's specific force), `cfg`, `n`,
`BIAS` (its bias states, one per IMU output), `strapdown`, `error_model` (F, G), `Q`,
`scale_factor_sigma` (per output), `rate_measurement`, `RATE_ERROR` (its rate-error states),
`record_variances` and its own states' sigmas at a start and a re-alignment. Outputs
accumulate in `states` (nav_dtype records) and `innovations` (INNOVATION_DTYPE records).
"""
from collections import deque

import numpy as np

from . import earth, kalman, measurements, realign
from .config import HISTORY_EPOCHS
from .control import (
    Alignment,
    AlignmentError,
    AttitudeCheck,
    EpochBlocks,
    GpsControl,
    Health,
    LateralAiding,
    parked_measurements,
)
from .errormodel import attitude_rectification, noise_matrix, noise_psd, system_matrix
from .history import EpochHistory
from .mechanisation import Strapdown
from .output import StateLog
from .rotation import mat_from_euler, quat_from_mat, skew
from .states import DB, DW, EPS, NavState, covariance, n_states, nav_sigmas

__all__ = ["AidedIns", "AlignmentError", "GfIns", "GfModel", "ground_start"]


class GfModel:
    """The GF-INS's parts for the engine: the accelerometer array, its strapdown, F and G
    of eq. (26)-(27), Q of eq. (28) and the 18-state layout of eq. (8)."""

    def __init__(self, cfg, array):
        self.cfg, self.imu = cfg, array
        self.n = n_states(array.size)
        self.BIAS = DB
        m, spec = array.size, cfg.sensor
        # the datasheet density is one-sided; the continuous-time model takes the two-sided
        # PSD; the biases walk with the instability's driving noise (nav.sensor_spec)
        self.Q = noise_psd(np.full(m, spec.noise_density ** 2 / 2),
                           np.full(m, spec.bias_walk_psd))
        self.scale_factor_sigma = np.full(m, spec.scale_factor)
        self.RATE_ERROR = DW              # the states of the rate error that turns the attitude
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
        m = self.imu.size
        # the model's error states, then the error of each IMU output's scale factor (the
        # lumped bias of eq. (23), b_j = dbr_j + dsr_j A_j, moves by dsr_j dA_j whenever the
        # output A_j changes: a constant dsr_j, not a noise, moves it; docs/filter.md)
        self.n_model, self.SCALE = model.n, slice(model.n, model.n + m)
        self.n = model.n + m
        self.P = with_scale_factors(P0, model.scale_factor_sigma)
        self.scale = np.zeros(m)              # the scale-factor estimates (dimensionless)
        self.dt = 1.0 / imu_rate_hz
        self.blocks = EpochBlocks(cfg.epoch_s, imu_rate_hz, self.imu.size)
        self.alignment = Alignment(cfg, self.imu, state0.t_s, align)
        self.health = Health(cfg)
        self.gps = GpsControl(cfg, self.health)
        self.lateral = (LateralAiding(cfg, model.RATE_ERROR)
                        if cfg.mode == "fixed-wing" else None)
        self.attitude = AttitudeCheck(cfg, self.lateral)
        self.history = EpochHistory(self.n, self.dt, self.ins)
        self._A_prev = None                   # the previous block's mean outputs
        # (end time, mean outputs) of the recent blocks: a re-alignment's fix pair may be
        # up to HISTORY_EPOCHS old (latency) and 1.5 s apart
        self._recent_A = deque(maxlen=HISTORY_EPOCHS + int(round(1.5 / cfg.epoch_s)))
        # the bias and scale-factor states, and their estimates and covariance at the last
        # good fix (with the block mean outputs then)
        self._bias_idx = np.arange(model.n)[model.BIAS]
        self._sensor_idx = np.r_[self._bias_idx, np.arange(self.n)[self.SCALE]]
        self._sensor_accepted = None
        self.log = StateLog(m, cfg.epochs_per_output,
                            lambda P: model.record_variances(P[:model.n, :model.n]))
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
    def aligning(self):
        return self.alignment.active(self.ins.t)

    innovations = property(lambda self: self.gps.innovations)
    rejected = property(lambda self: self.gps.rejected)
    stale_fixes = property(lambda self: self.gps.stale_fixes)
    realignments = property(lambda self: self.gps.realignments)
    realign_refusals = property(lambda self: self.gps.realign_refusals)
    diverged_at = property(lambda self: self.health.diverged_at)

    def summary(self):
        nis = np.array([r['nis'] for r in self.innovations])
        return {"fixes": len(nis), "rejected": self.rejected,
                "realignments": len(self.realignments),
                "realigned_at_s": [t for t, _ in self.realignments],
                "realign_reasons": [why for _, why in self.realignments],
                "realigns_refused": len(self.realign_refusals),
                "stale_fixes": self.stale_fixes,
                **({f"lateral_{k}": getattr(self.lateral, k)
                    for k in ("used", "deweighted", "refused")} if self.lateral else {}),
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
        if self.aligning:
            for z, H, R in parked_measurements(self.model, self.n, ins, C_nb):
                x, self.P = kalman.update(x, self.P, z, H, R)
        elif self.lateral is not None:
            x = self._update_lateral(x, ins, C_nb)
        self._feedback(x)
        self.health.after_epoch(ins.t, self.P, ins.lat)
        self.log.end_epoch(ins, self.P, self.aligning)

    def _propagate(self, block, A_mean):
        """The INS over the block and P with its Phi, Qd; returns the INS attitude C_nb."""
        cfg, ins, model = self.cfg, self.ins, self.model
        dA = np.zeros_like(A_mean) if self._A_prev is None else A_mean - self._A_prev
        self._A_prev = A_mean
        # the lumped biases at this block's outputs: the scale factors' share moves with them
        ins.b += self.scale * dA
        f_n = ins.run(block, self.dt)
        self._recent_A.append((ins.t, A_mean))
        C_nb = ins.C_nb
        F, G = model.error_model(ins, f_n, C_nb)
        nm = self.n_model
        if not self.aligning:
            # the second-order mean of the block's specific force (not while parked: there
            # the zero-velocity updates hold v to 0.02 m/s, and this shift, outside the
            # linear model, had them "learn" the tilt the velocity cannot see)
            ins.accelerate(attitude_rectification(self.P[:nm, :nm], F, f_n) * cfg.epoch_s)
        Phi_model, Qd_model = kalman.discretise(F, G, model.Q, cfg.epoch_s)
        Phi, Qd = np.eye(self.n), np.zeros((self.n, self.n))
        Phi[:nm, :nm], Qd[:nm, :nm] = Phi_model, Qd_model
        # the bias errors step by the scale-factor errors times dA at the block's start,
        # db += dsr dA, before the block propagates them: Phi (I + E), E[BIAS, SCALE] = dA
        Phi[:nm, self.SCALE] = Phi_model[:, model.BIAS] * dA
        self.P = kalman.predict(self.P, Phi, Qd)
        self.history.remember(ins, Phi)
        return C_nb

    def _update_lateral(self, x, ins, C_nb):
        """The lateral-velocity aiding, if its rule takes it (nav.control.LateralAiding)."""
        m = self.lateral.measurement(ins.v_n, C_nb, self.P, self.n)
        if m is not None and self.lateral.gate(kalman.innovation(x, self.P, *m)[2]):
            x, self.P = kalman.update(x, self.P, *m)
        return x

    def _update_gps(self, x, fix):
        """eq. (29)-(32) at the fix's own epoch, if the gate takes it; a rejection may
        re-align the INS instead. Returns the error state x after it."""
        past, A, b = self.history.state_at(fix['t_s'])
        z, H, R = measurements.gps(past, fix, self.n)
        # a late fix measures the error of its own epoch: e_then = A e_now + b
        z, H = z - H @ b, H @ A
        nu, S, nis = kalman.innovation(x, self.P, z, H, R)
        lost = self.attitude.lost(self.ins.C_nb, self.P, fix)
        accepted, realign_from = self.gps.gate(fix, nis, lost, self.attitude.beyond_linear_range)
        if accepted:
            x, self.P = kalman.update(x, self.P, z, H, R)
            # the sensor estimates as corrected by this fix (the epoch's feedback removes x)
            i = self._sensor_idx
            self._sensor_accepted = (self.ins.b - x[self._bias_idx], self.scale - x[self.SCALE],
                                     self._A_prev, self.P[np.ix_(i, i)])
        elif realign_from is not None:
            x = self._realign(x, realign_from, fix)
        self.gps.record(self.ins.t, fix, nu, S, nis, accepted)
        return x

    def _sensor_states_to_keep(self):
        """(biases, scale factors, their covariance) a re-alignment keeps: those of the last
        accepted fix, carried to the current outputs by the scale-factor model (db +=
        dsr dA), or the current ones if no fix was ever accepted."""
        i = self._sensor_idx
        if self._sensor_accepted is None:
            return self.ins.b.copy(), self.scale.copy(), self.P[np.ix_(i, i)]
        bias, scale, A_then, P = self._sensor_accepted
        dA = self._A_prev - A_then
        m = len(dA)
        J = np.eye(2 * m)
        J[:m, m:] = np.diag(dA)
        return bias + scale * dA, scale, J @ P @ J.T

    def _mean_outputs(self, t0, t1):
        """The mean outputs of the blocks ending in (t0, t1]."""
        A = [A for t, A in self._recent_A if t0 + 1e-9 < t <= t1 + 1e-9]
        return np.mean(A, 0) if A else self._recent_A[-1][1]

    def _realign(self, x, prev, fix):
        """Rebuild the solution from GPS (nav.realign) and restart the covariance. The bias
        and scale-factor estimates and their uncertainty go back to those of the last
        accepted fix: while the attitude was lost, the pseudo-measurements pushed its
        errors into the biases (a J1 combination a few mg off runs the rate away within a
        second of re-aligning). Returns the zero error state, or x if nav.realign.check
        refuses the result (counted)."""
        cfg, ins, model = self.cfg, self.ins, self.model
        bias, scale, sensor_P = self._sensor_states_to_keep()
        # the mean body specific force over the fixes' interval, with the biases kept;
        # without the GF array's centripetal term, which needs the rate being re-aligned
        # (< 0.01 m/s^2 at aircraft rates)
        f_b = self.imu.specific_force(self._mean_outputs(prev['t_s'], fix['t_s']) - bias)
        C_nb, omega_nb_n, f_n = realign.from_gps(f_b, prev, fix)
        v_n = np.array(fix['v_n'], float)
        why = realign.check(C_nb, f_b, f_n, v_n, cfg.max_track_angle_rad,
                            cfg.realign_specific_force_tolerance_mps2)
        if why is not None:
            self.gps.realign_refused(ins.t, why)
            return x
        lat, lon, h = float(fix['lat_rad']), float(fix['lon_rad']), float(fix['h_m'])
        omega_in = earth.omega_ie_n(lat) + earth.omega_en_n(lat, h, v_n)
        # the fix is dt_fix old (latency): its position carried to now along its velocity,
        # eq. (5) in geodetic coordinates
        dt_fix = ins.t - float(fix['t_s'])
        R_N, R_M = earth.radii(lat)
        lat_now = lat + v_n[0] * dt_fix / (R_M + h)
        lon_now = lon + v_n[1] * dt_fix / ((R_N + h) * np.cos(lat))
        self.scale = scale
        ins.set_state(NavState(ins.t, lat_now, lon_now, h - v_n[2] * dt_fix, v_n,
                               quat_from_mat(C_nb), C_nb.T @ (omega_in + omega_nb_n), bias))
        self.P = covariance(self.n, (
            *nav_sigmas([fix['sigma_lat_rad'], fix['sigma_lon_rad'], fix['sigma_h_m']],
                        fix['sigma_v_mps'], 0.0, 0.0), *model.realign_sigmas))
        i = self._sensor_idx
        self.P[np.ix_(i, i)] = sensor_P
        # TRIAD's attitude: about f_n as uncertain as the configured heading; across it, the
        # GPS acceleration's noise over the pair (sqrt 2 sigma_v / dt per axis) over |f_n|,
        # and the kept biases' error, tied to them
        u = f_n / np.linalg.norm(f_n)
        sigma_a = np.sqrt(2) * float(fix['sigma_v_mps']) / float(fix['t_s'] - prev['t_s'])
        self.P[EPS, EPS] = (cfg.realign_sigma_heading_rad ** 2 * np.outer(u, u)
                            + (sigma_a / np.linalg.norm(f_n)) ** 2 * (np.eye(3) - np.outer(u, u)))
        tie_tilt_to_biases(self.P, model, C_nb, f_b, float(fix['t_s'] - prev['t_s']))
        self.gps.realigned(ins.t)
        self.history.restart(ins)
        return np.zeros(self.n)

    def _feedback(self, x):
        """Closed loop (Fig. 2): remove the estimated errors from the INS and the scale
        factors; x resets to 0."""
        self.history.fed_back(x)
        self.ins.correct(x[:self.n_model])
        self.scale -= x[self.SCALE]


def with_scale_factors(P0, scale_factor_sigma):
    """The engine's covariance from a model's P0: the scale-factor errors appended,
    independent of the rest, at their datasheet sigma."""
    nm, m = len(P0), len(scale_factor_sigma)
    P = np.zeros((nm + m, nm + m))
    P[:nm, :nm] = P0
    P[nm:, nm:] = np.diag(np.asarray(scale_factor_sigma, float) ** 2)
    return P


class GfIns(AidedIns):
    """The GF-INS: the engine on GfModel(cfg, array)."""

    def __init__(self, cfg, array, state0: NavState, P0, imu_rate_hz, align=True):
        super().__init__(GfModel(cfg, array), state0, P0, imu_rate_hz, align)


def ground_start(model, t0, first_fix, block, heading_rad):
    """The ground-start initial conditions of the INS of `model`: (NavState, P0).

    Position from the first GPS fix, velocity zero (parked), roll and pitch by levelling
    the mean specific force of the first block, heading as configured (the runway
    heading a pilot enters), rate = Earth rate, biases zero with the model's start sigmas.
    Levelling makes the tilt error the biases' horizontal specific force over g (and the
    block mean's white noise's): tie_tilt_to_biases.
    """
    cfg = model.cfg
    f_b = model.imu.specific_force(np.asarray(block, float).mean(0))
    roll = np.arctan2(-f_b[1], -f_b[2])
    pitch = np.arctan2(f_b[0], np.hypot(f_b[1], f_b[2]))
    C_nb = mat_from_euler(roll, pitch, heading_rad)
    lat = float(first_fix['lat_rad'])
    m = model.imu.size
    state = NavState(t0, lat, float(first_fix['lon_rad']), float(first_fix['h_m']), np.zeros(3),
                     quat_from_mat(C_nb), C_nb.T @ earth.omega_ie_n(lat), np.zeros(m))
    sig_r = [first_fix['sigma_lat_rad'], first_fix['sigma_lon_rad'], first_fix['sigma_h_m']]
    P0 = covariance(model.n, (*nav_sigmas(sig_r, cfg.sigma_velocity_mps, 0.0,
                                          cfg.sigma_heading_rad), *model.start_sigmas))
    tie_tilt_to_biases(P0, model, C_nb, f_b, cfg.epoch_s)
    return state, P0


def tie_tilt_to_biases(P, model, C_nb, f_b, mean_s):
    """Add to P (in place) the attitude error that aligning the measured specific force
    f_b, a mean over mean_s seconds, with its direction in n, f_n = C_nb f_b (levelling, a
    re-alignment's TRIAD), makes of the bias errors db (b_hat - b) and of the outputs' white
    noise: with w = -C_nb f_b(db) their specific-force error in n, the error about the axes
    across f_n is what cancels w there, eps = f_n x w / |f_n|^2 (level: eps_N = w_E / g,
    eps_E = -w_N / g); the mean's white noise, of two-sided PSD q per output, adds
    f_b(q / mean_s) in n the same way. Tied to the biases, the tilt is as uncertain as they
    are and the velocity cannot tell them apart (it sees w - eps x f_n); independent, the
    first velocity residuals would "learn" it from the noise."""
    m = model.imu.size
    f_n = C_nb @ f_b
    S = C_nb @ model.imu.specific_force(np.eye(m)).T      # outputs -> specific force in n
    across = skew(f_n) / (f_n @ f_n)
    L = across @ -S
    b = np.arange(model.n)[model.BIAS]
    P_e = L @ P[b]                    # eps's covariance with every state, through the biases
    P[EPS] += P_e
    P[:, EPS] += P_e.T
    P[EPS, EPS] += L @ P[np.ix_(b, b)] @ L.T     # the rows and columns added its cross terms
    noise = S @ np.diag(np.diag(model.Q)[:m] / mean_s) @ S.T
    P[EPS, EPS] += across @ noise @ across.T
