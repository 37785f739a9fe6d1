"""The gyro-based reference INS: a 15-state INS/GPS EKF on a conventional IMU (nav.gyro_imu).

GyroModel is its model for nav.filter's engine (AidedIns), which runs it exactly as it runs
the GF-INS: the same epochs, control, history, GPS and pseudo-measurements, Kalman algebra,
feedback and re-alignment. What is its own:
  states     x = [dr, dv, eps, dbg, dba] (nav.states: DR, DV, EPS, DBG, DBA), the biases
             one per output of its sample row [gyros, accelerometers] (DB_ROW);
  mechanisation  nav.mechanisation.GyroStrapdown (two-sample coning, then the GF-INS's
             navigation update);
  F, G       nav.errormodel.gyro_system_matrix / gyro_noise_matrix;
  Q          each output's white noise (two-sided PSD = one-sided datasheet density^2 / 2,
             as the GF-INS's), the gyro biases' random walk 2 sigma^2 / tau (the driving
             noise of the datasheet's Gauss-Markov instability), the accelerometer biases'
             the GF-INS's bias_walk_psd: the two INSs differ by their gyros only;
  scale factors  lumped into the biases as the GF-INS's (the engine's covariance bump),
             the gyros' coherently over a change of rate (bias_bump);
  zero rate  parked, the mean compensated gyro rate of the epoch observes -dbg (R adds
             that mean's white noise, N^2 / (2 epoch_s));
  sideslip   the lateral-velocity aiding with R for a correlated error (its attitude is
             ~10x tighter than the GF-INS's: nav/defaults.toml, lateral_velocity_*);
  record     nav_dtype(6): the rate is the last sample's compensated rate, its 1-sigma from
             the gyro-bias variance and that sample's white noise N^2 rate / 2; the
             covariance record's rate block likewise P's gyro-bias block + N^2 rate / 2 I.
"""
import math

import numpy as np

from .errormodel import gyro_noise_matrix, gyro_system_matrix, noise_psd
from .filter import AidedIns
from .gyro_imu import GYRO, GyroImu
from .mechanisation import GyroStrapdown
from .states import DB, DB_ROW, DBA, DBG, DW, GYRO_INS_STATES, NAV, n_states

__all__ = ["GyroIns", "GyroModel"]


class GyroModel:
    """The gyro INS's parts for the engine (nav.filter's model contract); cfg.gyro is its
    gyro datasheet, cfg.sensor its accelerometers'."""

    def __init__(self, cfg, imu_rate_hz):
        if cfg.gyro is None:
            raise ValueError("the gyro INS needs a gyro grade: NavConfig.gyro is None")
        g, a = cfg.gyro, cfg.sensor
        self.cfg, self.imu = cfg, GyroImu()
        self.n = GYRO_INS_STATES
        self.BIAS = DB_ROW
        white = np.r_[np.full(3, g.noise_density ** 2 / 2), np.full(3, a.noise_density ** 2 / 2)]
        walk = np.r_[np.full(3, 2 * g.bias_instability_radps ** 2 / g.bias_correlation_s),
                     np.full(3, cfg.bias_walk_psd)]
        self.Q = noise_psd(white, walk)
        self._scale_factor = np.r_[np.full(3, g.scale_factor), np.full(3, a.scale_factor)]
        # the sideslip is no white noise: at 1 / epoch_s its samples are correlated over
        # lateral_velocity_correlation_s, the same information as white ones this much larger
        self.lateral_velocity_sigma_mps = cfg.lateral_velocity_sigma_mps * math.sqrt(
            2 * cfg.lateral_velocity_correlation_s / cfg.epoch_s)
        self.start_sigmas = ((DBG, cfg.initial_gyro_bias_sigma_radps),
                             (DBA, cfg.initial_bias_sigma))
        self.realign_sigmas = ()            # no states besides the biases (kept)
        self._H_omega = np.zeros((3, self.n))
        self._H_omega[:, DBG] = -np.eye(3)  # omega_hat = omega_tilde - bg_hat: domega = -dbg
        self._zero_rate_sigma = math.hypot(cfg.zero_rate_sigma_radps,
                                           g.noise_density / math.sqrt(2 * cfg.epoch_s))
        self._sample_rate_var = g.noise_density ** 2 * imu_rate_hz / 2
        # the covariance record's rate block (nav.output): the rate error -dbg + wg has the
        # gyro biases' block plus the sample's white noise, as record_variances' rate
        self.RECORD_RATE, self.record_rate_variance = DBG, self._sample_rate_var

    @staticmethod
    def strapdown(state):
        return GyroStrapdown(state)

    @staticmethod
    def error_model(ins, f_n, C_nb):
        """(F, G) after the INS ins propagated a block: its mean f_n, its attitude C_nb."""
        return gyro_system_matrix(ins.lat, ins.h, ins.v_n, C_nb, f_n), gyro_noise_matrix(C_nb)

    def bias_bump(self, A, A_prev, b):
        """The variance the lumped biases gain between epochs of mean outputs A_prev and A
        (b: the bias estimates). Accelerometers: the GF-INS's (sf dA)^2. Gyros: sf omega's
        variance, sf^2 omega^2, follows the compensated rate omega = A - b, so the increments
        sf^2 |omega^2 - omega_prev^2| add up over a turn's entry (0 -> w) to its change,
        (sf w)^2, and over its exit to the change back; (sf d omega)^2 per epoch summed to a
        tenth of that over a 1 s roll-in, and the heading came out overconfident."""
        var = (self._scale_factor * (A - A_prev)) ** 2
        w, w_prev = A[GYRO] - b[GYRO], A_prev[GYRO] - b[GYRO]
        var[GYRO] = self._scale_factor[GYRO] ** 2 * np.abs(w * w - w_prev * w_prev)
        return var

    def rate_measurement(self, ins):
        """(omega_hat, H_omega, sigma) for the parked zero-rate measurement: the epoch's
        mean compensated rate, a gyro-bias observation."""
        return ins.omega_mean, self._H_omega, self._zero_rate_sigma

    def record_variances(self, P):
        """The variances of a nav_dtype(6) record's 1-sigma fields (its layout is the
        GF-INS's error state's: DW the rate, DB the biases)."""
        d = np.diag(P)
        var = np.empty(n_states(self.imu.size))
        var[NAV] = d[NAV]
        var[DW] = d[DBG] + self._sample_rate_var
        var[DB] = d[DB_ROW]
        return var


class GyroIns(AidedIns):
    """The gyro INS: the engine on GyroModel(cfg, imu_rate_hz)."""

    def __init__(self, cfg, state0, P0, imu_rate_hz, align=True):
        super().__init__(GyroModel(cfg, imu_rate_hz), state0, P0, imu_rate_hz, align)
