"""The filter's control: when it propagates, which measurement it fuses when, and its health.

Policy only, no estimation: nav.filter's engine asks these and does the algebra, for
either INS (the IMU and the INS model are passed in: `imu.specific_force`, `model.n`,
`model.rate_measurement`).
  EpochBlocks          cuts the IMU sample runs into epochs (cfg.epoch_s of samples each);
  Alignment            the parked alignment phase of a ground start and its motion check;
  parked_measurements  the (z, H, R) due at an epoch's end while aligning: zero velocity
                       and zero rate; parked_specific_force, the one its model is
                       linearised about;
  LateralAiding        fixed-wing mode's body-lateral velocity: its second-order terms, and
                       the rule refusing it beyond the attitude's linear range;
  AttitudeCheck        at each fix, whether the attitude is lost (beyond the linear range,
                       off the ground track, the lateral aiding gated out);
  GpsControl           the GPS fixes in arrival order, which are due at an epoch, which are
                       stale, the chi^2 gate and reject streaks, the re-alignment trigger,
                       and the record of every gated fix (INNOVATION_DTYPE);
  Health               the divergence rule: the first divergence is kept, (t, reason).
"""
import math
from collections import deque

import numpy as np

from . import earth, measurements, realign
from .config import whole_ratio
from .sensor_spec import G0
from .states import EPS, INNOVATION_DTYPE
from .stats import chi2_ppf

REALIGN_PAIR_S = 1.5                # the longest interval a re-alignment's fix pair spans
LOOP_AVERAGING = 4 / 3 * 2 ** 0.5   # 8 z / (1 + 4 z^2) at z = 1 / sqrt 2 (LateralAiding)


class AlignmentError(RuntimeError):
    """The declared parked alignment saw the aircraft move."""


class EpochBlocks:
    """The IMU samples, arriving in runs of any length, as the blocks of whole epochs."""

    def __init__(self, epoch_s, imu_rate_hz, n_sensors):
        dt = 1.0 / imu_rate_hz
        self.block_len = whole_ratio(epoch_s, dt)
        if self.block_len is None:
            raise ValueError(f"nav config epoch_s = {epoch_s:g} s must be a whole multiple "
                             f"of the IMU sample interval 1/{imu_rate_hz:g} Hz = {dt:g} s")
        self._buf = np.empty((self.block_len, n_sensors))     # an epoch's samples so far
        self._n_buf = 0

    def split(self, A):
        """Yield each block that consecutive samples A (k, m) complete; keep the rest."""
        A = np.ascontiguousarray(A, dtype=float)
        i = 0
        if self._n_buf:
            i = min(self.block_len - self._n_buf, len(A))
            self._buf[self._n_buf:self._n_buf + i] = A[:i]
            self._n_buf += i
            if self._n_buf < self.block_len:
                return
            self._n_buf = 0
            yield self._buf
        while len(A) - i >= self.block_len:
            yield A[i:i + self.block_len]
            i += self.block_len
        self._n_buf = len(A) - i
        self._buf[:self._n_buf] = A[i:]


class Alignment:
    """A ground start's parked phase: cfg.alignment_s from the start (none if not aligning)."""

    def __init__(self, cfg, imu, t0, align):
        self.cfg, self.imu = cfg, imu
        self.until = t0 + cfg.alignment_s if (align and cfg.alignment_s) else None
        self._f_ref = None          # the specific force of its first epoch

    def active(self, t):
        return self.until is not None and t < self.until - 1e-9

    def check_parked(self, A_mean, t):
        """While aligning, raise AlignmentError once the epoch's mean specific force (from
        its mean outputs A_mean) has moved from the first epoch's by more than the limit."""
        if not self.active(t):
            return
        f_b = self.imu.specific_force(A_mean)
        if self._f_ref is None:
            self._f_ref = f_b
        elif np.max(np.abs(f_b - self._f_ref)) > self.cfg.motion_threshold_mps2:
            raise AlignmentError(
                f"alignment aborted at t = {t:.2f} s: the accelerometers show motion "
                "(specific force changed by "
                f"{np.max(np.abs(f_b - self._f_ref)) * 1e3 / G0:.1f} mg, "
                f"limit {self.cfg.motion_threshold_mps2 * 1e3 / G0:.1f} mg); "
                "the aircraft must stay parked for the declared alignment_s")


def parked_specific_force(lat, h):
    """The true specific force in n of a parked vehicle (m/s^2): gravity's reaction, normal
    gravity at (lat, h) upwards. Parked, the error model is linearised about it (and the
    levelled attitude: nav.filter's AidedIns._error_model), not about the INS's estimate:
    C_nb f_b - C_nb_hat f_b_hat has the second-order part (C_nb_hat db) x eps beyond the
    first-order model about the estimate, which about the truth is in the first-order term
    itself; with the tilt tied to the biases (their split unobservable parked), the
    velocity updates took its change, as the vertical bias is learned, for information on
    the split."""
    return np.array([0.0, 0.0, -earth.gravity_down(lat, h)])


def parked_measurements(model, n, ins, C_nb):
    """The pseudo-measurements of an epoch's end while aligning, (z, H, R) each for n error
    states: zero velocity and zero rate (w.r.t. the Earth). From the INS ins and C_nb, the
    attitude the epoch was propagated with."""
    omega, H_omega, sigma = model.rate_measurement(ins)
    return [measurements.zero_velocity(ins.v_n, model.cfg.zupt_sigma_mps, n),
            measurements.zero_rate(omega, H_omega, C_nb, ins.lat, sigma, n)]


class LateralAiding:
    """Fixed-wing mode's body-lateral velocity ~ 0, and the rule for when it cannot be
    trusted (nav/defaults.toml, linear_range_deg).

    The sideslip is no white noise: first-order Gauss-Markov errors, that of the manoeuvres
    (lateral_velocity_sigma_mps, _correlation_s) and the trim's (lateral_velocity_trim_*),
    steady over a leg, sampled every epoch. A sideslip pushes the airframe sideways, so the
    manoeuvres' sigma grows with the lateral specific force the accelerometers measure:
    sqrt(sigma^2 + (k df_y)^2), k = lateral_velocity_side_force_s, df_y the body-y specific
    force about its mean over lateral_velocity_side_force_trim_s (a propeller's push without
    sideslip; 0: none). Without it a roll's adverse yaw passed for a heading error (heading
    error 1.5x its sigma in rolls, 0.8x on the legs between).
    What matters is their mean over the time the filter averages the aiding over: a heading
    the aiding holds against a rate random walk is, in steady state, a second-order loop of
    natural frequency w_n = sigma_rate / sigma_heading and damping 1 / sqrt(2), whose noise
    bandwidth w_n (1 + 4 z^2) / (8 z) makes its averaging time T = 1.89 sigma_heading /
    sigma_rate (from P: the GF-INS ~2 s, the gyro INS minutes). R is the white variance
    carrying that mean's information (nav.measurements.gm_white_sigma,
    lateral_velocity_sigma). Its model is linear in the velocity and attitude errors, so
      - its second-order part is taken about its mean, its variance added to R
        (de-weighted: counted when that variance exceeds the sideslip's own);
      - it is refused (counted) while the attitude's 1-sigma, the root of the trace of its
        covariance, is beyond the linear range, or when its innovation fails the chi^2
        gate of gps_gate_probability (1 dof)."""

    def __init__(self, cfg, rate_states):
        self.cfg, self.rate_states = cfg, rate_states
        self.linear_range = cfg.linear_range_rad
        # the sideslip's Gauss-Markov components: (sigma, tau) of the manoeuvres', the trim's
        self._sideslip = np.array([
            (cfg.lateral_velocity_sigma_mps, cfg.lateral_velocity_correlation_s),
            (cfg.lateral_velocity_trim_sigma_mps, cfg.lateral_velocity_trim_correlation_s)])
        self.gate_nis = chi2_ppf(cfg.gps_gate_probability, 1)
        self._trim_f_y = None                 # the lateral specific force's mean (m/s^2)
        self.used = self.deweighted = self.refused = 0
        self.gated_since_fix = None           # all epochs since the last fix gated out?

    def measurement(self, v_n, C_nb, f_y, P, n):
        """(z, H, R) of the aiding at the INS's v_n, C_nb and the epoch's mean body-y
        specific force f_y for the covariance P (n error states), or None when refused."""
        self._sideslip[0, 0] = self._manoeuvre_sigma(float(f_y))
        e = EPS.start
        if math.sqrt(P[e, e] + P[e + 1, e + 1] + P[e + 2, e + 2]) > self.linear_range:
            self.refused += 1
            return None
        z, H, R, deweighted = measurements.lateral_velocity_aiding(
            v_n, C_nb, P, n, self.rate_states.start, self._sideslip, self.cfg.epoch_s,
            LOOP_AVERAGING)
        self.deweighted += deweighted
        return z, H, R

    def _manoeuvre_sigma(self, f_y):
        """The manoeuvres' sideslip sigma at this epoch's body-y specific force f_y."""
        cfg = self.cfg
        tau = cfg.lateral_velocity_side_force_trim_s
        if tau > 0:
            trim = f_y if self._trim_f_y is None else self._trim_f_y
            self._trim_f_y = trim - (f_y - trim) * math.expm1(-cfg.epoch_s / tau)
            f_y -= self._trim_f_y
        return math.hypot(cfg.lateral_velocity_sigma_mps, cfg.lateral_velocity_side_force_s * f_y)

    def gated(self, taken):
        """Count whether the gate (gate_nis on its NIS) took the aiding's innovation."""
        self.gated_since_fix = (self.gated_since_fix is not False) and not taken
        if taken:
            self.used += 1
        else:
            self.refused += 1

    def gated_out(self):
        """Whether the gate refused the aiding at every epoch since the last fix (a body
        lateral velocity far beyond the sideslip's: the heading is wrong); starts over."""
        out, self.gated_since_fix = bool(self.gated_since_fix), None
        return out


class AttitudeCheck:
    """Whether the attitude is lost, checked at every GPS fix (a reason, or None): its own
    1-sigma beyond the linear range (nav/defaults.toml, linear_range_deg); or, for
    realign_after_rejections fixes in a row at speed, the body x axis further than
    max_track_angle_deg off the fix's velocity over ground (an airborne fixed wing flies
    forward: a reversed heading has it at ~180 deg, whatever the NIS says), or the
    lateral-velocity aiding refused by its gate at every epoch between fixes (a body
    lateral velocity no sideslip explains)."""

    def __init__(self, cfg, lateral):
        self.cfg, self.lateral = cfg, lateral
        self._off_streak = 0
        self.beyond_linear_range = False      # at the last fix checked

    def lost(self, C_nb, P, fix):
        cfg = self.cfg
        gated_out = self.lateral is not None and self.lateral.gated_out()
        sigma = np.sqrt(np.trace(P[EPS, EPS]))
        self.beyond_linear_range = sigma > cfg.linear_range_rad
        if self.beyond_linear_range:
            self._off_streak = 0
            return (f"attitude 1-sigma {np.degrees(sigma):.0f} deg beyond the linear range "
                    f"{np.degrees(cfg.linear_range_rad):g} deg")
        v_n = np.asarray(fix['v_n'], float)
        angle = realign.track_angle(C_nb, v_n)
        off = [f"body x axis {np.degrees(angle):.0f} deg off the ground track"
               if angle > cfg.max_track_angle_rad else None,
               "lateral-velocity aiding gated out" if gated_out else None]
        why = next((w for w in off if w), None)
        if why is None or np.hypot(*v_n[:2]) < cfg.realign_min_speed_mps:
            self._off_streak = 0
            return None
        self._off_streak += 1
        if self._off_streak < cfg.realign_after_rejections:
            return None
        self._off_streak = 0
        return f"{cfg.realign_after_rejections} GPS fixes in a row with the {why}"


class GpsControl:
    """Which GPS fixes are fused when, and what their gating decides."""

    def __init__(self, cfg, health):
        self.cfg, self.health = cfg, health
        self.gate_nis = chi2_ppf(cfg.gps_gate_probability, measurements.GPS_SIZE)
        self._queue = deque()
        self._reject_streak = 0
        self._recent_fixes = deque()          # the fixes gated in the last REALIGN_PAIR_S
        self.fix_interval_s = math.inf        # between the last two fixes gated
        self.rejected = 0
        self.stale_fixes = 0                  # measured before a re-alignment, come after it
        self.realignments = []                # (t, reason) of each re-alignment from GPS
        self.realign_refusals = []            # (t, why) of each one refused by its check
        self._realign_reason = None
        self._lost_fix = False                # the last gated fix found the attitude lost
        self.innovations = []                 # INNOVATION_DTYPE records, one per gated fix

    def add(self, fix):
        self._queue.append(fix)

    def due(self, t, history):
        """Yield the fixes available by t in arrival order; a fix measured before the
        history of epochs (nav.history) began at a re-alignment is stale: its INS state was
        replaced, there is no error to compare it with. Those are counted, not yielded."""
        while self._queue and self._queue[0]['t_avail_s'] <= t + 1e-9:
            fix = self._queue.popleft()
            if history.predates(fix['t_s']) and self.realignments:
                self.stale_fixes += 1
                continue
            yield fix

    def gate(self, fix, nis, attitude_lost=None, beyond_linear_range=False):
        """(accepted, prev): whether the chi^2 gate takes the fix with this NIS, and the
        previous fix when the filter is to re-align from the two (else None): after
        realign_after_rejections rejections in a row, or at once when attitude_lost says
        why the attitude is lost (AttitudeCheck); a fix taken for a re-alignment is not
        fused, nor one that finds the attitude beyond the linear range (its update would
        be the linear model's far outside its range; paper mode fuses it, as the paper's
        filter does). Re-aligning needs a pair of fixes at most REALIGN_PAIR_S apart, at
        speed: the fix and the oldest of those since (the GPS acceleration it takes has the
        noise sqrt(2) sigma_v over their interval: a 10 Hz receiver's consecutive fixes gave
        ~8 deg of tilt sigma, beyond the linear range)."""
        cfg = self.cfg
        recent = self._recent_fixes
        while recent and recent[0]['t_s'] < fix['t_s'] - REALIGN_PAIR_S - 1e-9:
            recent.popleft()
        prev = recent[0] if recent else None
        if recent:
            self.fix_interval_s = float(fix['t_s'] - recent[-1]['t_s'])
        recent.append(fix)
        refused = beyond_linear_range and cfg.mode != "paper"
        accepted = nis <= self.gate_nis and not refused
        if not accepted:
            self._reject_streak += 1
            attitude_lost = attitude_lost or (
                f"{self._reject_streak} GPS fixes in a row rejected"
                if self._reject_streak >= cfg.realign_after_rejections else None)
        # the paper's filter has no re-alignment: `paper` mode shows what it does alone
        if (cfg.mode != "paper" and attitude_lost is not None
                and prev is not None
                and np.hypot(*fix['v_n'][:2]) >= cfg.realign_min_speed_mps):
            self._realign_reason = attitude_lost
            accepted = False
        else:
            prev = None
        self._lost_fix = refused or prev is not None
        if accepted:
            self._reject_streak = 0
        else:
            self.rejected += 1
        return accepted, prev

    def realigned(self, t):
        """The filter re-aligned at t: the rejections and NIS so far were the old state's."""
        self._reject_streak = 0
        self.health.restart()
        self.realignments.append((t, f"{self._realign_reason}: attitude rebuilt from GPS"))

    def realign_refused(self, t, why):
        """A re-alignment at t was refused: its result failed nav.realign.check (why)."""
        self.realign_refusals.append((t, why))

    def record(self, t, fix, nu, S, nis, accepted):
        """Log the fix just gated (nu, S, nis of its innovation) and apply the divergence
        rule at t, unless the gate refused it for a lost attitude (beyond the linear range,
        or taken for a re-alignment): its NIS is the loss, which the re-alignment reports,
        not an inconsistency."""
        rec = np.zeros((), INNOVATION_DTYPE)
        rec['t_s'], rec['nu'], rec['S'] = fix['t_s'], nu, S
        rec['nis'], rec['accepted'] = nis, accepted
        self.innovations.append(rec)
        if not self._lost_fix:
            self.health.after_fix(t, nis, self._reject_streak)


class Health:
    """Divergence: too many fixes in a row rejected, the mean NIS of the last fixes far above
    its dof, or a non-finite state or covariance. Only the first one is kept."""

    def __init__(self, cfg):
        self.cfg = cfg
        self._recent_nis = deque(maxlen=cfg.divergence_window_fixes)
        self.diverged_at = None               # (t, reason)

    def after_fix(self, t, nis, reject_streak):
        self._recent_nis.append(nis)
        cfg, dof = self.cfg, measurements.GPS_SIZE
        if reject_streak >= cfg.divergence_rejections:
            self._diverge(t, f"{reject_streak} GPS fixes in a row rejected by the gate")
        elif (len(self._recent_nis) == cfg.divergence_window_fixes
              and np.mean(self._recent_nis) > cfg.divergence_nis_factor * dof):
            self._diverge(t, f"mean NIS {np.mean(self._recent_nis):.1f} over the last "
                             f"{cfg.divergence_window_fixes} fixes exceeds "
                             f"{cfg.divergence_nis_factor:g} x {dof}")

    def after_epoch(self, t, P, lat):
        if not np.isfinite(P).all() or not np.isfinite(lat):
            self._diverge(t, "non-finite state or covariance")

    def restart(self):
        """A new state (re-aligned): the NIS window starts over."""
        self._recent_nis.clear()

    def _diverge(self, t, reason):
        if self.diverged_at is None:
            self.diverged_at = (t, reason)
