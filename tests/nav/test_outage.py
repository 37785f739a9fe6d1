"""GPS outages inside turns: the sigma bounds the error while the attitude is within the
linear range, the filter re-aligns once the fixes are back, never reversed, and recovers.

A c172x air start flying north, one turn (right to 090 or left to 270, ~30 deg bank, ~15 s)
and a 45 s outage starting inside it: the GF-INS loses its attitude within seconds (the
angular random walk of its integrated rate, FACTS.md), re-aligns from the fixes' return.
The bounds are the issue's:
  - in the outage, while the attitude error is within the linear range (10 deg,
    nav/defaults.toml linear_range_deg), the 3-dof attitude NEES stays inside chi^2's 99 %
    point (11.3): at most 1 % of those samples above it, for a consistent filter;
  - after the re-alignment, the heading error beyond 3 sigma for at most 5 s;
  - recovered within 15 s of the fixes' return: from then on for 10 s the attitude NEES
    below chi^2(3)'s 99.73 % point (14.2, the 3-sigma level of 3 dof) and the attitude
    sigma back within the linear range.
"""
from pathlib import Path

import numpy as np
import pytest

from bench.profile import parse_profile
from gfbench.eval.tracks import nav_track
from gfbench.offline import pipeline
from gfbench.offline.runs import runlog_from_offline
from helpers import C172X_AIR_START
from nav.config import load_config
from nav.stats import chi2_ppf

LINEAR_RANGE = load_config().linear_range_rad
TURN_AT, OUTAGE_S = 60.0, 45.0


def turn_profile(heading_deg, outage_start, duration=200):
    text = C172X_AIR_START.format(
        name='outage-in-a-turn', duration=duration,
        description='c172x air start flying north, one turn, an outage inside it') + f'''\
[[timeline]]
t_s = 0
heading_deg = 0
[[timeline]]
t_s = {TURN_AT}
heading_deg = {heading_deg}

[gps]
rate_hz = 1
outages_s = [[{outage_start}, {outage_start + OUTAGE_S}]]
'''
    return parse_profile(text, Path('outage-in-a-turn.toml'))


def fly(profile, seed):
    cfg = pipeline.nav_config(profile)
    run = pipeline.simulate(profile, seed, cfg=cfg)
    res = pipeline.navigate(run, cfg)
    return res, nav_track(runlog_from_offline(run, res, cfg.mode)).track


def outage_figures(res, track, start, end):
    """(fraction of in-range outage samples with NEES above chi^2(3) 99 %, seconds of
    heading error beyond 3 sigma after the last re-alignment, recovery time after the
    fixes' return or None)."""
    att = track.columns('attitude')
    e, s = track.error[:, att], track.sigma[:, att]
    nees = np.sum((e / s) ** 2, 1)
    t = track.t_s
    inside = (t >= start) & (t < end) & (np.linalg.norm(e, axis=1) < LINEAR_RANGE)
    above = float(np.mean(nees[inside] > chi2_ppf(0.99, 3)))
    realigned = res.summary['realigned_at_s']
    after = t >= (realigned[-1] if realigned else end)
    dt = float(np.median(np.diff(t)))
    heading_off = float(np.sum(np.abs(e[after, 2]) > 3 * s[after, 2])) * dt
    ok = (nees <= chi2_ppf(0.9973, 3)) & (np.sqrt(np.sum(s ** 2, 1)) <= LINEAR_RANGE)
    recovery = None
    for k in np.nonzero(t >= end)[0]:
        window = (t >= t[k]) & (t < t[k] + 10.0)
        if ok[window].all() and t[window][-1] >= t[k] + 10.0 - 2 * dt:
            recovery = float(t[k] - end)
            break
    return above, heading_off, recovery


def check_outage(heading_deg, offset_s, seed):
    start = TURN_AT + offset_s
    res, track = fly(turn_profile(heading_deg, start), seed)
    summ = res.summary
    assert not summ['diverged'], summ
    assert summ['realignments'] >= 1 and summ['realigns_refused'] == 0, summ
    above, heading_off, recovery = outage_figures(res, track, start, start + OUTAGE_S)
    assert above <= 0.01, (heading_deg, offset_s, seed, above)
    assert heading_off <= 5.0, (heading_deg, offset_s, seed, heading_off)
    assert recovery is not None and recovery <= 15.0, (heading_deg, offset_s, seed, recovery)


@pytest.mark.parametrize('heading_deg, offset_s', [(90.0, 4.0), (270.0, 10.0)])
def test_an_outage_started_inside_a_turn_is_bounded_and_recovered(heading_deg, offset_s):
    # right and left, early and late in the ~15 s turn; measured: NEES above 99 % on 0 % of
    # the in-range samples, heading within 3 sigma after the re-alignment, recovered 1 s
    # after the fixes' return (the re-alignment takes the second fix: a pair <= 1.5 s apart)
    check_outage(heading_deg, offset_s, 1)


@pytest.mark.slow
@pytest.mark.parametrize('heading_deg', [90.0, 270.0])
@pytest.mark.parametrize('offset_s', [2.0, 6.0, 10.0])
@pytest.mark.parametrize('seed', [1, 2, 3])
def test_outages_inside_turns_at_several_points_and_seeds(heading_deg, offset_s, seed):
    check_outage(heading_deg, offset_s, seed)


def test_the_issue_case_does_not_come_back_reversed():
    """The issue's case: a 45 s outage from inside a 180 deg turn, then straight flight.
    On main (b897ab0) seed 1 re-aligned with the heading 180 deg off at 0.26 deg sigma for
    the remaining 190 s: the TRIAD took its specific force with the biases the outage had
    corrupted. Now the heading error stays within 3 sigma (bounded at 5 s beyond it, as
    above) and the body x axis points along the ground track."""
    start = TURN_AT + 5.0
    res, track = fly(turn_profile(180.0, start, duration=300), 1)
    above, heading_off, recovery = outage_figures(res, track, start, start + OUTAGE_S)
    assert heading_off <= 5.0 and recovery is not None and recovery <= 15.0
    late = track.t_s > start + OUTAGE_S + 20.0
    assert np.degrees(np.abs(track.error[late, track.index('heading_deg')])).max() < 10.0
