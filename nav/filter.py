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
force (nav.errormodel.second_order_terms), and its spread as a noise. The feedback takes
the reset's Jacobian (the tilt error turns with a heading correction). Parked, the error
model is linearised about the truth's fixed point; leaving the alignment, about the INS.
A model supplies what differs: `imu` (sample width, a row's specific force), `cfg`, `n`,
`BIAS` (its bias states, one per IMU output, its last), `strapdown`, `error_model` (F, G),
`Q`, `scale_factor_sigma` (per output), `rate_measurement`, `RATE_ERROR` (its rate-error
states), `record_variances`, `RECORD_RATE` and `record_rate_variance` (the covariance
record's rate block) and its own states' sigmas at a start and a re-alignment. Outputs
accumulate in `states` (nav_dtype records), `covariances` (COVARIANCE_DTYPE records, one per
state) and `innovations` (INNOVATION_DTYPE records).
"""
import math
from collections import deque

import numpy as np

from . import earth, kalman, measurements, realign
from .config import HISTORY_EPOCHS
from .control import (
    REALIGN_PAIR_S,
    Alignment,
    AlignmentError,
    AttitudeCheck,
    EpochBlocks,
    GpsControl,
    Health,
    LateralAiding,
    parked_measurements,
    parked_specific_force,
)
from .errormodel import (
    add_second_order_noise,
    noise_matrix,
    noise_psd,
    reset,
    second_order_terms,
    system_matrix,
    turn_tilt,
)
from .gyro_imu import GyroImu
from .history import EpochHistory
from .mechanisation import Strapdown
from .output import StateLog
from .rotation import mat_from_euler, mat_from_quat, quat_from_mat, quat_from_rotvec, skew
from .states import DB, DW, EPS, NavState, covariance, n_states, nav_sigmas

__all__ = ["AidedIns", "AlignmentError", "GfIns", "GfModel", "ground_start",
           "specific_force_outputs"]


class GfModel:
    """The GF-INS's parts for the engine: the accelerometer array, its strapdown, F and G
    of eq. (26)-(27), Q of eq. (28) and the 18-state layout of eq. (8)."""
    # the covariance record's rate block (nav.output): the rate state's, as it is
    RECORD_RATE, record_rate_variance = DW, 0.0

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

    def record_variances(self, P):
        """The variances of a nav_dtype record's 1-sigma fields, from the engine's P (its
        first states the model's): the layouts are the same."""
        return np.diag(P)[:self.n]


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
        # parked, the error model is linearised about the levelled attitude (None: flying)
        self._level_C_nb = self.ins.C_nb if self.aligning else None
        # (end time, mean outputs) of the recent blocks: a re-alignment's fix pair may be
        # up to HISTORY_EPOCHS old (latency) and REALIGN_PAIR_S apart
        self._recent_A = deque(maxlen=HISTORY_EPOCHS + int(round(REALIGN_PAIR_S / cfg.epoch_s)))
        # the bias and scale-factor states, and their estimates and covariance at the last
        # good fix (with the block mean outputs then)
        self._bias_idx = np.arange(model.n)[model.BIAS]
        # the biases, a model's last states, and the scale factors after them
        self._sensor_idx = slice(self._bias_idx[0], self.n)
        self._sensor_accepted = None
        self.log = StateLog(m, cfg.epochs_per_output, model.record_variances,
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
        C_nb, f_y = self._propagate(block, A_mean)
        if self._level_C_nb is not None and not self.aligning:
            self._leave_alignment(C_nb)
        x = np.zeros(self.n)
        for fix in self.gps.due(ins.t, self.history):
            x = self._update_gps(x, fix)
        if self.aligning:
            for z, H, R in parked_measurements(self.model, self.n, ins, C_nb):
                x, self.P = kalman.update(x, self.P, z, H, R)
        elif self.lateral is not None:
            x = self._update_lateral(x, ins, C_nb, f_y)
        self._feedback(x)
        self.health.after_epoch(ins.t, self.P, ins.lat)
        self.log.end_epoch(ins, self.P, self.aligning)

    def _propagate(self, block, A_mean):
        """The INS over the block and P with its Phi, Qd; returns the INS attitude C_nb and,
        for the lateral aiding (None without it), the block's mean body-y specific force."""
        cfg, ins, model = self.cfg, self.ins, self.model
        dA = np.zeros_like(A_mean) if self._A_prev is None else A_mean - self._A_prev
        self._A_prev = A_mean
        # the lumped biases at this block's outputs: the scale factors' share moves with them
        ins.b += self.scale * dA
        f_n = ins.run(block, self.dt)
        self._recent_A.append((ins.t, A_mean))
        C_nb = ins.C_nb
        F, G = self._error_model(f_n, C_nb)
        flying = self._level_C_nb is None
        if flying:
            # the second-order part of the block's specific force: its mean into the
            # velocity, its spread a noise on it (parked, the velocity updates take the whole
            # part into the biases: _leave_alignment)
            mean, spread = second_order_terms(self.P, F, f_n)
            ins.accelerate(mean, cfg.epoch_s)
        # the bias errors step by the scale-factor errors times dA at the block's start,
        # db += dsr dA, before the block propagates them: Phi (I + E), E[BIAS, SCALE] = dA
        self.P, Phi = kalman.propagate(self.P, F, G, model.Q, cfg.epoch_s, self._bias_idx, dA)
        if flying:
            add_second_order_noise(self.P, spread, model.RATE_ERROR.start, cfg.epoch_s,
                                   self.gps.fix_interval_s)
        self.history.remember(ins, Phi)
        # read here, before a fix's re-alignment can rebuild the rate and biases it is from
        f_y = None if self.lateral is None else ins.specific_force_b(A_mean)[1]
        return C_nb, f_y

    def _error_model(self, f_n, C_nb):
        """(F, G) for the block just propagated (its mean f_n, its end attitude C_nb): in
        flight about the INS's; parked about the truth's fixed point, the parked specific
        force (nav.control.parked_specific_force) and the levelled attitude. About a fixed
        point the tilt-bias split stays exactly unobservable; about the estimate its
        corrections' second-order changes of the Jacobians had the velocity updates take it
        for observable (a tilt 2x too confident after 60 s; paper-grade accelerometers)."""
        ins = self.ins
        if self._level_C_nb is None:
            return self.model.error_model(ins, f_n, C_nb)
        return self.model.error_model(ins, parked_specific_force(ins.lat, ins.h),
                                      self._level_C_nb)

    def _leave_alignment(self, C_nb):
        """The first epoch flying. Parked, the velocity updates took the whole second-order
        part of the specific force (nav.errormodel.second_order_terms: the products of the
        levelled tilt's and the biases' errors) into the bias estimates, as the specific
        force it looks like: their estimates give back its mean, which the propagation adds
        from now on, and are as much less certain as its spread (~0.4 mg at 20 mg of bias;
        taken as known, the take-off's acceleration put it into the pitch and the x bias,
        3x too confident). And the error model, from now on linearised about the INS's own
        attitude, takes the tilt error with it: the levelled attitude's heading, which the
        corrections since turned (the Earth rate's, with gyros that see it), turns it by the
        reset's Jacobian of that turn (turn_tilt)."""
        C0, ins = self._level_C_nb, self.ins
        f_parked = parked_specific_force(ins.lat, ins.h)
        F = self.model.error_model(ins, f_parked, C0)[0]
        mean, spread = second_order_terms(self.P, F, f_parked)
        looks = specific_force_outputs(self.imu, C0.T)         # outputs per unit f in n
        ins.b += looks @ mean
        b = self._bias_idx
        self.P[np.ix_(b, b)] += looks @ spread @ looks.T
        turn_tilt(self.P, math.remainder(math.atan2(C_nb[1, 0], C_nb[0, 0])
                                         - math.atan2(C0[1, 0], C0[0, 0]), 2 * math.pi))
        self._level_C_nb = None

    def _update_lateral(self, x, ins, C_nb, f_y):
        """The lateral-velocity aiding, if its rule takes it (nav.control.LateralAiding)."""
        m = self.lateral.measurement(ins.v_n, C_nb, f_y, self.P, self.n)
        if m is not None:
            x, self.P, taken = kalman.gated_update(x, self.P, *m, self.lateral.gate_nis)
            self.lateral.gated(taken)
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
                                     self._A_prev, self.P[i, i])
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
            return self.ins.b.copy(), self.scale.copy(), self.P[i, i]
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
        second of re-aligning). A late pair's solution is carried to now: the position
        along the velocity, the attitude along the GPS turn rate, the covariance by the
        model over the latency. Returns the zero error state, or x if the result is
        refused (counted): by nav.realign.check, or when its own attitude sigma would be
        beyond the linear range (fixes too close for their acceleration's noise, or too
        old for the rate's: with 6 s of latency the GF-INS cannot hold what it rebuilds)."""
        cfg, ins = self.cfg, self.ins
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
        kept = ins.x.copy(), ins.b.copy()
        P = self._realigned_covariance(C_nb, f_n, fix, prev, sensor_P)
        dt_fix = ins.t - float(fix['t_s'])        # the fix's latency
        self._set_realigned_state(fix, C_nb, omega_nb_n, v_n, bias, dt_fix)
        P = self._carry(P, f_n, round(dt_fix / cfg.epoch_s))
        sigma = np.sqrt(np.trace(P[EPS, EPS]))
        if sigma > cfg.linear_range_rad:
            ins.x[:], ins.b = kept
            self.gps.realign_refused(
                ins.t, f"its attitude {dt_fix:.1f} s after the fixes would be "
                       f"{np.degrees(sigma):.0f} deg uncertain, beyond the linear range")
            return x
        self.scale, self.P = scale, P
        self.gps.realigned(ins.t)
        self.history.restart(ins)
        return np.zeros(self.n)

    def _realigned_covariance(self, C_nb, f_n, fix, prev, sensor_P):
        """P of a re-alignment at the pair's time: position and velocity from the fix, the
        model's own re-alignment sigmas, the kept sensor states, and TRIAD's attitude: about
        f_n as uncertain as the configured heading; across it, the GPS acceleration's noise
        over the pair (sqrt 2 sigma_v / dt per axis) over |f_n|, and the kept biases' error,
        tied to them."""
        cfg, model = self.cfg, self.model
        P = covariance(self.n, (
            *nav_sigmas([fix['sigma_lat_rad'], fix['sigma_lon_rad'], fix['sigma_h_m']],
                        fix['sigma_v_mps'], 0.0, 0.0), *model.realign_sigmas))
        i = self._sensor_idx
        P[i, i] = sensor_P
        u = f_n / np.linalg.norm(f_n)
        dt = float(fix['t_s'] - prev['t_s'])
        sigma_a = np.sqrt(2) * float(fix['sigma_v_mps']) / dt
        P[EPS, EPS] = (cfg.realign_sigma_heading_rad ** 2 * np.outer(u, u)
                       + (sigma_a / np.linalg.norm(f_n)) ** 2 * (np.eye(3) - np.outer(u, u)))
        tie_tilt_to_biases(P, model, C_nb, f_n, dt)
        return P

    def _set_realigned_state(self, fix, C_nb, omega_nb_n, v_n, bias, dt_fix):
        """The INS at the re-aligned solution, carried from the fix's time dt_fix to now:
        the position along the fix's velocity (eq. (5) in geodetic coordinates), the
        attitude along the GPS turn rate omega_nb_n."""
        ins = self.ins
        lat, lon, h = float(fix['lat_rad']), float(fix['lon_rad']), float(fix['h_m'])
        omega_in = earth.omega_ie_n(lat) + earth.omega_en_n(lat, h, v_n)
        R_N, R_M = earth.radii(lat)
        lat_now = lat + v_n[0] * dt_fix / (R_M + h)
        lon_now = lon + v_n[1] * dt_fix / ((R_N + h) * np.cos(lat))
        C_nb = mat_from_quat(quat_from_rotvec(omega_nb_n * dt_fix)) @ C_nb
        ins.set_state(NavState(ins.t, lat_now, lon_now, h - v_n[2] * dt_fix, v_n,
                               quat_from_mat(C_nb), C_nb.T @ (omega_in + omega_nb_n), bias))

    def _carry(self, P, f_n, epochs):
        """P carried over `epochs` epochs by the model at the INS's state (a late
        re-alignment's, from its fixes' time to now)."""
        if epochs <= 0:
            return P
        F, G = self.model.error_model(self.ins, f_n, self.ins.C_nb)
        for _ in range(epochs):
            P = kalman.propagate(P, F, G, self.model.Q, self.cfg.epoch_s, self._bias_idx,
                                 np.zeros(self.imu.size))[0]
        return P

    def _feedback(self, x):
        """Closed loop (Fig. 2): remove the estimated errors from the INS and the scale
        factors; x resets to 0, and P takes the reset's Jacobian: the tilt error turns with
        the heading correction (nav.errormodel.turn_tilt)."""
        self.history.fed_back(x)
        self.ins.correct(x[:self.n_model])
        reset(self.P, self.scale, x, self.n_model, self._level_C_nb is None)


def specific_force_outputs(imu, f_b):
    """The outputs (m, k) an IMU at rest shows for the specific forces f_b (3, k) in b (the
    columns): an accelerometer array's n_j . f, the reference IMU's [0, f]. Linear in f_b:
    also the lumped biases that look like a specific-force error."""
    f_b = np.asarray(f_b, float)
    if isinstance(imu, GyroImu):
        return imu.measure(np.zeros_like(f_b.T), f_b.T).T
    return imu.measure(f_b.T, np.zeros_like(f_b.T), np.zeros_like(f_b.T)).T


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
    block mean's white noise's): tie_tilt_to_biases, about the parked specific force.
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
    tie_tilt_to_biases(P0, model, C_nb, parked_specific_force(lat, state.h), cfg.epoch_s)
    return state, P0


def tie_tilt_to_biases(P, model, C_nb, f_n, mean_s):
    """Add to P (in place) the attitude error that aligning a measured specific force, a mean
    over mean_s seconds, with the true one f_n (in n) makes of the bias errors db (b_hat - b)
    and of the outputs' white noise: C_nb the attitude the alignment made (levelling, a
    re-alignment's TRIAD), f_n the true specific force it is linearised about (parked, the
    gravity's reaction; in flight, the GPS one). With w = -C_nb f_b(db) the biases'
    specific-force error in n, the error about the axes across f_n is what cancels w there,
    eps = f_n x w / |f_n|^2 (level: eps_N = w_E / g, eps_E = -w_N / g); the mean's white
    noise, of two-sided PSD q per output, adds f_b(q / mean_s) in n the same way. Tied to the
    biases, the tilt is as uncertain as they are and the velocity cannot tell them apart (it
    sees w - eps x f_n); independent, the first velocity residuals would "learn" it from the
    noise."""
    m = model.imu.size
    f_n = np.asarray(f_n, float)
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
    # the products round their (a, b) and (b, a) apart: P stays symmetric to the bit
    P[EPS, EPS] = (P[EPS, EPS] + P[EPS, EPS].T) / 2
