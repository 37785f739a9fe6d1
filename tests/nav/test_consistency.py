"""Does the GF-INS's sigma tell the truth while GPS is there? 20 seeds of each bundled
profile as gfbench montecarlo computes them (NEES over the full 3 x 3 blocks the nav
records carry).

The ensemble's ANEES of a 3-dof block over 20 runs is chi^2(60) / 20 for a consistent
filter: its 95 % band [2.14, 4.05] holds at 95 % of the samples (fewer where the samples
are not independent in time, which is why >= 85 % is asked, not 95 %). A channel's RMS
error over runs and time against the RMS of its sigma is 1 for a consistent filter; over
20 runs x ~10^3 correlated samples its sampling spread is a few %, hence [0.9, 1.1]. A
seed's mean NIS over its ~300-800 fixes is chi^2(6 n) / n: 6 +- 0.1-0.2 (1 sigma), hence
[5.5, 6.5]. The bounds below are those where the physics allows them, and state where
and why it does not (docs/filter.md).
"""
from pathlib import Path

import numpy as np
import pytest

from bench.profile import load_profile, parse_profile
from gfbench.eval.montecarlo import run_ensemble, summary
from gfbench.eval.tracks import nav_track
from gfbench.offline import pipeline
from gfbench.offline.runs import runlog_from_offline
from helpers import C172X_AIR_START

SEEDS = range(1, 21)

# (profile, attitude ANEES share in band at least). Measured on 20 seeds, full blocks: in
# band position 98-100 %, velocity 91-96 %, attitude 84-92 % (diagonal: 78-87 %), omega
# 93-95 %; NIS per seed 5.80-6.20.
PROFILES = {
    # the c172x's and the c310's: 84-86 % measured (74-78 % with one sideslip sigma for
    # legs and rolls: below the band on the legs, above at each roll-in); what is left
    # below the band is on the legs (12 % of their samples)
    'c172x-takeoff-pattern': 0.80,
    'c310-racetrack': 0.80,
    'c172x-climb-cruise-descent': 0.80,
    # the f16's 0.9 rad/s rolls: 92 % measured (78 % diagonal; 80 % with its old 5 m/s
    # sideslip sigma, which the side force now explains to 0.3 m/s)
    'f16-bank-reversals': 0.88,
}


@pytest.mark.slow
@pytest.mark.parametrize('name', sorted(PROFILES))
def test_twenty_seeds_are_consistent(name):
    doc = summary(run_ensemble(load_profile(name), SEEDS))
    assert doc['completed'] == 20 and doc['diverged'] == 0, doc['diverged_seeds']
    anees = {b: a['inside_band95'] for b, a in doc['anees'].items()}
    assert anees['position'] >= 0.95 and anees['omega'] >= 0.85, anees
    # the 85 % for the velocity: the second-order specific force's spread is in
    # its model (41-43 % without, on the c172x and the c310)
    assert anees['velocity'] >= 0.85, anees
    assert anees['attitude'] >= PROFILES[name], anees
    ratio = {k: c['ratio'] for k, c in doc['channels'].items()}
    # the horizontal velocity and the rate: consistent to the sampling spread
    for k in ('vn_mps', 've_mps', 'omega_x_radps', 'omega_y_radps', 'eps_n_deg', 'eps_e_deg'):
        assert 0.9 <= ratio[k] <= 1.1, (k, ratio[k])
    # the vertical velocity: 0.87-1.00 measured; its sigma carries the second-order
    # specific force's spread as the white equivalent of its correlation time from P, which
    # on the straight legs, where the tilt error lasts longer, is the pessimistic side
    # (1.16-1.27 without)
    assert 0.8 <= ratio['vd_mps'] <= 1.1, ratio['vd_mps']
    # the down position: 0.73-0.84 measured on seeds 1-20; its error is GPS's 30 m height
    # noise averaged over minutes, so 20 runs hold few independent samples of it: on the
    # default profile seeds 21-40 give 1.20 and 41-60 0.98 (main before the side force)
    assert 0.65 <= ratio['down_m'] <= 1.3, ratio['down_m']
    # heading and yaw rate: 0.94-1.18 and 0.91-0.92 measured (the climb's 1.18: its turns'
    # errors dominate the RMS; the mean of (error / sigma)^2 is 0.57-0.99 in each minute)
    assert 0.85 <= ratio['eps_d_deg'] <= 1.2 and 0.85 <= ratio['omega_z_radps'] <= 1.1, ratio
    nis = [s['nis_mean'] for s in doc['seeds']]
    assert 5.5 <= min(nis) and max(nis) <= 6.5, nis


@pytest.mark.slow
def test_the_default_profile_is_not_less_accurate():
    # the bounds on 20 seeds (main: 2.54 m, tilt 1.76 deg, heading 0.48 deg;
    # measured now 2.53 m, 1.45 deg, 0.43 deg)
    doc = summary(run_ensemble(load_profile('c172x-takeoff-pattern'), SEEDS))
    ch = doc['channels']
    assert np.median([s['rms_horizontal_m'] for s in doc['seeds']]) <= 2.6
    assert max(ch['eps_n_deg']['rms_error'], ch['eps_e_deg']['rms_error']) <= 1.8
    assert ch['eps_d_deg']['rms_error'] <= 0.5


def s_turns(duration=300, period=15):
    lines = [C172X_AIR_START.format(name='s-turns', duration=duration, description=(
        f'c172x air start, heading changes of 90 deg every {period} s'))]
    for k, t in enumerate(range(0, duration, period)):
        lines.append(f"[[timeline]]\nt_s = {t}\nheading_deg = {45 if k % 2 == 0 else 315}\n")
    return parse_profile('\n'.join(lines), Path('s-turns.toml'))


def test_ideal_sensors_hold_in_paper_mode():
    """The issue's case: ideal sensors, the paper's GPS-only filter, S-turns from an air
    start. With the old 140 ug/sqrt(s) bias walk it diverged at 32 s (heading 119 deg);
    with the datasheet's process noise (none, for ideal sensors) it tends to what GPS
    alone observes: measured 2.6 m horizontal, heading 0.14 deg RMS after the first minute
    (the air start's 0.1 mg bias knowledge settles in it), bounded at a third of GPS's
    horizontal sigma and 1 deg."""
    profile = s_turns()
    cfg = pipeline.nav_config(profile, 'ideal', 'paper')
    run = pipeline.simulate(profile, 1, 'ideal', cfg)
    res = pipeline.navigate(run, cfg)
    assert not res.summary['diverged'], res.summary
    track = nav_track(runlog_from_offline(run, res, cfg.mode)).track
    late = track.t_s >= 60.0
    e = track.error[late]
    assert np.sqrt(np.mean(e[:, 0] ** 2 + e[:, 1] ** 2)) <= 10.0
    assert np.degrees(np.sqrt(np.mean(e[:, track.index('eps_d_deg')] ** 2))) <= 1.0
