"""Flight profiles: bundled ones load, SI conversion, and every kind of bad input is refused."""
import math
import shutil

import numpy as np
import pytest

from bench.profile import (
    DEFAULT_PROFILE,
    MAX_ACCELEROMETERS,
    MAX_LATENCY_EPOCHS,
    PROFILE_DIR,
    ProfileError,
    list_profiles,
    load_profile,
)
from bench.sensors import imu_array
from gfbench.mavlink.wire import MAX_SENSORS
from gfbench.offline.pipeline import nav_config, navigate, simulate
from helpers import bundled_copy
from nav.accel_array import layouts
from nav.sensor_spec import G0

# A valid air start; each bad case below edits one thing in it.
BASE = '''\
name = "case"
description = "test profile"
aircraft = "c172x"
duration_s = 120

[initial]
lat_deg = 45.0
lon_deg = 7.0
alt_m = 1000.0
on_ground = false
airspeed_kt = 100
heading_deg = 90

[imu]
lever_arm_m = [0.3, 0.0, 0.1]
grade = "tactical"
rate_hz = 100

[gps]
rate_hz = 5
latency_s = 0.05
outages_s = [[40.0, 70.0]]

[nav]
initial_bias_sigma_ug = 1000

[[timeline]]
t_s = 0
heading_deg = 90
[[timeline]]
t_s = 10
altitude_m = 1200
[[timeline]]
t_s = 20
throttle = 0.7
'''



def triads(*points):
    """[[imu.accelerometers]] tables: a triad (x, y, z axes) at each point (m)."""
    return ''.join(f'[[imu.accelerometers]]\nposition_m = {list(p)}\naxis = {list(a)}\n'
                   for p in points for a in ((1, 0, 0), (0, 1, 0), (0, 0, 1)))


TETRAHEDRON_M = ((0.25, 0.25, 0.25), (0.25, -0.25, -0.25), (-0.25, 0.25, -0.25),
                 (-0.25, -0.25, 0.25))
# two triads on the x axis: a rotation about that axis moves neither
ON_A_LINE = triads((0.2, 0.0, 0.0), (-0.2, 0.0, 0.0))
# the paper's cube, half-size 0.1 m, written out (its face diagonals unnormalised)
SIX = ''.join(f'[[imu.accelerometers]]\nposition_m = {list(p)}\naxis = {list(a)}\n'
              for p, a in [((0, 0, -0.1), (1, 1, 0)), ((0, -0.1, 0), (1, 0, 1)),
                           ((-0.1, 0, 0), (0, 1, 1)), ((0.1, 0, 0), (0, -1, 1)),
                           ((0, 0.1, 0), (-1, 0, 1)), ((0, 0, 0.1), (-1, 1, 0))])


def imu_extra(text):
    """BASE with text added to its [imu] (sub-tables and [[imu.accelerometers]] too)."""
    return BASE.replace('[gps]', f'{text}\n[gps]', 1)


GROUND = BASE.replace('on_ground = false\nairspeed_kt = 100', 'on_ground = true').replace(
    'initial_bias_sigma_ug = 1000', 'alignment_s = 60').replace(
    't_s = 0\nheading', 't_s = 60\nheading').replace('t_s = 10\n', 't_s = 61\n').replace(
    't_s = 20\n', 't_s = 62\n')


def write(tmp_path, text, name='case'):
    path = tmp_path / f'{name}.toml'
    path.write_text(text.replace('name = "case"', f'name = "{name}"'))
    return path


def test_every_bundled_profile_loads_with_a_description():
    listed = list_profiles()
    files = sorted(p.stem for p in PROFILE_DIR.glob('*.toml'))
    # list_profiles covers exactly the files, sorted, so the CLI shows them all.
    assert [name for name, _, _ in listed] == files
    assert len(files) >= 5
    assert DEFAULT_PROFILE in files
    for name, description, path in listed:
        assert description.strip(), name
        profile = load_profile(name)
        assert profile.path == path and profile.name == name


def test_default_profile_is_a_parked_ground_start_of_at_least_12_min():
    p = load_profile(DEFAULT_PROFILE)
    # The filter's stationary alignment needs the declared parked phase (>= 60 s here).
    assert p.initial.on_ground and p.nav.alignment_s >= 60
    assert p.nav.initial_bias_sigma_mps2 is None
    assert p.duration_s >= 12 * 60


def test_load_by_path_records_text_and_converts_to_si(tmp_path):
    path = write(tmp_path, BASE)
    p = load_profile(str(path))
    assert p.path == str(path.resolve()) and p.text == path.read_text()
    assert p.initial.lat_rad == pytest.approx(math.radians(45.0), abs=1e-15)
    assert p.initial.airspeed_mps == pytest.approx(100 * 1852 / 3600)   # kt -> m/s
    assert p.initial.heading_rad == pytest.approx(math.pi / 2)
    assert p.sim_rate_hz == 200.0                                       # the default
    assert p.imu.lever_arm_m == (0.3, 0.0, 0.1) and p.imu.grade == 'tactical'
    assert p.gps.outages_s == ((40.0, 70.0),) and p.gps.latency_s == 0.05
    assert p.nav.initial_bias_sigma_mps2 == pytest.approx(1000e-6 * 9.80665)  # 1 mg
    assert [(c.t_s, c.kind) for c in p.timeline] == [(0, 'heading'), (10, 'altitude'),
                                                      (20, 'throttle')]
    assert p.timeline[0].value == pytest.approx(math.pi / 2)


def test_bundled_profile_copied_elsewhere_loads_by_path(tmp_path):
    copy = tmp_path / f'{DEFAULT_PROFILE}.toml'
    shutil.copy(PROFILE_DIR / copy.name, copy)
    assert load_profile(str(copy)).path == str(copy)


def test_ground_start_loads(tmp_path):
    p = load_profile(str(write(tmp_path, GROUND)))
    assert p.initial.on_ground and p.initial.airspeed_mps == 0.0 and p.nav.alignment_s == 60


def test_altitude_in_feet_is_converted(tmp_path):
    p = load_profile(str(write(tmp_path, BASE.replace('altitude_m = 1200', 'altitude_ft = 4000'))))
    assert p.timeline[1].value == pytest.approx(4000 * 0.3048)


BAD = [  # (case, base, old text, new text, dotted key the message must name)
    ('unknown key', BASE, 'duration_s = 120', 'duration_s = 120\ncolour = "red"', 'colour'),
    ('missing field', BASE, 'duration_s = 120\n', '', 'duration_s'),
    ('missing table', BASE, BASE[BASE.index('[initial]'):BASE.index('[imu]')], '', 'initial'),
    ('unknown table', BASE, '[initial]', '[elsewhere]', 'elsewhere'),
    ('wrong unit suffix', BASE, 'alt_m = 1000.0', 'alt_ft = 3000.0', 'initial.alt_ft'),
    ('missing unit suffix', BASE, 'heading_deg = 90\n[[', 'heading = 90\n[[',
     'timeline[0].heading'),
    ('unknown aircraft', BASE, '"c172x"', '"c999"', 'aircraft'),
    ('negative duration', BASE, 'duration_s = 120', 'duration_s = -5', 'duration_s'),
    ('zero duration', BASE, 'duration_s = 120', 'duration_s = 0', 'duration_s'),
    ('partial IMU sample', BASE, 'duration_s = 120', 'duration_s = 120.005', 'duration_s'),
    ('wrong type', BASE, 'duration_s = 120', 'duration_s = "long"', 'duration_s'),
    ('boolean for number', BASE, 'throttle = 0.7', 'throttle = true', 'timeline[2].throttle'),
    ('timeline out of order', BASE, 't_s = 20', 't_s = 5', 'timeline[2].t_s'),
    ('timeline beyond duration', BASE, 't_s = 20', 't_s = 121', 'timeline[2].t_s'),
    ('command out of range', BASE, 'throttle = 0.7', 'throttle = 1.5', 'timeline[2].throttle'),
    ('two commands in one entry', BASE, 'throttle = 0.7', 'throttle = 0.7\nbrakes = 0',
     'timeline[2]'),
    ('no command', BASE, 'throttle = 0.7', '', 'timeline[2]'),
    ('command the aircraft lacks', BASE, 'throttle = 0.7', 'bank_deg = 30',
     'timeline[2].bank_deg'),
    ('bad grade', BASE, '"tactical"', '"consumer"', 'imu.grade'),
    ('lever arm too long', BASE, '[0.3, 0.0, 0.1]', '[0.3, 0.0, 2.5]', 'imu.lever_arm_m[2]'),
    ('lever arm not 3 numbers', BASE, '[0.3, 0.0, 0.1]', '[0.3, 0.0]', 'imu.lever_arm_m'),
    ('sim rate not a multiple', BASE, 'duration_s = 120', 'duration_s = 120\nsim_rate_hz = 150',
     'sim_rate_hz'),
    ('gps rate not dividing', BASE, 'rate_hz = 5', 'rate_hz = 3', 'gps.rate_hz'),
    ('outage outside the flight', BASE, '[[40.0, 70.0]]', '[[40.0, 700.0]]',
     'gps.outages_s[0][1]'),
    ('outages overlapping', BASE, '[[40.0, 70.0]]', '[[40.0, 70.0], [60.0, 80.0]]',
     'gps.outages_s[1][0]'),
    ('air start without bias knowledge', BASE, 'initial_bias_sigma_ug = 1000', '',
     'nav.initial_bias_sigma_ug'),
    ('air start with alignment', BASE, 'initial_bias_sigma_ug = 1000',
     'initial_bias_sigma_ug = 1000\nalignment_s = 60', 'nav.alignment_s'),
    ('air start without airspeed', BASE, 'airspeed_kt = 100\n', '', 'initial.airspeed_kt'),
    ('latitude out of range', BASE, 'lat_deg = 45.0', 'lat_deg = 95.0', 'initial.lat_deg'),
    ('altitude below the terrain', BASE, 'altitude_m = 1200', 'altitude_m = -10',
     'timeline[1].altitude_m'),
    ('ground start without alignment', GROUND, 'alignment_s = 60', '', 'nav.alignment_s'),
    ('alignment too short', GROUND, 'alignment_s = 60', 'alignment_s = 20', 'nav.alignment_s'),
    ('ground start with bias knowledge', GROUND, 'alignment_s = 60',
     'alignment_s = 60\ninitial_bias_sigma_ug = 1000', 'nav.initial_bias_sigma_ug'),
    ('command during the alignment', GROUND, 't_s = 60\nheading', 't_s = 30\nheading',
     'timeline[0].t_s'),
    ('moving ground start', GROUND, 'on_ground = true', 'on_ground = true\nairspeed_kt = 20',
     'initial.airspeed_kt'),
    ('invalid TOML', BASE, 'duration_s = 120', 'duration_s = = 120', 'not valid TOML'),
    ('unknown datasheet key', BASE, '[gps]', '[imu.sensor]\nnoise_ug = 30\n\n[gps]',
     'imu.sensor.noise_ug'),
    ('negative datasheet figure', BASE, '[gps]', '[imu.sensor]\nbias_ug = -5\n\n[gps]',
     'imu.sensor.bias_ug'),
    ('zero bias correlation time', BASE, '[gps]', '[imu.sensor]\nbias_tau_s = 0\n\n[gps]',
     'imu.sensor.bias_tau_s'),
    ('accelerometer key for a gyro', BASE, '[gps]',
     '[imu.gyro_sensor]\nnoise_density_ug_rthz = 30\n\n[gps]',
     'imu.gyro_sensor.noise_density_ug_rthz'),
    ('unknown layout', BASE, 'rate_hz = 100\n', 'rate_hz = 100\nlayout = "hexagon"\n',
     'imu.layout'),
    ('layout and accelerometers', imu_extra(SIX), 'rate_hz = 100\n',
     'rate_hz = 100\nlayout = "cube"\n', 'imu.layout'),
    ('half size for accelerometers in metres', imu_extra(SIX), 'rate_hz = 100\n',
     'rate_hz = 100\nhalf_size_m = 0.1\n', 'imu.half_size_m'),
    ('half size for a layout in metres', BASE, 'rate_hz = 100\n',
     'rate_hz = 100\nlayout = "airframe-c172"\nhalf_size_m = 0.1\n', 'imu.half_size_m'),
    ('too few accelerometers', imu_extra(SIX), '[[imu.accelerometers]]\nposition_m = [0, 0, '
     '-0.1]\naxis = [1, 1, 0]\n', '', 'imu.accelerometers'),
    ('too many accelerometers', imu_extra(triads(*TETRAHEDRON_M, (0.0, 0.0, 0.5))), '[gps]',
     '[gps]', 'imu.accelerometers'),
    ('degenerate array', imu_extra(ON_A_LINE), '[gps]', '[gps]', 'imu.accelerometers'),
    ('zero sensing axis', imu_extra(SIX), 'axis = [1, 1, 0]', 'axis = [0, 0, 0]',
     'imu.accelerometers[0].axis'),
    ('accelerometer beyond any airframe', imu_extra(SIX), 'position_m = [0, 0, -0.1]',
     'position_m = [50.0, 0, -0.1]', 'imu.accelerometers[0].position_m[0]'),
    ('position not 3 numbers', imu_extra(SIX), 'position_m = [0, 0, -0.1]',
     'position_m = [0, 0]', 'imu.accelerometers[0].position_m'),
    ('gauss-markov sigma not per axis', BASE, '[nav]',
     '[gps.gauss_markov]\nsigma_m = [3, 3]\ntau_s = [300, 300, 300]\n\n[nav]',
     'gps.gauss_markov.sigma_m'),
    ('gauss-markov negative sigma', BASE, '[nav]',
     '[gps.gauss_markov]\nsigma_m = [3, 3, -1]\ntau_s = [300, 300, 300]\n\n[nav]',
     'gps.gauss_markov.sigma_m[2]'),
    ('gauss-markov zero correlation time', BASE, '[nav]',
     '[gps.gauss_markov]\nsigma_m = [3, 3, 0]\ntau_s = [0, 300, 300]\n\n[nav]',
     'gps.gauss_markov.tau_s[0]'),
    ('gauss-markov without correlation time', BASE, '[nav]',
     '[gps.gauss_markov]\nsigma_m = [3, 3, 0]\n\n[nav]', 'gps.gauss_markov.tau_s'),
]


@pytest.mark.parametrize('case, base, old, new, key', BAD, ids=[b[0] for b in BAD])
def test_bad_input_names_file_and_key(tmp_path, case, base, old, new, key):
    assert old in base, case
    path = write(tmp_path, base.replace(old, new, 1))
    with pytest.raises(ProfileError) as e:
        load_profile(str(path))
    message = str(e.value)
    # Enough to find and fix the mistake: which file, which key.
    assert str(path) in message and key in message, message


def test_unit_suffix_mistakes_suggest_the_right_key(tmp_path):
    path = write(tmp_path, BASE.replace('alt_m = 1000.0', 'alt_ft = 3000.0'))
    with pytest.raises(ProfileError, match='expected alt_m'):
        load_profile(str(path))


def test_name_must_match_file_name(tmp_path):
    path = tmp_path / 'other.toml'
    path.write_text(BASE)
    with pytest.raises(ProfileError, match="'case' differs from the file name"):
        load_profile(str(path))


def test_unknown_bundled_name_lists_the_bundled_ones():
    with pytest.raises(ProfileError, match=DEFAULT_PROFILE):
        load_profile('no-such-profile')


# Profiles the filter cannot run (each ran into a ValueError or an AlignmentError mid-run,
# naming no file or key, before the loader knew the filter's 0.1 s epoch): (case, bundled
# profile, old text, new text, dotted key, what the message must say was expected)
BAD_FOR_THE_FILTER = [
    ('gps fixes off the epoch grid', 'f16-bank-reversals', '[gps]\nrate_hz = 10',
     '[gps]\nrate_hz = 4', 'gps.rate_hz', 'the fix interval 0.25 s'),
    ('gps faster than the epochs', 'f16-bank-reversals', '[gps]\nrate_hz = 10',
     '[gps]\nrate_hz = 20', 'gps.rate_hz', 'the fix interval 0.05 s'),
    ('gps latency beyond the history', 'f16-bank-reversals', '[gps]\nrate_hz = 10',
     '[gps]\nrate_hz = 10\nlatency_s = 8', 'gps.latency_s', '[0, 6.3] s'),
    # one 400 Hz sample past the limit: the fix then waits for a 64th epoch
    ('gps latency a sample too long', 'f16-bank-reversals', '[gps]\nrate_hz = 10',
     '[gps]\nrate_hz = 10\nlatency_s = 6.3025', 'gps.latency_s', '[0, 6.3] s'),
    ('imu interval not dividing the epoch', 'c172x-gps-outage-turns', '[imu]\n',
     '[imu]\nrate_hz = 25\n', 'imu.rate_hz', 'a multiple of 10 Hz'),
    ('ground start without a fix at t = 0', 'c172x-takeoff-pattern', '[gps]\nrate_hz = 1\n',
     '[gps]\nrate_hz = 1\noutages_s = [[0.0, 10.0]]\n', 'gps.outages_s[0][0]', 't = 0'),
]


@pytest.mark.parametrize('case, name, old, new, key, expected', BAD_FOR_THE_FILTER,
                         ids=[b[0] for b in BAD_FOR_THE_FILTER])
def test_a_profile_the_filter_cannot_run_is_refused_at_load(tmp_path, case, name, old, new,
                                                           key, expected):
    path = bundled_copy(tmp_path, name, old, new)
    with pytest.raises(ProfileError) as e:
        load_profile(str(path))
    message = str(e.value)
    # the file, the key, and what it must be to run
    assert str(path) in message and f'{key}:' in message and expected in message, message
    if key != 'gps.outages_s[0][0]':        # the limit comes from the nav configuration
        assert 'epoch_s in' in message and 'defaults.toml' in message, message


@pytest.mark.parametrize('rate_hz, latency_s', [(5, 0), (2, 0), (2.5, 0),
                                                (10, MAX_LATENCY_EPOCHS * 0.1)])
def test_gps_rates_and_latencies_the_loader_accepts_run_through_the_filter(tmp_path, rate_hz,
                                                                         latency_s):
    # c172x-climb-cruise-descent has no [gps] table (1 Hz): add one, fly 12 s of it
    path = bundled_copy(tmp_path, 'c172x-climb-cruise-descent', '[nav]',
                        f'[gps]\nrate_hz = {rate_hz}\nlatency_s = {latency_s}\n\n[nav]',
                        duration_s=12)
    profile = load_profile(str(path))
    assert nav_config(profile).epoch_s == 0.1        # the epoch MAX_LATENCY_EPOCHS counts
    run = simulate(profile, seed=4)
    res = navigate(run, nav_config(profile))
    gps, t0 = run.gps, run.start.state.t_s
    # every fix after the start's own (which the start is made of: applied again when it
    # arrives late, it would count twice) and available by the end is applied, each at its
    # own time (the filter raised ValueError for a fix off its epochs or older than its
    # history)
    due = gps[(gps['t_s'] > t0 + 1e-9) & (gps['t_avail_s'] <= profile.duration_s + 1e-9)]
    # the fixes of 12 s but those still in flight at the end: not two empty arrays compared
    assert len(due) >= (12 - latency_s) * rate_hz
    assert np.array_equal(res.innovations['t_s'], due['t_s'])
    assert res.states['t_s'][-1] == pytest.approx(profile.duration_s)
    if latency_s == 0:
        # and well: the mean NIS stays under the filter's own divergence rule (3 x 6 dof)
        assert not res.summary['diverged'] and res.summary['nis_mean'] < 18, res.summary
    else:
        # 6.3 s without a fix from the air start: the paper-grade GF-INS's attitude is
        # beyond its linear range by then (~0.016 t^1.5 / sqrt 3 rad per axis, 8 deg), so
        # its fixes are refused, not fused, and a re-alignment from fixes 6.3 s old would
        # be as uncertain once carried to now: refused too (counted), none made (one made
        # would make the fixes measured before it stale, not applied)
        assert res.summary['realignments'] == 0 and res.summary['realigns_refused'] > 0


def test_a_file_that_is_not_utf8_text_is_refused_naming_it(tmp_path):
    # a binary file given for a profile (an .mcap, say) was a UnicodeDecodeError traceback
    path = tmp_path / 'binary.toml'
    path.write_bytes(b'name = "x\xff"\n')
    with pytest.raises(ProfileError, match=r'binary.toml: not a TOML profile: byte 9 is not '
                                           r'UTF-8'):
        load_profile(str(path))


def test_an_array_and_datasheet_of_the_profile_s_own_load_in_si(tmp_path):
    text = imu_extra(triads(*TETRAHEDRON_M) + '[imu.sensor]\nnoise_density_ug_rthz = 100\n'
                     'bias_tau_s = 50\n[imu.gyro_sensor]\nbias_dph = 10\n')
    p = load_profile(str(write(tmp_path, text)))
    assert p.imu.layout is None and p.imu.half_size_m is None
    assert dict(p.imu.sensor) == {'noise_density': 100e-6 * G0, 'bias_correlation_s': 50.0}
    assert dict(p.imu.gyro_sensor) == pytest.approx({'bias_radps': math.radians(10) / 3600})
    # the tetrahedron's triads, 0.25 m out: the bundled layout's, whose L is that (all
    # values exact in binary, so the arrays are the same bits)
    array = imu_array(p.imu)
    bundled = layouts()['tetrahedron-12'].array(0.25)
    assert np.array_equal(array.r_m, bundled.r_m) and np.array_equal(array.axes, bundled.axes)


def test_axes_of_any_length_are_normalised(tmp_path):
    p = load_profile(str(write(tmp_path, imu_extra(SIX.replace('axis = [1, 1, 0]',
                                                               'axis = [3, 4, 0]', 1)))))
    # the rule: a sensing direction, scaled to unit length ([3, 4, 0] / 5)
    assert imu_array(p.imu).axes[0] == pytest.approx([0.6, 0.8, 0.0], abs=1e-15)
    # the cube written out is the bundled one (face diagonals over sqrt(2))
    p = load_profile(str(write(tmp_path, imu_extra(SIX))))
    assert np.allclose(imu_array(p.imu).axes, layouts()['cube'].n, rtol=0, atol=1e-15)


def test_a_degenerate_array_is_refused_with_what_it_cannot_see(tmp_path):
    path = write(tmp_path, imu_extra(ON_A_LINE))
    with pytest.raises(ProfileError) as e:
        load_profile(str(path))
    message = str(e.value)
    # sensors on one line cannot see a rotation about it: omega_dot x r = 0 for every r on
    # the x axis, so the least-squares inverse lacks exactly the angular acceleration about x
    assert str(path) in message and 'imu.accelerometers:' in message, message
    assert 'rank 5 < 6' in message and 'angular acceleration about [1, 0, 0]' in message, message


def test_more_accelerometers_than_a_gf_imu_message_carries_are_refused(tmp_path):
    # the loader's limit is the wire's: GF_IMU's array length
    assert MAX_ACCELEROMETERS == MAX_SENSORS
    path = write(tmp_path, imu_extra(triads(*TETRAHEDRON_M, (0.0, 0.0, 0.5))))
    with pytest.raises(ProfileError, match=r'imu.accelerometers: 15 accelerometers; expected '
                                           r'6 to 12 .*the 12 a GF_IMU message carries'):
        load_profile(str(path))


@pytest.mark.parametrize('name', list(layouts()))
def test_every_bundled_layout_loads_in_a_profile(tmp_path, name):
    layout = layouts()[name]
    size = 'half_size_m = 0.2\n' if layout.scaled else ''
    p = load_profile(str(write(tmp_path, BASE.replace(
        'rate_hz = 100\n', f'rate_hz = 100\nlayout = "{name}"\n{size}', 1))))
    assert p.imu.layout == name and p.imu.half_size_m == (0.2 if layout.scaled else None)
    array = imu_array(p.imu)
    assert 6 <= array.size <= MAX_ACCELEROMETERS
    # a layout in units of L is its unit geometry times L (the size the profile gives)
    assert np.array_equal(array.r_m, layout.r * 0.2 if layout.scaled else layout.r)


def test_the_gps_gauss_markov_error_loads_per_axis(tmp_path):
    p = load_profile(str(write(tmp_path, BASE.replace(
        '[nav]', '[gps.gauss_markov]\nsigma_m = [3, 3, 0]\ntau_s = [300, 300, 60]\n\n[nav]'))))
    gm = p.gps.gauss_markov
    assert gm.sigma_m == (3.0, 3.0, 0.0) and gm.tau_s == (300.0, 300.0, 60.0)
    assert load_profile(str(write(tmp_path, BASE, 'white'))).gps.gauss_markov is None
