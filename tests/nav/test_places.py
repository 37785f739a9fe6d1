"""The filter where the navigation frame's Earth terms are extreme: at the equator, near
either pole (tan(lat) in the transport rate, the longitude's metres shrinking to nothing)
and across the antimeridian (longitude wrapping from +180 to -180 deg), on the same 300 s
of S-turns from a c172x air start as at 43.5 deg N.

Bounds. At 43.5 deg N the flight gives 2.6 m horizontal, 1.4 deg tilt, 0.6 deg heading RMS
(seeds 1-2) and a mean NIS of 5.9-6.3; the same sensors and GPS elsewhere must give the same
to within what the place changes: horizontal <= 5 m (the GPS's 5e-6 rad of longitude is
fewer metres east as cos(lat) shrinks, so the error near the poles is smaller: 1.7-2.2 m
measured), tilt <= 2.5 deg and heading <= 1.5 deg (~2x the mid-latitude figures: a
mechanisation or wrap error of any size shows far beyond), mean NIS within 5.4-6.6 (the
mean of ~300 fixes' chi^2(6) is 6 +- 0.2: 3 sigma), no divergence, no re-alignment.
"""
from pathlib import Path

import pytest

from bench.profile import parse_profile
from gfbench.eval.score import score
from gfbench.offline import pipeline
from gfbench.offline.runs import runlog_from_offline
from helpers import C172X_AIR_START


def s_turns_at(lat_deg, lon_deg, heading_deg, duration=300, period=30):
    text = C172X_AIR_START.format(name='place', duration=duration,
                                  description=f'S-turns at {lat_deg}, {lon_deg}')
    text = (text.replace('lat_deg = 43.5', f'lat_deg = {lat_deg}')
            .replace('lon_deg = 1.5', f'lon_deg = {lon_deg}')
            .replace('heading_deg = 0', f'heading_deg = {heading_deg}'))
    for k, t in enumerate(range(0, duration, period)):
        turn = 45 if k % 2 == 0 else -45
        text += f"[[timeline]]\nt_s = {t}\nheading_deg = {(heading_deg + turn) % 360}\n"
    return parse_profile(text, Path('place.toml'))


@pytest.mark.parametrize('lat_deg, lon_deg, heading_deg', [
    # eastward across the antimeridian within seconds of the start
    (43.5, 179.995, 90),
    pytest.param(0.0, 0.0, 90, marks=pytest.mark.slow),        # along the equator
    pytest.param(89.0, 10.0, 90, marks=pytest.mark.slow),      # 111 km from the pole
    pytest.param(-88.0, 10.0, 180, marks=pytest.mark.slow),    # southward, near the pole
])
def test_the_filter_holds_anywhere_on_earth(lat_deg, lon_deg, heading_deg):
    profile = s_turns_at(lat_deg, lon_deg, heading_deg)
    cfg = pipeline.nav_config(profile)
    run = pipeline.simulate(profile, 1, cfg=cfg)
    if abs(lon_deg) > 179.0:        # the flight does cross it (the wrap is what is tried)
        lon = run.truth['lon_rad']
        assert (lon > 3.14).any() and (lon < -3.14).any()
    res = pipeline.navigate(run, cfg)
    assert not res.summary['diverged'] and res.summary['realignments'] == 0, res.summary
    doc = score(runlog_from_offline(run, res, cfg.mode))
    rms = doc['rms']
    assert rms['horizontal_m'] <= 5.0 and rms['heading_deg'] <= 1.5, rms
    assert max(rms['roll_deg'], rms['pitch_deg']) <= 2.5, rms
    assert 5.4 <= res.summary['nis_mean'] <= 6.6, res.summary['nis_mean']
