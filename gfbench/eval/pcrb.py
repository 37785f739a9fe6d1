"""The posterior Cramer-Rao bound (PCRB) of a flight, and how close an ensemble comes to it.

For x_(k+1) = f(x_k) + w_k, z_k = h(x_k) + v_k with Gaussian w, v of covariances Q, R, the
information J of any estimator of x_k follows J_(k+1) = (Q + F J_k^-1 F^T)^-1 + H^T R^-1 H,
F and H the Jacobians at the *true* state (Tichavsky, Muravchik & Nehorai 1998; Stone
Soup's PCRB metric runs the same recursion along a ground truth). J^-1 is the Kalman
covariance recursion with the Jacobians taken at the truth. The filter's covariance depends
on the state only through the point it linearises about (F, G, H from its solution) and on
the measurements' times and R (the lateral aiding's through the measured side force, the
truth's on noise-free outputs), never on their values; so the filter's own recursion, run
with its solution on the truth, is the bound, for whatever model the filter has (no hook in
it). truth_fed() runs the engine of a run (nav.filter via gfbench.offline.pipeline, with the
run's configuration: Q, R, gates, epochs, pseudo-measurements) on the noise-free
realisation of the run's own sensor models (NoiseFree): the flight's ideal IMU outputs, GPS
fixes equal to the truth (the receiver's times, latency, stated sigmas and MAVLink
resolution), a start handed over at the truth (the ground start levels and takes the
runway heading as always). Its 1-sigma in the scorer's channels (gfbench.eval.tracks) is
sqrt(PCRB); its error is how far its linearisation point is from the truth.

What moves that solution off the truth: the fixed-wing lateral-velocity pseudo-measurement
"measures" 0 where the flight has its true sideslip (its R is that sideslip's variance), so
the heading follows the sideslip angle: on the default profile ~1 deg in the take-off's
seconds, 0.3 deg RMS over the settled window, 0.6 of the bound's own sigma (the f16's
rolls: 1.6 deg, 1.5 sigma). The bound moves with the linearisation point only through F
and H, whose attitude dependence is a rotation: an offset of d rad changes them by ~d of
themselves, and the bound at most by the same order. Measured against the same recursion
pinned to the truth every epoch, the window RMS of sqrt(PCRB) agrees to 4e-4 on every
bundled profile but the outage one (below); the gyro INS's to 1.6 %. A short flight's check
is in tests/gfbench/eval/test_pcrb.py. refusal() refuses a bound, saying why, from a
truth-fed run that gated a fix or re-aligned (the bound has no gate, and a re-alignment
restarts P: c172x-gps-outage-turns, whose GF-INS leaves the linear range in its outage in
S-turns even on noise-free data), diverged, or whose attitude left the truth by more than
MAX_OFFSET_RAD (RMS over the window).

The flight does not depend on the seed (gfbench.offline.pipeline flies it once per
profile), so one bound serves every seed of an ensemble. Efficiency = RMS error over the
seeds / sqrt(mean PCRB), both over the settled window: >= 1 for a filter whose model (Q, R)
is the truth's; below 1 the model's noises are larger than the flight's, its sigma
pessimistic. See docs/scoring.md.
"""
import math
import time
from dataclasses import dataclass

import numpy as np

from bench.initial import air_start, gyro_air_start
from bench.sensors import GpsModel, GpsReceiver, GyroImuModel, ImuModel, accel_spec, imu_array
from gfbench.eval.score import fmt, jsonable, settle_time
from gfbench.eval.tracks import SIGMA_GROUPS, ScoreError, match, nav_track
from gfbench.offline.pipeline import (
    DEFAULT_GYRO_GRADE,
    ReferenceRun,
    SensorRun,
    gyro_config,
    nav_config,
    navigate,
    navigate_reference,
    truth_of,
)
from gfbench.offline.runs import runlog_from_offline
from nav.states import GroundStart

# the attitude offset of the linearisation point (RMS over the window of |eps|) a bound is
# refused beyond: F and H rotate with the attitude, so they are off by ~this fraction of
# themselves there (5 deg: 9 %), and the bound by that order at most (measured: the f16's
# 1.6 deg moves it by 4e-4)
MAX_OFFSET_RAD = math.radians(5.0)
# the nav summary's counts of fixes the truth-fed run did not fuse as the recursion would
GATED = ('rejected', 'realignments', 'stale_fixes', 'lateral_refused')


class NoiseFree:
    """A numpy Generator stand-in whose every normal draw is its mean: the bench's sensor
    and start models drawing from it make the noise-free realisation of a run, by the
    same code as a seed's."""

    @staticmethod
    def normal(loc=0.0, scale=1.0, size=None):
        shape = np.broadcast(np.asarray(loc), np.asarray(scale)).shape if size is None else size
        return np.broadcast_to(np.asarray(loc, float), shape).copy()


@dataclass(frozen=True)
class Bound:
    """sqrt(PCRB) of a flight and the truth-fed run that gave it."""
    track: object               # tracks.Track: sigma = sqrt(PCRB), error = the offset from truth
    settle_s: float
    summary: dict               # the truth-fed filter's nav summary
    refused: str | None         # why its covariance is not the bound, else None


def truth_fed(profile, grade=None, mode=None, ins='gf', gyro_grade=DEFAULT_GYRO_GRADE):
    """(SensorRun, NavResult, cfg) of INS ins flying profile's flight on the noise-free
    realisation of its sensors and GPS (module docstring), with the configuration a run of
    this grade and mode has."""
    cfg = nav_config(profile, grade, mode)
    grade = grade or profile.imu.grade
    truth, rate, exact = truth_of(profile), profile.imu.rate_hz, NoiseFree()
    array = imu_array(profile.imu)
    model = ImuModel(array, accel_spec(profile.imu, grade), rate, len(truth), exact)
    imu, ideal = model.outputs(truth)
    lumped = model.lumped_bias(ideal)       # zero: no errors drawn
    gps = GpsModel(profile.gps, GpsReceiver(), exact, rate, len(truth)).fixes(truth)
    if profile.initial.on_ground:
        start = GroundStart(profile.initial.heading_rad)
    else:
        if not len(gps):
            raise ValueError(f"{profile.path}: an air start needs a GPS fix to start from, "
                             "and the whole flight has none (outages?)")
        k = int(np.searchsorted(truth['t_s'], gps[0]['t_s']))
        start = air_start(cfg, array, truth[k], lumped[k], gps[0], exact)
    run = SensorRun(profile, None, grade, array, truth, imu, gps, lumped, start, GpsReceiver())
    if ins != 'gyro':
        return run, navigate(run, cfg, ins), cfg
    ref_cfg = gyro_config(cfg, profile.imu, gyro_grade)
    ref_model = GyroImuModel(ref_cfg.gyro, ref_cfg.sensor, rate, len(truth), exact)
    rows, ideal_rows = ref_model.outputs(truth)
    ref_lumped = ref_model.lumped_bias(ideal_rows)
    ref_start = (start if isinstance(start, GroundStart) else
                 gyro_air_start(ref_cfg, start, ref_lumped[k], exact))
    ref = ReferenceRun(gyro_grade, grade, ref_cfg, rows, ref_lumped, ref_start)
    return run, navigate_reference(run, ref), cfg


def pcrb(profile, grade=None, mode=None, ins='gf', gyro_grade=DEFAULT_GYRO_GRADE,
         settle_s=None):
    """The Bound of INS ins on profile's flight (truth_fed), its window from settle_s
    (default: the scorer's settle rule on this flight)."""
    run, res, cfg = truth_fed(profile, grade, mode, ins, gyro_grade)
    try:
        nav = nav_track(runlog_from_offline(run, res, cfg.mode, ins, gyro_grade))
    except ScoreError as e:
        return Bound(None, math.nan, res.summary, f"the truth-fed run has no solution: {e}")
    settle = settle_time(nav, settle_s)[0]
    return Bound(nav.track, settle, res.summary, refusal(nav.track, settle, res.summary))


def refusal(track, settle_s, summary):
    """Why a truth-fed run's covariance is not the bound (module docstring), or None."""
    gated = {k: summary.get(k) for k in GATED if summary.get(k)}
    if gated:
        return ("the truth-fed run did not fuse every measurement as the recursion does: "
                + ', '.join(f"{k} {v}" for k, v in gated.items()))
    if summary.get('diverged'):
        return (f"the truth-fed run diverged at {summary.get('diverged_at_s')} s: "
                f"{summary.get('divergence_reason')}")
    if not (track.t_s >= settle_s).any():
        return f"the truth-fed run has no sample in the window (t >= {settle_s:g} s)"
    offset = attitude_offset_rms(track, settle_s)
    if offset > MAX_OFFSET_RAD:
        return (f"the truth-fed attitude is {math.degrees(offset):.2f} deg RMS off the truth "
                f"over the window (limit {math.degrees(MAX_OFFSET_RAD):g} deg): not "
                "linearised about the truth")
    return None


def attitude_offset_rms(track, settle_s):
    """RMS over the window (t >= settle_s) of the truth-fed attitude error's size (rad)."""
    w = track.t_s >= settle_s
    eps = track.error[w][:, track.columns('attitude')]
    return float(np.sqrt(np.mean(np.sum(eps ** 2, axis=1)))) if w.any() else math.nan


def on_grid(bound, t_s, rate_hz):
    """The bound's variance (T, channels) at times t_s (NaN where it has no sample)."""
    i, found = match(t_s, bound.track.t_s, rate_hz)
    var = np.full((len(t_s), len(bound.track.channels)), np.nan)
    var[found] = bound.track.sigma[i[found]] ** 2
    return var


def for_ensemble(ens, grade=None, mode=None):
    """The 'pcrb' document of a montecarlo Ensemble flown with grade and mode (ensemble_summary
    of its INS's bound on its flight and window), with the bound's wall time."""
    t0 = time.perf_counter()
    bound = pcrb(ens.profile, grade, mode, ens.ins, ens.gyro_grade, ens.settle_s)
    return {**ensemble_summary(ens, bound), 'wall_s': time.perf_counter() - t0}


def ensemble_summary(ens, bound):
    """Per channel of SIGMA_GROUPS over the ensemble's settled window: the RMS error over
    the seeds, sqrt(mean PCRB) over the same samples and the efficiency, their ratio; with
    the truth-fed run's offset from the truth (RMS over the window, in sigmas of the bound)
    and counts; or, without channels, why the bound is refused."""
    doc = {'refused': bound.refused,
           'truth_fed': {k: bound.summary.get(k) for k in ('fixes', *GATED, 'diverged')},
           'attitude_offset_deg': None if bound.track is None else
           math.degrees(attitude_offset_rms(bound.track, ens.settle_s)), 'channels': {}}
    if bound.refused:
        return jsonable(doc)
    settled = ens.t_s >= ens.settle_s
    err_rms = ens.rms()[0][settled]
    var = on_grid(bound, ens.t_s, ens.profile.imu.rate_hz)[settled]
    offset = bound.track.where(bound.track.t_s >= ens.settle_s)
    for i, c in enumerate(ens.channels):
        if c.group not in SIGMA_GROUPS:
            continue
        both = np.isfinite(err_rms[:, i]) & np.isfinite(var[:, i])
        e = float(np.sqrt(np.mean(err_rms[both, i] ** 2))) * c.scale
        s = float(np.sqrt(np.mean(var[both, i]))) * c.scale
        k = bound.track.index(c.key)
        rel = offset.error[:, k] / offset.sigma[:, k]
        doc['channels'][c.key] = {'rms_error': e, 'sqrt_pcrb': s, 'efficiency': e / s,
                                  'offset_sigmas': float(np.sqrt(np.mean(rel ** 2)))}
    return jsonable(doc)


def _rows(doc):
    return [(k, fmt(c['rms_error']), fmt(c['sqrt_pcrb']), fmt(c['efficiency'], '.2f'),
             fmt(c['offset_sigmas'], '.2f')) for k, c in doc['channels'].items()]


HEADER = ('channel', 'RMS error', 'sqrt PCRB', 'efficiency', 'truth-fed offset (sigma)')


def _head(doc):
    if doc['refused']:
        return f"PCRB: refused: {doc['refused']}"
    return ("PCRB (the covariance recursion linearised about the truth, the filter's Q and R; "
            f"truth-fed attitude {fmt(doc['attitude_offset_deg'])} deg RMS off the truth)")


def lines(mc_doc):
    """The text lines of a montecarlo document's 'pcrb' (none without one)."""
    doc = mc_doc.get('pcrb')
    if doc is None:
        return []
    if doc['refused']:
        return [_head(doc)]
    table = (HEADER[:4], *(r[:4] for r in _rows(doc)))
    widths = [max(len(r[i]) for r in table) for i in range(4)]
    return [_head(doc)] + ['  '.join(r[i].rjust(w) if i else r[i].ljust(w)
                                     for i, w in enumerate(widths)) for r in table]


def report_section(report, mc_doc):
    """The 'pcrb' of a montecarlo document in its HTML report (nothing without one)."""
    doc = mc_doc.get('pcrb')
    if doc is None:
        return
    report.heading('posterior Cramer-Rao bound (settled window): RMS error over runs vs '
                   'sqrt(PCRB)')
    report.paragraph(_head(doc), bad=bool(doc['refused']))
    if not doc['refused']:
        report.table(HEADER, _rows(doc))
