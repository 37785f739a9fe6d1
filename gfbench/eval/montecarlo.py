"""`gfbench montecarlo PROFILE --runs N [--ins gf|gyro] [-o DIR]`: N seeds of one profile, as an
ensemble of one INS's runs (the GF-INS, or with --ins gyro the gyro reference INS).

The profile's JSBSim truth is flown once and handed to every worker (gfbench.offline.parallel:
this process, an embedded Dask cluster or --scheduler's); each worker simulates the sensors
of a seed, runs the filter and returns its score and error track (gfbench.eval.tracks). Over
the ensemble:
  ANEES(t)   mean over runs of each block's NEES at each nav sample, against the chi^2
             95 % bounds of a mean of n independent chi^2(dof): chi^2(n dof)/n; the NEES
             with each block's full 3 x 3 covariance (anees, nees_kind 'full'), and the
             diagonal one beside it (anees_diagonal)
  RMS(t)     per channel, the RMS over runs of the error beside the RMS of the filter's
             sigma (sqrt of the mean variance): a consistent filter has them equal
  divergence how many runs diverged (gfbench.eval.score's rules)
  PCRB       per channel beside the RMS, sqrt of the posterior Cramer-Rao bound of the
             flight over the same window and the efficiency RMS / sqrt(PCRB)
             (gfbench.eval.pcrb; --no-pcrb skips it)
The report (DIR/index.html with PNGs, DIR/montecarlo.json) is built with review's pieces.
See docs/scoring.md.
"""
import json
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from bench.profile import DEFAULT_PROFILE, GRADES, load_profile
from gfbench.cli.args import gyro_grade_argument, seed_argument
from gfbench.cli.errors import UsageError, guarded
from gfbench.eval import pcrb, plots
from gfbench.eval.report import Report
from gfbench.eval.score import NEES_BLOCKS, fmt, ins_label, jsonable, score, settle_time
from gfbench.eval.tracks import SIGMA_GROUPS, match, nav_track
from gfbench.offline.parallel import engine_arguments, run_all
from gfbench.offline.pipeline import DEFAULT_GYRO_GRADE
from gfbench.offline.runs import run_offline
from nav.config import MODES
from nav.states import INS_KINDS
from nav.stats import chi2_ppf

DEFAULT_INS = 'gf'

ANEES_BLOCKS = SIGMA_GROUPS
FIGURE_GROUPS = (('position', 'position error'), ('velocity', 'velocity error'),
                 ('attitude', 'attitude error eps'), ('omega', 'body-rate error'))


@dataclass(frozen=True)
class Job:
    profile: object
    seed: int
    grade: str | None
    mode: str | None
    settle_s: float | None
    ins: str = DEFAULT_INS
    gyro_grade: str = DEFAULT_GYRO_GRADE


@dataclass(frozen=True)
class Member:
    """One run of the ensemble: its score and error track, or why it failed."""
    seed: int
    doc: dict | None
    track: object | None        # tracks.Track
    settle_s: float | None
    error: str | None
    nees_full: np.ndarray | None = None     # (samples, blocks) of the track (full_block_nees)


def run_member(job):
    try:
        log = run_offline(job.profile, job.seed, job.grade, job.mode, (job.ins,),
                          job.gyro_grade)
        nav = nav_track(log)
        # the blocks' NEES made here, and the covariances left behind: what a worker sends
        return Member(job.seed, score(log, job.settle_s), replace(nav.track, cov=None),
                      settle_time(nav, job.settle_s)[0], None, full_block_nees(nav.track))
    except Exception as e:      # a failed run is counted and named, the ensemble goes on
        return Member(job.seed, None, None, None, f"{type(e).__name__}: {e}")


@dataclass(frozen=True)
class Ensemble:
    profile: object
    members: tuple              # Member per seed
    t_s: np.ndarray             # the time grid (the first good run's nav samples)
    error: np.ndarray           # (runs, T, channels), NaN where a run has no sample
    sigma: np.ndarray
    channels: tuple
    settle_s: float
    ins: str = DEFAULT_INS
    gyro_grade: str = DEFAULT_GYRO_GRADE
    nees_full: np.ndarray | None = None     # (runs, T, blocks): full_block_nees on the grid

    @property
    def good(self):
        return [m for m in self.members if m.track is not None]

    @property
    def nees_kind(self):
        """'full' where every run recorded its covariance blocks, else 'diagonal'."""
        return 'diagonal' if self.nees_full is None else 'full'

    def nees(self, block, kind):
        """(runs, T) NEES of a block: 'diagonal', or 'full' (its full 3 x 3 covariance)."""
        if kind == 'full':
            return self.nees_full[:, :, ANEES_BLOCKS.index(block)]
        cols = [i for i, c in enumerate(self.channels) if c.group == block]
        return np.sum((self.error[:, :, cols] / self.sigma[:, :, cols]) ** 2, axis=2)

    def anees(self, block, kind=None):
        """(ANEES (T,), its lower and upper chi^2 95 % bounds (T,)) over the finite runs, of
        the NEES of kind (default: the ensemble's nees_kind)."""
        x = self.nees(block, kind or self.nees_kind)
        finite = np.isfinite(x)
        n = finite.sum(0)
        mean = np.where(n > 0, np.where(finite, x, 0).sum(0) / np.maximum(n, 1), np.nan)
        dof = 3 * len(NEES_BLOCKS[block])
        bounds = {k: anees_bounds(k, dof) for k in np.unique(n[n > 0])}
        lo = np.array([bounds[k][0] if k else np.nan for k in n])
        hi = np.array([bounds[k][1] if k else np.nan for k in n])
        return mean, lo, hi

    def rms(self):
        """(RMS over runs of the error, RMS of the filter sigma), each (T, channels)."""
        return _rms_over_runs(self.error), _rms_over_runs(self.sigma)


def _rms_over_runs(x):
    """sqrt of the mean square over axis 0 of the finite values; NaN where there are none."""
    finite = np.isfinite(x)
    n = finite.sum(0)
    total = np.where(finite, x * x, 0.0).sum(0)
    return np.where(n > 0, np.sqrt(total / np.maximum(n, 1)), np.nan)


def anees_bounds(runs, dof):
    """95 % bounds of the mean of `runs` independent chi^2(dof): chi^2(runs dof) / runs."""
    return chi2_ppf(0.025, runs * dof) / runs, chi2_ppf(0.975, runs * dof) / runs


def run_ensemble(profile, seeds, grade=None, mode=None, settle_s=None, workers=None,
                 scheduler=None, ins=DEFAULT_INS, gyro_grade=DEFAULT_GYRO_GRADE):
    """The Ensemble of INS ins (the gyro INS: of gyro_grade gyros) over the seeds."""
    jobs = [Job(profile, s, grade, mode, settle_s, ins, gyro_grade) for s in seeds]
    # the truth flown once, on the cluster, and handed to every run (gfbench.offline.parallel)
    members = run_all(run_member, jobs, 'montecarlo', lambda j: f"seed {j.seed}", workers,
                      scheduler, flight=lambda j: j.profile)
    good = [m for m in members if m.track is not None]
    if not good:
        raise UsageError(f"montecarlo {profile.name}: every run failed, e.g. seed "
                         f"{members[0].seed}: {members[0].error}")
    grid = good[0].track.t_s
    rate = profile.imu.rate_hz
    shape = (len(good), len(grid), len(good[0].track.channels))
    error, sigma = np.full(shape, np.nan), np.full(shape, np.nan)
    for r, m in enumerate(good):
        i, found = match(grid, m.track.t_s, rate)
        error[r, found], sigma[r, found] = m.track.error[i[found]], m.track.sigma[i[found]]
    return Ensemble(profile, tuple(members), grid, error, sigma, good[0].track.channels,
                    max(m.settle_s for m in good), ins, gyro_grade,
                    full_nees_on_grid(good, grid, rate))


def full_block_nees(track):
    """(samples, blocks): each ANEES block's NEES with its full 3 x 3 covariance, per sample
    of a track (tracks.Track.nees_full); None for a track without covariances."""
    if track.cov is None:
        return None
    return np.stack([track.nees_full(block) for block in ANEES_BLOCKS], -1)


def full_nees_on_grid(good, grid, rate):
    """(runs, T, blocks) of the runs' full_block_nees on the time grid (NaN where a run has
    no sample); None unless every run has them."""
    if any(m.nees_full is None for m in good):
        return None
    out = np.full((len(good), len(grid), len(ANEES_BLOCKS)), np.nan)
    for r, m in enumerate(good):
        i, found = match(grid, m.track.t_s, rate)
        out[r, found] = m.nees_full[i[found]]
    return out


def summary(ens):
    """The ensemble's figures as a JSON-ready document; its INS (ins, gyro_grade) named
    when it is not the GF-INS."""
    settled = ens.t_s >= ens.settle_s
    err_rms, sig_rms = ens.rms()
    good = ens.good
    named = {} if ens.ins == DEFAULT_INS else \
        {'ins': ens.ins, 'gyro_grade': ens.gyro_grade if ens.ins == 'gyro' else None}
    doc = {'profile': ens.profile.name, **named, 'runs': len(ens.members),
           'completed': len(good),
           'failed': [{'seed': m.seed, 'error': m.error} for m in ens.members if m.error],
           'diverged': sum(bool(m.doc['diverged']) for m in good),
           'diverged_seeds': [m.seed for m in good if m.doc['diverged']],
           'settle_s': ens.settle_s, **anees_document(ens, settled), 'channels': {},
           'seeds': [{'seed': m.seed, 'rms_horizontal_m': m.doc['rms']['horizontal_m'],
                      'rms_heading_deg': m.doc['rms']['heading_deg'],
                      'nis_mean': m.doc['nis_mean'], 'nees_mean': m.doc['nees_mean'],
                      'within_1sigma_mean': m.doc['within_1sigma_mean'],
                      'diverged': m.doc['diverged']} for m in good]}
    for i, c in enumerate(ens.channels):
        if c.group in SIGMA_GROUPS:
            e = float(np.sqrt(np.nanmean(err_rms[settled, i] ** 2))) * c.scale
            s = float(np.sqrt(np.nanmean(sig_rms[settled, i] ** 2))) * c.scale
            doc['channels'][c.key] = {'rms_error': e, 'rms_sigma': s, 'ratio': e / s}
    return jsonable(doc)


def anees_document(ens, settled):
    """nees_kind, and per ANEES block over the settled samples (the mask settled) the ANEES'
    time mean and the fractions inside and above its bounds: anees of that kind, and
    anees_diagonal."""
    def figures(kind):
        out = {}
        for block in ANEES_BLOCKS:
            mean, lo, hi = ens.anees(block, kind)
            m, low, high = mean[settled], lo[settled], hi[settled]
            out[block] = {'dof': 3 * len(NEES_BLOCKS[block]), 'time_mean': float(np.nanmean(m)),
                          'inside_band95': float(np.mean((m >= low) & (m <= high))),
                          'above_band95': float(np.mean(~(m <= high)))}
        return out
    return {'nees_kind': ens.nees_kind, 'anees': figures(ens.nees_kind),
            'anees_diagonal': figures('diagonal')}


def _whose(doc):
    """', gyro INS (consumer)' for an ensemble of another INS than the GF-INS, else ''."""
    return f", {ins_label(doc)}" if 'ins' in doc else ''


def summary_lines(doc):
    lines = [f"{doc['profile']}{_whose(doc)}: {doc['completed']} of {doc['runs']} runs completed, "
             f"{doc['diverged']} diverged {doc['diverged_seeds'] or ''}".rstrip()]
    lines += [f"failed seed {f['seed']}: {f['error']}" for f in doc['failed']]
    return lines + anees_lines(doc)


def anees_lines(doc):
    """A line per ANEES block: its figures, and beside full-block ones the diagonal ones."""
    full = doc['nees_kind'] == 'full'
    lines = []
    for block, a in doc['anees'].items():
        d = doc['anees_diagonal'][block]
        lines.append(f"ANEES {block} ({a['dof']} dof, {'full 3x3' if full else 'diagonal'}): "
                     f"time mean {fmt(a['time_mean'])}, {fmt(a['inside_band95'], '.1%')} of "
                     f"settled samples inside the chi^2 95 % bounds, "
                     f"{fmt(a['above_band95'], '.1%')} above"
                     + (f"; diagonal: time mean {fmt(d['time_mean'])}, "
                        f"{fmt(d['inside_band95'], '.1%')} inside" if full else ''))
    return lines


# -- figures and report --------------------------------------------------------------------
def anees_figure(ens):
    kind = 'full 3x3 blocks' if ens.nees_kind == 'full' else 'diagonal'
    fig, axes = plots.grid(len(ANEES_BLOCKS), 1, f"ANEES over {len(ens.good)} runs ({kind} "
                           "NEES) with its chi^2 95 % bounds", row_height=2.3)
    for r, block in enumerate(ANEES_BLOCKS):
        ax = axes[r][0]
        mean, lo, hi = ens.anees(block)
        ax.semilogy(ens.t_s, mean, '-', lw=0.7, color=plots.RUN_COLORS[0], label='ANEES')
        if ens.nees_kind == 'full':
            ax.semilogy(ens.t_s, ens.anees(block, 'diagonal')[0], '-', lw=0.5,
                        color=plots.RUN_COLORS[1], alpha=0.6, label='diagonal')
        ax.fill_between(ens.t_s, lo, hi, color=plots.BAND_COLOR, alpha=0.25, lw=0,
                        label='95 % bounds')
        dof = 3 * len(NEES_BLOCKS[block])
        ax.axhline(dof, color=plots.BAND_COLOR, lw=0.8, label=f'{dof} (dof)')
        plots.fit_log_ylim(ax, [(ens.t_s, mean), (ens.t_s, lo), (ens.t_s, hi)], ens.settle_s)
        plots.decorate(ax, 'ANEES', block, 't (s)' if r == len(ANEES_BLOCKS) - 1 else None,
                       ens.settle_s)
    return fig


def rms_figure(ens, group, what):
    cols = [i for i, c in enumerate(ens.channels) if c.group == group]
    err_rms, sig_rms = ens.rms()
    fig, axes = plots.grid(len(cols), 1, f"{what}: RMS over {len(ens.good)} runs against the "
                           "RMS of the filter's 1σ", row_height=2.3)
    for r, i in enumerate(cols):
        c, ax = ens.channels[i], axes[r][0]
        ax.plot(ens.t_s, err_rms[:, i] * c.scale, '-', lw=0.7, color=plots.RUN_COLORS[0],
                label='RMS error')
        ax.plot(ens.t_s, sig_rms[:, i] * c.scale, '-', lw=0.8, color=plots.RUN_COLORS[1],
                label='RMS of the filter σ')
        plots.fit_ylim(ax, [(ens.t_s, err_rms[:, i] * c.scale),
                            (ens.t_s, sig_rms[:, i] * c.scale)], ens.settle_s)
        ax.set_ylim(bottom=0)
        plots.decorate(ax, f"{c.label} ({c.unit})", c.label,
                       't (s)' if r == len(cols) - 1 else None, ens.settle_s)
    return fig


def write_report(ens, doc, out_dir):
    report = Report(out_dir, f"gfbench montecarlo: {doc['profile']}{_whose(doc)}, "
                             f"{doc['runs']} runs")
    report.lines(summary_lines(doc))
    report.heading('channels (settled window): RMS error over runs and time vs RMS sigma')
    report.table(('channel', 'RMS error', 'RMS sigma', 'ratio'),
                 [(k, fmt(c['rms_error']), fmt(c['rms_sigma']), fmt(c['ratio'], '.2f'))
                  for k, c in doc['channels'].items()])
    pcrb.report_section(report, doc)
    report.heading('seeds')
    keys = ('seed', 'rms_horizontal_m', 'rms_heading_deg', 'nis_mean', 'nees_mean',
            'within_1sigma_mean', 'diverged')
    report.table(keys, [[fmt(s[k]) if isinstance(s[k], float) else s[k] for k in keys]
                        for s in doc['seeds']])
    report.heading('figures')
    report.figure(anees_figure(ens), 'anees', 'ANEES per nav sample, log scale fitted to the '
                  'settled window (the parked alignment before it has near-zero velocity and '
                  'rate errors); dotted line: start of the settled window (the latest of the '
                  'runs).')
    for group, what in FIGURE_GROUPS:
        report.figure(rms_figure(ens, group, what), f"rms-{group}",
                      'Blue: RMS of the error over the runs; orange: RMS of the filter sigma.')
    (Path(out_dir) / 'montecarlo.json').write_text(json.dumps(doc, indent=2), encoding='utf-8')
    return report.write()


# -- command line -------------------------------------------------------------------------
def add_arguments(p):
    p.add_argument('profile', nargs='?', default=DEFAULT_PROFILE,
                   help='bundled profile name or .toml path (default %(default)s)')
    p.add_argument('--runs', type=int, required=True, metavar='N', help='number of seeds')
    p.add_argument('--first-seed', type=seed_argument, default=1, metavar='S',
                   help='seeds S .. S+N-1 (default 1)')
    p.add_argument('--grade', choices=GRADES, help="sensor grade (default: the profile's)")
    p.add_argument('--filter', choices=MODES, dest='filter_mode',
                   help='filter mode (default: nav/defaults.toml)')
    p.add_argument('--ins', choices=INS_KINDS, default=DEFAULT_INS,
                   help='the INS of the ensemble: gf (the GF-INS, default) or gyro (the gyro '
                        'reference INS)')
    p.add_argument('--gyro-grade', type=gyro_grade_argument, metavar='G',
                   help=f"the gyro reference IMU's gyro grade (default {DEFAULT_GYRO_GRADE}); "
                        "with --ins gyro only")
    p.add_argument('--settle-s', type=float, metavar='S',
                   help='start of the settled window (default: see gfbench score)')
    p.add_argument('-o', '--out', type=Path, metavar='DIR',
                   help='report folder (default montecarlo-<profile>-<N>, with --ins gyro '
                        'montecarlo-<profile>-gyro-<N>)')
    engine_arguments(p)
    p.add_argument('--no-pcrb', action='store_true',
                   help='skip the posterior Cramer-Rao bound (one noise-free run more)')
    p.add_argument('--json', action='store_true', help='print the summary as JSON')


def run(args):
    def body():
        if args.runs < 1:
            raise UsageError(f"--runs {args.runs}: expected at least 1 run")
        if args.gyro_grade and args.ins != 'gyro':
            raise UsageError(f"--gyro-grade {args.gyro_grade}: only with --ins gyro")
        profile = load_profile(args.profile)
        t0 = time.perf_counter()
        ens = run_ensemble(profile, range(args.first_seed, args.first_seed + args.runs),
                           args.grade, args.filter_mode, args.settle_s, args.workers,
                           args.scheduler, args.ins, args.gyro_grade or DEFAULT_GYRO_GRADE)
        wall = time.perf_counter() - t0
        doc = summary(ens)
        doc['wall_s'] = wall
        if not args.no_pcrb:
            doc['pcrb'] = pcrb.for_ensemble(ens, args.grade, args.filter_mode)
        which = '' if args.ins == DEFAULT_INS else f"-{args.ins}"
        out = write_report(ens, doc, args.out or
                           Path(f"montecarlo-{profile.name}{which}-{args.runs}"))
        print(json.dumps(doc, indent=2) if args.json else
              '\n'.join(summary_lines(doc) + pcrb.lines(doc)
                        + [f"{wall:.1f} s for {args.runs} runs; report {out}"]))
        return 0
    return guarded('montecarlo', body)
