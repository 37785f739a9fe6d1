"""gfbench montecarlo: an ensemble over seeds, run in parallel, equal to its single runs.

Consistency bounds are the ones tests/nav/test_filter.py accepts for this filter, turned into
ensemble figures: within-1-sigma fractions of 55-80 % (velocity, attitude, rate) and
45-90 % (position) mean errors of sigma / z with erf(z / sqrt 2) = fraction, i.e. an RMS
error / RMS sigma ratio of 0.78-1.32 (position 0.61-1.67) and a NEES of 0.61-1.75 times
its dof (position 0.37-2.8). The vertical velocity's is 40-80 % (tests/nav/test_filter.py:
the tilt error's second-order specific force), a ratio of 0.78-1.91, and so the velocity
block's NEES 0.61-2.37 times its dof ((2 x 1.32^2 + 1.91^2) / 3).
"""
import json
import math

import pytest

from bench.profile import DEFAULT_PROFILE
from gfbench.cli import main as cli
from gfbench.eval.montecarlo import anees_bounds
from gfbench.eval.score import score
from gfbench.offline.runs import run_offline
from helpers import offline_run

RATIO = {'position': (0.61, 1.67), 'vd': (0.78, 1.91), 'other': (0.78, 1.32)}
ANEES = {'position': (0.37, 2.8), 'velocity': (0.61, 2.37), 'other': (0.61, 1.75)}
GROUP = {'north_m': 'position', 'east_m': 'position', 'down_m': 'position', 'vd_mps': 'vd'}


def check_consistency(doc):
    for key, c in doc['channels'].items():
        lo, hi = RATIO[GROUP.get(key, 'other')]
        assert lo <= c['ratio'] <= hi, (key, c)
    # the ANEES with the full 3 x 3 blocks, and the diagonal one beside it: for a filter
    # consistent within these bounds both are (either has the mean dof, correlated or not)
    assert doc['nees_kind'] == 'full' and set(doc['anees']) == set(doc['anees_diagonal'])
    for anees in (doc['anees'], doc['anees_diagonal']):
        for block, a in anees.items():
            lo, hi = ANEES.get(block, ANEES['other'])
            assert lo * a['dof'] <= a['time_mean'] <= hi * a['dof'], (block, a)


def test_montecarlo_command(tmp_path, capsys):
    offline_run(1)          # the truth, flown once for the session, before the fork
    out = tmp_path / 'mc'
    assert cli.main(['montecarlo', DEFAULT_PROFILE, '--runs', '2', '--workers', '2',
                     '-o', str(out), '--json']) == 0
    captured = capsys.readouterr()
    doc = json.loads(captured.out)
    assert doc['runs'] == doc['completed'] == 2 and doc['diverged'] == 0
    assert 'ins' not in doc         # the GF-INS's, the default: its summary as it always was
    # a run in a worker process is the run in this one, bit for bit
    single = score(offline_run(1)[2])
    (seed1,) = [s for s in doc['seeds'] if s['seed'] == 1]
    assert seed1['rms_horizontal_m'] == single['rms']['horizontal_m']
    assert seed1['nis_mean'] == single['nis_mean']
    check_consistency(doc)
    # not a terminal: one progress line per run
    assert 'montecarlo: 2/2' in captured.err
    assert json.loads((out / 'montecarlo.json').read_text())['runs'] == 2
    html = (out / 'index.html').read_text()
    for name in ('anees', 'rms-position', 'rms-velocity', 'rms-attitude', 'rms-omega'):
        assert (out / f'{name}.png').stat().st_size > 10_000
        assert f'alt="{name}"' in html


def test_an_ensemble_of_the_gyro_ins(short_profile, tmp_path, capsys):
    """--ins gyro: the ensemble is the gyro reference INS's (its runs are single gyro runs
    bit for bit), and its summary and report say which INS and gyro grade."""
    out = tmp_path / 'mc'
    assert cli.main(['montecarlo', short_profile.path, '--runs', '2', '--workers', '1',
                     '--ins', 'gyro', '--gyro-grade', 'tactical', '-o', str(out),
                     '--json']) == 0
    doc = json.loads(capsys.readouterr().out)
    assert (doc['ins'], doc['gyro_grade'], doc['completed']) == ('gyro', 'tactical', 2)
    single = score(run_offline(short_profile, 2, ins=('gyro',), gyro_grade='tactical'))
    (seed2,) = [s for s in doc['seeds'] if s['seed'] == 2]
    assert seed2['rms_heading_deg'] == single['rms']['heading_deg']
    assert seed2['nis_mean'] == single['nis_mean']
    assert 'gyro INS (tactical), 2 runs' in (out / 'index.html').read_text()
    assert cli.main(['montecarlo', short_profile.path, '--runs', '1', '--gyro-grade',
                     'tactical']) == 2
    assert 'only with --ins gyro' in capsys.readouterr().err


def test_anees_bounds_are_those_of_a_mean_over_the_runs():
    """One run: the per-sample chi^2(dof) band; many: the mean of n chi^2(dof) is
    asymptotically normal, dof +- 1.96 sqrt(2 dof / n)."""
    lo, hi = anees_bounds(1, 3)
    assert (lo, hi) == pytest.approx((0.2158, 9.348), rel=1e-3)   # chi^2(3) 2.5 %, 97.5 %
    for n in (100, 1000):
        lo, hi = anees_bounds(n, 3)
        half = 1.96 * math.sqrt(2 * 3 / n)
        assert lo == pytest.approx(3 - half, rel=0.02) and hi == pytest.approx(3 + half, rel=0.02)


@pytest.mark.slow
def test_twenty_seeds_are_consistent(tmp_path, capsys):
    """The ensemble of 20 seeds from a ground start with the 60 s alignment meets the
    consistency bounds (whether single seeds diverge is tests/nav/test_filter.py's matter)."""
    assert cli.main(['montecarlo', DEFAULT_PROFILE, '--runs', '20', '-o', str(tmp_path),
                     '--json']) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc['completed'] == 20
    check_consistency(doc)
