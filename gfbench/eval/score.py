"""`gfbench score LOG.mcap [--json] [--settle-s S]`: how good and how honest a run's nav was.

score(log) turns a RunLog (gfbench.log.runlog.read_run, or gfbench.offline.runs for runs
that never touched the bus) into one JSON-ready document; `gfbench fly --json`, regress,
review and montecarlo all use it. Errors come from gfbench.eval.tracks (estimated minus
true, SI), converted to report units (deg for _deg keys) on the way out.
  accuracy     per channel RMS, max |e| and 95th percentile of |e|, for the whole run and
               for the settled window (t >= settle_s), the same for the GPS fixes alone
  consistency  fraction of samples within +-1/2/3 sigma per channel with a filter sigma;
               NEES per block (position, velocity, attitude eps, omega; and the 9-state
               position+velocity+attitude) against chi^2 95 % per sample: with each block's
               full 3 x 3 covariance where the log has it (nees, nees_kind 'full'; the
               combined one the sum of its three blocks', cross-block covariances not being
               recorded), the diagonal one beside it (nees_diagonal; nees too, kind
               'diagonal', for a log without covariances); NIS per GPS fix against
               chi^2(6) 95 %, and its mean against chi^2(6 n)/n
  divergence   the filter's own flag and rule (nav_summary) and this module's: position or
               attitude diagonal NEES above its chi^2 99.9 % point in most of the samples of
               DIVERGENCE_S
The top-level keys (rms, gps_rms, within_1sigma, nis_mean, nees_mean) are over the settled
window: from the take-off of a ground start, or SETTLE_AIR_START_S after an air start's
first nav state. The document's keys: docs/scoring.md.
"""
import json
import math

import numpy as np

from gfbench.cli.errors import guarded
from gfbench.eval import outages
from gfbench.eval.tracks import gps_track, nav_track
from gfbench.log.runlog import read_run
from nav.config import load_config
from nav.stats import chi2_ppf

SETTLE_AIR_START_S = 60.0
SIGMA_LEVELS = (1, 2, 3)
NEES_BLOCKS = {'position': ('position',), 'velocity': ('velocity',),
               'attitude': ('attitude',), 'omega': ('omega',),
               'combined': ('position', 'velocity', 'attitude')}
NEES_SUMMARY = 'combined'
DIVERGENCE_P = 0.999
DIVERGENCE_S = 30.0
DIVERGENCE_FRACTION = 0.5
DIVERGENCE_BLOCKS = ('position', 'attitude')
# magnitudes reported beside the channels: key -> the channels it is the norm of
DERIVED = {'horizontal_m': ('north_m', 'east_m'), 'velocity_mps': ('vn_mps', 've_mps', 'vd_mps')}


def score(log, settle_s=None, ins=None):
    """The score document of a RunLog (see the module docstring and the README): its main
    INS's (or ins's: LogError naming the log's INSs if it has none such), with by_ins, the
    document of each INS of the log."""
    by_ins = {name: score_ins(log.for_ins(name), settle_s) for name in log.ins}
    main = log.for_ins(ins or log.ins[0]).ins[0]
    return {**by_ins[main], 'by_ins': by_ins}


def score_ins(log, settle_s=None):
    """The score document of a RunLog's main INS."""
    nav = nav_track(log)
    track = nav.track
    settle, settle_rule = settle_time(nav, settle_s)
    gps = gps_track(log)
    settled, gps_settled = track.where(track.t_s >= settle), gps.where(gps.t_s >= settle)
    problems = list(log.problems)
    if nav.unmatched:
        problems.append(f"{nav.unmatched} of {len(log.states)} nav states have no truth record "
                        "and are not scored")
    if len(settled.t_s) == 0:
        problems.append(f"the settled window (t >= {settle:g} s) holds no scored sample")
    accuracy = {'whole': {'nav': _accuracy(track), 'gps': _accuracy(gps)},
                'settled': {'nav': _accuracy(settled), 'gps': _accuracy(gps_settled)}}
    within = {f'within_{k}sigma': _within(settled, k) for k in SIGMA_LEVELS}
    nees_diagonal = {name: _nees(settled, groups) for name, groups in NEES_BLOCKS.items()}
    nees, nees_kind, nees_basis = nees_full(settled, nees_diagonal)
    nis = _nis(log.innovations, settle)
    divergence = {'filter': _filter_divergence(log.nav_summary, log.messages.get('nav')),
                  'nees': _nees_divergence(track)}
    meta = log.meta
    doc = {
        'profile': meta.get('profile_name'), 'seed': meta.get('seed'),
        'ins': log.ins[0], 'grade': meta.get('grade'),
        'gyro_grade': meta.get('gyro_grade') if log.ins[0] == 'gyro' else None,
        'filter': meta.get('filter'),
        'run_id': meta.get('run_id'), 'source': meta.get('source', 'mcap'), 'path': log.path,
        'duration_s': float(np.ptp(log.truth['t_s'])),
        'settle_s': settle, 'settle_rule': settle_rule,
        'samples': {'nav_states': len(log.states), 'scored': len(track.t_s),
                    'settled': len(settled.t_s), 'gps_fixes': len(log.gps),
                    'gps_scored': len(gps.t_s), 'imu': log.imu_count},
        'rms': _pick(accuracy['settled']['nav'], 'rms'),
        'gps_rms': _pick(accuracy['settled']['gps'], 'rms'),
        'within_1sigma': within['within_1sigma'],
        'within_1sigma_mean': _mean(within['within_1sigma'].values()),
        'nis_mean': nis['mean'],
        'nees_mean': nees[NEES_SUMMARY]['mean'], 'nees_dof': nees[NEES_SUMMARY]['dof'],
        'nees_kind': nees_kind, 'nees_basis': nees_basis,
        'diverged': bool(divergence['filter']['diverged'] or divergence['nees']['diverged']),
        'messages': {k: int(log.messages.get(k, 0)) for k in
                     ('published', 'received', 'lost', 'malformed')},
        'truncated': bool(log.truncated), 'problems': problems,
        'accuracy': accuracy,
        'consistency': {**within, 'expected_gaussian': {f'within_{k}sigma': math.erf(k / 2 ** .5)
                                                        for k in SIGMA_LEVELS},
                        'gps_within_1sigma': _within(gps_settled, 1)},
        'nees': nees, 'nees_diagonal': nees_diagonal, 'nis': nis, 'divergence': divergence,
        'outages': outages.score_outages(log, track),
    }
    return jsonable(doc)


def settle_time(nav, settle_s=None):
    """(start of the settled window in s, the rule that gave it)."""
    if settle_s is not None:
        return float(settle_s), 'given (--settle-s)'
    return settle_window(nav.track.t_s, nav.on_ground)


def settle_window(t, on_ground):
    """(start of the settled window, its rule) of a flight sampled at times t (s), the
    aircraft on the ground where on_ground: from take-off, or SETTLE_AIR_START_S after an
    air start's first sample."""
    if on_ground[0]:
        off = np.flatnonzero(~on_ground)
        if len(off):
            return float(t[off[0]]), 'take-off: the first sample with the wheels off the ground'
        return math.inf, 'the aircraft never left the ground: nothing is settled'
    return float(t[0]) + SETTLE_AIR_START_S, \
        f'air start: {SETTLE_AIR_START_S:g} s after the first nav state'


def _spread(e):
    """RMS, max |e| and 95th percentile of |e| (NaN for no samples; NaN errors propagate)."""
    if len(e) == 0:
        return {'rms': math.nan, 'max': math.nan, 'p95': math.nan}
    a = np.abs(e)
    return {'rms': float(np.sqrt(np.mean(a * a))), 'max': float(np.max(a)),
            'p95': float(np.percentile(a, 95))}


def _accuracy(track):
    """{channel key: {rms, max, p95}} in report units, with the DERIVED magnitudes."""
    out = {}
    for i, c in enumerate(track.channels):
        out[c.key] = _spread(track.error[:, i] * c.scale)
        for key, parts in DERIVED.items():
            if c.key == parts[-1]:      # a magnitude follows its components
                cols = [track.index(p) for p in parts]
                out[key] = _spread(np.sqrt(np.sum(track.error[:, cols] ** 2, axis=1)))
    return out


def _pick(stats, what):
    return {key: s[what] for key, s in stats.items()}


def _within(track, k):
    """{channel: fraction of samples with |e| < k sigma}; a NaN error counts as outside."""
    out = {}
    for i, c in enumerate(track.channels):
        if c.group != 'euler':
            inside = np.abs(track.error[:, i]) < k * track.sigma[:, i]
            out[c.key] = float(inside.mean()) if len(inside) else math.nan
    return out


def _mean(values):
    values = list(values)
    return float(np.mean(values)) if values else math.nan


def _nees(track, groups):
    """The diagonal NEES figures of the groups' channels."""
    return _nees_figures(track.nees(groups), 3 * len(groups))


FULL_BASIS = ("each block's full 3 x 3 covariance (the log's nav/covariance); combined: the "
              "sum of the position, velocity and attitude blocks' (cross-block covariances "
              "are not recorded: its mean is 9 for a consistent filter, its spread not "
              "chi^2(9)'s)")
DIAGONAL_BASIS = ("the log has no nav/covariance records (older than them, or a board that "
                  "sends none): diagonal NEES only, blind to the correlations within a block")


def nees_full(track, diagonal):
    """(NEES figures per NEES_BLOCKS block, their kind, its basis): with each block's full
    3 x 3 covariance where the track has it, else the diagonal figures given."""
    if track.cov is None:
        return diagonal, 'diagonal', DIAGONAL_BASIS
    return ({name: _nees_figures(sum(track.nees_full(g) for g in groups), 3 * len(groups))
             for name, groups in NEES_BLOCKS.items()}, 'full', FULL_BASIS)


def _nees_figures(x, dof):
    """Mean of the per-sample NEES x (dof) and the fraction inside its chi^2 95 % band (a
    NaN counts as outside)."""
    lo, hi = chi2_ppf(0.025, dof), chi2_ppf(0.975, dof)
    return {'dof': dof, 'mean': float(np.mean(x)) if len(x) else math.nan,
            'band95': [lo, hi],
            'inside_band95': float(((x >= lo) & (x <= hi)).mean()) if len(x) else math.nan}


def _nis(inn, settle):
    """NIS per fix against chi^2(6): all fixes and the settled ones."""
    nis, t = inn['nis'], inn['t_s']
    sel = t >= settle
    n = int(sel.sum())
    lo, hi = chi2_ppf(0.025, 6), chi2_ppf(0.975, 6)
    inside = (nis >= lo) & (nis <= hi)
    return {'fixes': len(nis), 'fixes_settled': n,
            'mean': float(nis[sel].mean()) if n else math.nan,
            'mean_all': float(nis.mean()) if len(nis) else math.nan,
            'band95_per_fix': [lo, hi],
            'inside_band95': float(inside[sel].mean()) if n else math.nan,
            # fixes are independent for a consistent filter: the mean of n is chi^2(6 n) / n
            'mean_band95': [chi2_ppf(0.025, 6 * n) / n, chi2_ppf(0.975, 6 * n) / n] if n else None,
            'rejected': int((~inn['accepted']).sum()),
            'rejected_settled': int((~inn['accepted'][sel]).sum())}


def _filter_divergence(summary, nav_bus):
    cfg = load_config()
    rule = (f"the filter's own: mean NIS over {cfg.divergence_window_fixes} fixes above "
            f"{cfg.divergence_nis_factor:g} x 6, or {cfg.divergence_rejections} fixes in a row "
            f"rejected by its chi^2 gate (p = {cfg.gps_gate_probability:g}), or a non-finite "
            "state (nav/defaults.toml)")
    if summary is None:
        # a board in the nav role (gfbench.mavbridge) ends the run, but no MAVLink message
        # carries a filter summary
        why = ("the nav's end document has no filter summary (a board in the nav role)"
               if nav_bus else "the log has no nav end document")
        return {'diverged': None, 'at_s': None, 'rule': rule, 'reason': f'unknown: {why}'}
    return {'diverged': bool(summary.get('diverged')), 'at_s': summary.get('diverged_at_s'),
            'reason': summary.get('divergence_reason'), 'rule': rule}


def _nees_divergence(track):
    """The first time a block's NEES has been above its bound in more than
    DIVERGENCE_FRACTION of the samples of the last DIVERGENCE_S (a majority, not every
    sample: an inconsistent filter's NEES still dips below now and then)."""
    bound = chi2_ppf(DIVERGENCE_P, 3)
    rule = (f"the scorer's: {' or '.join(DIVERGENCE_BLOCKS)} NEES (3 dof, diagonal) above its "
            f"chi^2 {100 * DIVERGENCE_P:g} % point ({bound:.2f}) in more than "
            f"{DIVERGENCE_FRACTION:.0%} of the samples of {DIVERGENCE_S:g} s (a non-finite "
            "state counts as above)")
    t = track.t_s
    start = np.searchsorted(t, t - DIVERGENCE_S, side='right')     # window (t - S, t]
    full = t - t[0] >= DIVERGENCE_S
    found = []
    for block in DIVERGENCE_BLOCKS:
        over = np.r_[0, np.cumsum(~(track.nees((block,)) <= bound))]
        idx = np.arange(len(t))
        fraction = (over[idx + 1] - over[start]) / (idx + 1 - start)
        hit = np.flatnonzero(full & (fraction > DIVERGENCE_FRACTION))
        if len(hit):
            found.append((float(t[hit[0]]), block))
    if not found:
        return {'diverged': False, 'at_s': None, 'reason': None, 'rule': rule}
    at, block = min(found)
    return {'diverged': True, 'at_s': at, 'rule': rule,
            'reason': f"{block} NEES above {bound:.2f} in more than {DIVERGENCE_FRACTION:.0%} "
                      f"of the {DIVERGENCE_S:g} s up to t = {at:.1f} s"}


def jsonable(x):
    """Plain JSON types; non-finite floats become None (JSON has no NaN)."""
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(x) else None
    return x


# -- text ------------------------------------------------------------------------------
def fmt(x, spec='.3g'):
    return '-' if x is None else format(x, spec)


SCORE_COLUMNS = ('channel', 'RMS', 'max', 'p95', 'whole RMS', 'GPS RMS', 'in 1/2/3 sigma')


def score_rows(doc):
    """Per channel: key, settled RMS / max / p95, whole-run RMS, GPS RMS, fractions within
    1/2/3 sigma (text cells; '' where a channel has no such figure)."""
    acc, cons = doc['accuracy'], doc['consistency']
    nav, gps, whole = acc['settled']['nav'], acc['settled']['gps'], acc['whole']['nav']
    rows = []
    for key, s in nav.items():
        within = '/'.join(fmt(cons[f'within_{k}sigma'][key], '.2f') for k in SIGMA_LEVELS) \
            if key in cons['within_1sigma'] else ''
        rows.append((key, fmt(s['rms']), fmt(s['max']), fmt(s['p95']), fmt(whole[key]['rms']),
                     fmt(gps[key]['rms']) if key in gps else '', within))
    return rows


def summary_lines(doc):
    """NIS, NEES, divergence, messages and problems, one statement per line."""
    nis = doc['nis']
    band = nis['mean_band95'] or (None, None)
    lines = [f"NIS: mean {fmt(nis['mean'])} over {nis['fixes_settled']} settled fixes (chi^2 "
             f"95 % band of the mean {fmt(band[0])}-{fmt(band[1])}); "
             f"{fmt(nis['inside_band95'], '.1%')} of fixes inside the per-fix band "
             f"{nis['band95_per_fix'][0]:.2f}-{nis['band95_per_fix'][1]:.2f}; "
             f"{nis['rejected']} rejected by the gate"]
    lines += nees_lines(doc)
    lines.append(f"diverged: {'YES' if doc['diverged'] else 'no'}")
    for who, d in doc['divergence'].items():
        state = 'unknown' if d['diverged'] is None else ('YES' if d['diverged'] else 'no')
        at = f" at t = {d['at_s']:.1f} s: {d['reason']}" if d['diverged'] else ''
        lines.append(f"divergence by {who} rule: {state}{at} [{d['rule']}]")
    m = doc['messages']
    lines.append(f"messages: {m['published']} published, {m['received']} received, "
                 f"{m['lost']} lost, {m['malformed']} malformed"
                 + ('' if doc['source'] == 'mcap' else f" ({doc['source']} run: no bus)"))
    if doc['truncated']:
        lines.append('TRUNCATED: the log ends early; scored as far as it goes')
    return lines + [f"problem: {p}" for p in doc['problems']]


def nees_lines(doc):
    """A line per NEES block: the headline kind's figures, and beside full-block ones the
    diagonal ones; for a log without covariances, why it is diagonal only."""
    full = doc['nees_kind'] == 'full'
    kind = 'full 3x3 blocks' if full else 'diagonal'
    lines = []
    for name, n in doc['nees'].items():
        d = doc['nees_diagonal'][name]
        lines.append(f"NEES {name} ({n['dof']} dof, {kind}): mean {fmt(n['mean'])}, "
                     f"{fmt(n['inside_band95'], '.1%')} of samples inside the chi^2 95 % band "
                     f"{n['band95'][0]:.2f}-{n['band95'][1]:.2f}"
                     + (f"; diagonal: mean {fmt(d['mean'])}, {fmt(d['inside_band95'], '.1%')}"
                        if full else ''))
    return lines + ([] if full else [f"NEES: {doc['nees_basis']}"])


def text_row(cells, widths):
    """Cells in columns of the given widths: the first left-aligned, the others right."""
    return ''.join(f"{c:<{w}}" if i == 0 else f"{c:>{w}}"
                   for i, (c, w) in enumerate(zip(cells, widths)))


OUTAGE_COLUMNS = ('GPS outage (s)', 'horiz. (m)', 'down (m)', 'vel. (m/s)', 'att. (deg)',
                  f'to {outages.ATTITUDE_LIMIT_DEG:g} deg (s)',
                  f'to {outages.HORIZONTAL_LIMIT_M:g} m (s)', 'NEES in band', 'recovered (s)')


def outage_lines(doc):
    """The outage table (docs/scoring.md), or nothing for a run without outages."""
    if not doc['outages']:
        return []
    widths = (16, 11, 10, 11, 11, 13, 13, 13, 14)
    lines = ['', "GPS outages of the profile: errors at the end (attitude: the total angle); "
                 "times from the start to the first error at the limit;",
             "attitude NEES inside its chi^2 95 % band (fraction of the outage's states); "
             f"recovered: from the end until every channel stays within "
             f"{outages.RECOVERY_SIGMAS:g} sigma for {outages.RECOVERY_HOLD_S:g} s",
             text_row(OUTAGE_COLUMNS, widths)]
    for o in doc['outages']:
        span = f"{o['start_s']:g}-{o['end_s']:g}"
        if not o['scored']:
            lines.append(f"{span:<{widths[0]}}not scored: {o['unscored_reason']}")
            continue
        lines.append(text_row((span, *(fmt(o[k], '.4g') for k in outages.METRICS[:4]),
                               *(fmt(o[k], '.1f') for k in outages.METRICS[4:6]),
                               fmt(o['nees_attitude_inside_band95'], '.2f'),
                               fmt(o['recovered_after_s'], '.1f')), widths))
    return lines


def ins_label(doc):
    """An INS as the tables name it: 'GF-INS', 'gyro INS (consumer)'."""
    return f"gyro INS ({doc['gyro_grade']})" if doc.get('ins') == 'gyro' else 'GF-INS'


def format_text(doc):
    """The score as a human-readable table and summary: of the main INS alone, or, where
    the log has several, their settled RMS and 1-sigma fractions side by side (channel x
    INS), then each one's summary."""
    docs = list((doc.get('by_ins') or {doc.get('ins'): doc}).values())
    head = [f"{doc['profile']}  seed {doc['seed']}  grade {doc['grade']}  filter "
            f"{doc['filter']}  {doc['duration_s']:.0f} s  ({doc['path']})",
            f"settled from t = {fmt(doc['settle_s'], '.1f')} s: {doc['settle_rule']}", '']
    if len(docs) == 1:
        widths = (16, 9, 9, 9, 11, 10, 19)
        return '\n'.join(head + [text_row(r, widths) for r in (SCORE_COLUMNS, *score_rows(doc))]
                         + [''] + summary_lines(doc) + outage_lines(doc))
    labels = [ins_label(d) for d in docs]
    widths = (16, *(max(len(label) + 6, 12) for label in labels * 2))
    lines = [text_row(('channel', *(f'RMS {label}' for label in labels),
                       *(f'1sig {label}' for label in labels)), widths)]
    for key in docs[0]['accuracy']['settled']['nav']:
        rms = [d['accuracy']['settled']['nav'].get(key, {}).get('rms') for d in docs]
        within = [d['within_1sigma'].get(key) for d in docs]
        lines.append(text_row((key, *(fmt(x) for x in rms),
                               *(fmt(x, '.2f') for x in within)), widths))
    for d, label in zip(docs, labels):
        lines += ['', f"{label}:"] + summary_lines(d) + outage_lines(d)
    return '\n'.join(head + lines)


# -- command line -------------------------------------------------------------------------
def add_arguments(p):
    p.add_argument('log', metavar='LOG.mcap', help='a run log written by gfbench fly / record')
    p.add_argument('--json', action='store_true', help='print the score as one JSON document')
    p.add_argument('--ins', metavar='NAME', help="score this INS of the log (gf, gyro; default: "
                   "every INS it has, the first the main one)")
    p.add_argument('--settle-s', type=float, metavar='S',
                   help='start of the settled window in s of sim time (default: take-off, '
                        f'or {SETTLE_AIR_START_S:g} s after an air start)')


def run(args):
    def body():
        log = read_run(args.log)
        doc = score(log, args.settle_s, args.ins)
        if args.ins:        # that INS alone
            doc = doc['by_ins'][args.ins]
        print(json.dumps(doc, indent=2) if args.json else format_text(doc))
        return 0
    return guarded('score', body)

