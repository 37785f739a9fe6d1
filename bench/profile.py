"""Flight profiles: TOML files in human units, checked and converted to SI once, here.

Every key carries its unit in its name (lat_deg, alt_m, airspeed_kt, duration_s, ...).
Layout (bundled examples in aircraft/profiles/):

    name = "..."            must match the file name (without .toml)
    description = "..."
    aircraft = "c172x"      a model bundled with jsbsim, or aircraft/<name>/<name>.xml here
    duration_s = 900        recorded span, t = 0 .. duration_s
    sim_rate_hz = 200       optional (200); an integer multiple of imu.rate_hz

    [initial]               lat_deg, lon_deg, heading_deg (true), on_ground, alt_m:
                            air start: height above the WGS-84 ellipsoid (terrain at 0 m);
                            ground start: the runway's ellipsoid height. airspeed_kt (true):
                            required in the air, absent or 0 on the ground (parked, brakes
                            on, engine idling).
    [[timeline]]            t_s plus exactly one command: heading_deg, altitude_m (or
                            altitude_ft), airspeed_kt, throttle, bank_deg, brakes, flaps_deg;
                            see bench.autopilot for what each does on which aircraft.
    [imu]                   lever_arm_m = [x, y, z] (body axes from the CG to the IMU
                            centre, |each| <= 2 m), grade (ideal | paper | tactical: the
                            datasheets of nav/grades.toml), rate_hz (100; a whole number of
                            samples per filter epoch), and the array, either:
                            layout (cube): a bundled array (nav/layouts.toml), with
                            half_size_m (0.1), its size L, for those given in units of L;
                            or [[imu.accelerometers]]: position_m = [x, y, z] (body axes from
                            the IMU centre, |each| <= MAX_POSITION_M) and axis = [x, y, z]
                            (the sensing direction, any non-zero length: normalised), 6 to
                            MAX_ACCELEROMETERS of them (GF_IMU's array). Either way the
                            outputs must determine f_b and omega_dot (the least-squares
                            inverse exists; nav.accel_array).
    [imu.sensor]            datasheet figures in place of the grade's, nav/grades.toml's
                            keys and units: bias_ug, scale_factor_ppm, noise_density_ug_rthz,
                            bias_instability_ug, bias_tau_s (any of them)
    [imu.gyro_sensor]       the same for the gyro reference IMU's gyros, in place of its gyro
                            grade's: bias_dph, scale_factor_ppm, noise_density_dps_rthz,
                            bias_instability_dph, bias_tau_s
    [gps]                   rate_hz (1; a whole number of filter epochs per fix), latency_s
                            (0; at most MAX_LATENCY_EPOCHS filter epochs),
                            outages_s = [[start, end], ...] (none). A ground start needs a
                            fix at t = 0; an air start begins at its first fix.
    [gps.gauss_markov]      a time-correlated position error on top of the white one: per
                            axis [north, east, down], sigma_m (>= 0) and tau_s (> 0), the
                            steady-state 1 sigma and correlation time of a first-order
                            Gauss-Markov process (none: white errors only)
    [nav]                   ground start: alignment_s (>= 30, parked all along, no commands
                            before it); air start: initial_bias_sigma_ug (the filter's initial
                            accelerometer bias knowledge, 1 sigma, micro-g); either:
                            the airframe's sideslip, where not the filter default's
                            (nav/defaults.toml): lateral_velocity_sigma_mps,
                            lateral_velocity_side_force_s, lateral_velocity_side_force_trim_s.

The filter epoch (epoch_s) is nav/defaults.toml's, the configuration every run uses.
Bad input raises ProfileError naming the file, the dotted key and what was expected.
"""
import math
from dataclasses import dataclass, replace
from pathlib import Path

from aircraft import PROFILE_DIR
from bench.airframes import aircraft_path, airframe
from bench.sensors import imu_array
from bench.units import DEG, FT, KT, UG
from nav.accel_array import layouts, read_accelerometers, read_vector
from nav.config import DEFAULTS_FILE, HISTORY_EPOCHS, load_config, whole_ratio
from nav.sensor_spec import ACCEL_KEYS, GYRO_KEYS, datasheet, grades
from nav.tomlconfig import Table, parse_toml

DEFAULT_PROFILE = 'c172x-takeoff-pattern'
GRADES = tuple(grades())          # the datasheets of nav/grades.toml
MIN_ALIGNMENT_S = 30.0
MAX_LEVER_ARM_M = 2.0   # further from the CG is likelier a typo than an installation
# an accelerometer further from the IMU centre than an airliner's wing tip is a typo
MAX_POSITION_M = 40.0
# the accelerometers a GF_IMU message carries (gfbench.mavlink.wire.MAX_SENSORS, its
# dialect's array length; bench/ may not import gfbench, a test ties the two)
MAX_ACCELEROMETERS = 12
MIN_ACCELEROMETERS = 6  # f_b and omega_dot: six unknowns
# nav.filter applies a late fix at its own time from its history of epochs: the current
# one and those back (tests/test_profile.py runs a fix exactly this late)
MAX_LATENCY_EPOCHS = HISTORY_EPOCHS - 1

# TOML timeline key -> (Command.kind, factor to SI)
TIMELINE_KEYS = {
    'heading_deg': ('heading', DEG),
    'altitude_m': ('altitude', 1.0),
    'altitude_ft': ('altitude', FT),
    'airspeed_kt': ('airspeed', KT),
    'throttle': ('throttle', 1.0),
    'bank_deg': ('bank', DEG),
    'brakes': ('brakes', 1.0),
    'flaps_deg': ('flaps', DEG),
}


class ProfileError(ValueError):
    pass


@dataclass(frozen=True)
class InitialState:
    lat_rad: float
    lon_rad: float
    alt_m: float            # air start: height above the WGS-84 ellipsoid;
                            # ground start: terrain elevation (ellipsoid height) of the runway
    on_ground: bool
    airspeed_mps: float     # 0 on the ground
    heading_rad: float


@dataclass(frozen=True)
class Command:              # one timeline entry; value in SI (rad, m, m/s, 0..1)
    t_s: float
    kind: str
    value: float


Vector = tuple[float, float, float]


@dataclass(frozen=True)
class ImuSpec:
    half_size_m: float | None = 0.1     # L of a layout given in units of it; else None
    lever_arm_m: Vector = (0.0, 0.0, 0.0)
    grade: str = 'paper'
    rate_hz: float = 100.0
    layout: str | None = 'cube'         # a bundled array (nav.accel_array.layouts), or None:
    accelerometers: tuple[tuple[Vector, Vector], ...] = ()  # these (position m, unit axis)
    sensor: tuple[tuple[str, float], ...] = ()       # SensorSpec figures (SI) in the grade's place
    gyro_sensor: tuple[tuple[str, float], ...] = ()  # GyroSpec figures (SI), the same for gyros


@dataclass(frozen=True)
class GaussMarkovSpec:
    """A first-order Gauss-Markov error per axis (north, east, down)."""
    sigma_m: Vector             # steady-state 1 sigma
    tau_s: Vector               # correlation time


@dataclass(frozen=True)
class GpsSpec:
    rate_hz: float = 1.0
    latency_s: float = 0.0
    outages_s: tuple[tuple[float, float], ...] = ()
    gauss_markov: GaussMarkovSpec | None = None     # the position error's correlated part


# a profile's [nav] keys for its airframe's sideslip (NavConfig's fields of the same names):
# what each is expected to be, and its test
_AIRFRAME = {
    'lateral_velocity_sigma_mps': ("the fixed-wing sideslip pseudo-measurement's 1 sigma in "
                                   "m/s, > 0", lambda x: x > 0),
    'lateral_velocity_side_force_s': ("the sideslip per lateral specific force in s (m/s per "
                                      "m/s^2), >= 0", lambda x: x >= 0),
    'lateral_velocity_side_force_trim_s': ("the side force's trim averaging time in s, >= 0 "
                                           "(0: no trim)", lambda x: x >= 0)}
AIRFRAME_KEYS = tuple(_AIRFRAME)


@dataclass(frozen=True)
class NavSpec:
    alignment_s: float | None = None              # ground start: parked alignment at power-up
    initial_bias_sigma_mps2: float | None = None  # air start: initial accelerometer bias 1 sigma
    lateral_velocity_sigma_mps: float | None = None  # the airframe's sideslip, if not the default
    lateral_velocity_side_force_s: float | None = None       # its side force's (s), likewise
    lateral_velocity_side_force_trim_s: float | None = None  # that force's trim time (s)

    def airframe(self):
        """The NavConfig fields (SI) of the airframe's sideslip this [nav] states."""
        return {key: getattr(self, key) for key in AIRFRAME_KEYS
                if getattr(self, key) is not None}


@dataclass(frozen=True)
class Profile:
    name: str
    description: str
    path: str               # absolute path of the TOML
    text: str               # full TOML text, recorded in logs
    aircraft: str
    duration_s: float
    sim_rate_hz: float
    initial: InitialState
    timeline: tuple[Command, ...]
    imu: ImuSpec
    gps: GpsSpec
    nav: NavSpec


def load_profile(name_or_path):
    """A bundled profile by name (aircraft/profiles/<name>.toml) or a TOML file anywhere."""
    path = Path(name_or_path)
    if path.suffix != '.toml' and len(path.parts) == 1:
        path = PROFILE_DIR / f'{name_or_path}.toml'
        if not path.is_file():
            names = ', '.join(p.stem for p in sorted(PROFILE_DIR.glob('*.toml')))
            raise ProfileError(f"{path}: no bundled profile {name_or_path!r}; expected one of "
                               f"{names}, or a path to a .toml file")
    path = path.resolve()
    try:
        text = path.read_text(encoding='utf-8')
    except OSError as e:
        raise ProfileError(f"{path}: cannot read the profile: {e.strerror}") from None
    except UnicodeDecodeError as e:
        raise ProfileError(f"{path}: not a TOML profile: byte {e.start} is not UTF-8 "
                           "(TOML files are UTF-8 text)") from None
    return parse_profile(text, path)


def parse_profile(text, path):
    """A Profile from TOML text; `path` names it in messages and must end in <name>.toml
    (a profile received over the bus keeps the path it was loaded from)."""
    path = Path(path)
    return _parse(path, text, parse_toml(text, path, ProfileError))


def list_profiles():
    """(name, description, path) of every bundled profile, sorted by name."""
    profiles = [load_profile(p) for p in sorted(PROFILE_DIR.glob('*.toml'))]
    return [(p.name, p.description, p.path) for p in profiles]


def _nonblank(text):
    return bool(text.strip())


def _parse(path, text, data):
    top = Table(data, path, ('name', 'description', 'aircraft', 'duration_s', 'sim_rate_hz',
                             'initial', 'timeline', 'imu', 'gps', 'nav'), error=ProfileError)
    name = top.get('name', str, 'the profile name (the file name without .toml)', _nonblank)
    if name != path.stem:
        top.fail('name', f"{name!r} differs from the file name; expected {path.stem!r}")
    description = top.get('description', str, 'a one-line description', _nonblank)
    aircraft = top.get('aircraft', str, 'a JSBSim aircraft name', _nonblank)
    if aircraft_path(aircraft) is None:
        top.fail('aircraft', f"unknown aircraft {aircraft!r}; expected a model bundled with "
                             "jsbsim (e.g. c172x, c310, f16) or a folder "
                             f"aircraft/{aircraft}/{aircraft}.xml in this project")
    epoch_s = load_config().epoch_s
    imu = _imu(top.table('imu', ('half_size_m', 'lever_arm_m', 'grade', 'rate_hz', 'layout',
                                 'accelerometers', 'sensor', 'gyro_sensor'), {}), epoch_s)
    sim_rate = top.get('sim_rate_hz', float, 'a rate in Hz, an integer multiple of imu.rate_hz',
                       lambda x: whole_ratio(x, imu.rate_hz) is not None, default=200.0)
    duration = top.get('duration_s', float, 'a positive duration in s, a whole number of IMU '
                       'samples', lambda x: whole_ratio(x * imu.rate_hz, 1) is not None)
    initial = _initial(top.table('initial', ('lat_deg', 'lon_deg', 'alt_m', 'on_ground',
                                             'airspeed_kt', 'heading_deg')))
    nav = _nav(top.table('nav', ('alignment_s', 'initial_bias_sigma_ug', *AIRFRAME_KEYS), {}),
               initial.on_ground, duration)
    gps = _gps(top.table('gps', ('rate_hz', 'latency_s', 'outages_s', 'gauss_markov'), {}),
               epoch_s, duration, initial.on_ground)
    timeline = _timeline(top, aircraft, initial, nav, duration)
    return Profile(name, description, str(path), text, aircraft, duration, sim_rate, initial,
                   timeline, imu, gps, nav)


def _initial(t):
    lat = t.get('lat_deg', float, 'a latitude in (-90, 90) deg', lambda x: -90 < x < 90)
    lon = t.get('lon_deg', float, 'a longitude in [-180, 180] deg', lambda x: -180 <= x <= 180)
    alt = t.get('alt_m', float, 'an ellipsoid height in [-500, 20000] m',
                lambda x: -500 <= x <= 20000)
    on_ground = t.get('on_ground', bool, 'true (parked on a runway) or false (air start)')
    heading = t.get('heading_deg', float, 'a true heading in [0, 360) deg',
                    lambda x: 0 <= x < 360)
    if on_ground:
        airspeed = t.get('airspeed_kt', float, '0 (or nothing): a ground start is parked',
                         lambda x: x == 0, default=0.0)
    else:
        airspeed = t.get('airspeed_kt', float, 'a positive true airspeed in kt for an air start',
                         lambda x: x > 0)
    return InitialState(lat * DEG, lon * DEG, alt, on_ground, airspeed * KT, heading * DEG)


def _imu(t, epoch_s):
    arm = t.get('lever_arm_m', list, 'an array of 3 numbers [x, y, z] in m',
                lambda x: len(x) == 3, default=[0.0, 0.0, 0.0])
    arm = tuple(t.check(f'lever_arm_m[{i}]', x, float, f'a body-axis offset from the CG within '
                        f'+-{MAX_LEVER_ARM_M:g} m', lambda x: abs(x) <= MAX_LEVER_ARM_M)
                for i, x in enumerate(arm))
    grade = t.get('grade', str, f"one of {', '.join(GRADES)}", lambda x: x in GRADES,
                  default='paper')
    rate = t.get('rate_hz', float, 'a positive rate in Hz', lambda x: x > 0, default=100.0)
    # the filter's own test (nav.control.EpochBlocks)
    if whole_ratio(epoch_s, 1 / rate) is None:
        t.fail('rate_hz', f"{rate:g} Hz: the filter integrates whole samples per epoch, and "
                          f"its {epoch_s:g} s epoch (epoch_s in {DEFAULTS_FILE}) is not a whole "
                          f"number of {1 / rate:g} s intervals; expected a multiple of "
                          f"{1 / epoch_s:g} Hz")
    sensor = datasheet(t.table('sensor', ACCEL_KEYS, {}), ACCEL_KEYS)
    gyro = datasheet(t.table('gyro_sensor', GYRO_KEYS, {}), GYRO_KEYS)
    spec = ImuSpec(None, arm, grade, rate, None, (), tuple(sensor.items()), tuple(gyro.items()))
    return _array(t, spec)


def _array(t, spec):
    """spec with the [imu] table t's accelerometer array, checked as the filter needs it."""
    if 'accelerometers' in t.data:
        t.refuse('layout', 'the array is [[imu.accelerometers]]; expected one or the other')
        t.refuse('half_size_m', '[[imu.accelerometers]] are placed in metres (position_m); '
                                'half_size_m sizes a bundled layout')
        entries = t.tables('accelerometers', ('position_m', 'axis'),
                           'a table with position_m and axis')
        r, n = read_accelerometers(entries, 'position_m', MAX_POSITION_M)
        spec = replace(spec, layout=None, accelerometers=tuple(
            (tuple(p), tuple(a)) for p, a in zip(r.tolist(), n.tolist())))
        where, count = 'accelerometers', len(r)
    else:
        bundled = layouts()
        name = t.get('layout', str, f"a bundled array, one of {', '.join(bundled)}",
                     lambda x: x in bundled, default='cube')
        layout = bundled[name]
        if layout.scaled:
            L = t.get('half_size_m', float, f'a positive size L in m (the {name} layout is '
                      'in units of it)', lambda x: x > 0, default=0.1)
        else:
            t.refuse('half_size_m', f'the {name} layout is placed in metres; half_size_m '
                                    'sizes a layout given in units of L')
            L = None
        spec = replace(spec, half_size_m=L, layout=name)
        where, count = 'layout', layout.size
    if not MIN_ACCELEROMETERS <= count <= MAX_ACCELEROMETERS:
        t.fail(where, f"{count} accelerometers; expected {MIN_ACCELEROMETERS} to "
                      f"{MAX_ACCELEROMETERS} ({MIN_ACCELEROMETERS} unknowns, f_b and "
                      f"omega_dot; at most the {MAX_ACCELEROMETERS} a GF_IMU message carries)")
    try:
        imu_array(spec)
    except ValueError as e:
        t.fail(where, str(e))
    return spec


def _gps(t, epoch_s, duration, on_ground):
    # a fix whose interval is whole epochs is on an IMU sample too: the epoch is whole samples
    rate = t.get('rate_hz', float, 'a positive rate in Hz', lambda x: x > 0, default=1.0)
    if whole_ratio(1 / rate, epoch_s) is None:
        t.fail('rate_hz', f"{rate:g} Hz: the filter takes a fix at the end of an epoch, and "
                          f"the fix interval {1 / rate:g} s is not a whole number of its "
                          f"{epoch_s:g} s epochs (epoch_s in {DEFAULTS_FILE}); expected "
                          f"{1 / epoch_s:g} Hz divided by a whole number (e.g. "
                          f"{', '.join(f'{1 / (n * epoch_s):g}' for n in (1, 2, 5, 10))} Hz)")
    latency = t.get('latency_s', float, 'a latency in s, >= 0 and shorter than the flight',
                    lambda x: 0 <= x < duration, default=0.0)
    max_latency = MAX_LATENCY_EPOCHS * epoch_s
    if latency > max_latency + 1e-9:
        t.fail('latency_s', f"{latency:g} s: the filter applies a late fix at its own time "
                            f"only within its last {MAX_LATENCY_EPOCHS} epochs of {epoch_s:g} s "
                            f"(epoch_s in {DEFAULTS_FILE}); expected a latency in "
                            f"[0, {max_latency:g}] s")
    raw = t.get('outages_s', list, 'an array of [start, end] pairs in s', default=[])
    outages, end_before = [], 0.0
    for i, pair in enumerate(raw):
        key = f'outages_s[{i}]'
        pair = t.check(key, pair, list, 'a [start, end] pair in s', lambda x: len(x) == 2)
        start = t.check(f'{key}[0]', pair[0], float, f'a start in [{end_before:g}, '
                        f'{duration:g}) s: inside the flight, after the previous outage',
                        lambda x: end_before <= x < duration)
        if on_ground and start == 0:
            # the filter aligns from its first fix, so the alignment would run on into the
            # timeline, which may move the aircraft from nav.alignment_s on
            t.fail(f'{key}[0]', "an outage from t = 0 leaves the ground start without a fix "
                                "at t = 0, where its parked alignment (nav.alignment_s) "
                                "begins; expected a start > 0 s")
        end = t.check(f'{key}[1]', pair[1], float, f'an end in ({start:g}, {duration:g}] s',
                      lambda x: start < x <= duration)
        outages.append((start, end))
        end_before = end
    return GpsSpec(rate, latency, tuple(outages), _gauss_markov(t))


def _gauss_markov(gps):
    if 'gauss_markov' not in gps.data:
        return None
    t = gps.table('gauss_markov', ('sigma_m', 'tau_s'))
    axes = 'per axis [north, east, down]'
    sigma = read_vector(t, 'sigma_m', f'the steady-state 1 sigma in m, >= 0, {axes}',
                        lambda x: x >= 0)
    tau = read_vector(t, 'tau_s', f'the correlation time in s, > 0, {axes}', lambda x: x > 0)
    return GaussMarkovSpec(sigma, tau)


def _nav(t, on_ground, duration):
    lateral = {key: t.get(key, float, expected, ok, default=None)
               for key, (expected, ok) in _AIRFRAME.items()}
    if on_ground:
        t.refuse('initial_bias_sigma_ug', 'a ground start estimates the biases during its '
                                          'alignment; expected alignment_s only')
        alignment = t.get('alignment_s', float, f'the parked alignment in s, in '
                          f'[{MIN_ALIGNMENT_S:g}, {duration:g}] (required for a ground start)',
                          lambda x: MIN_ALIGNMENT_S <= x <= duration)
        return NavSpec(alignment_s=alignment, **lateral)
    t.refuse('alignment_s', 'an air start has no parked alignment; expected '
                            'initial_bias_sigma_ug')
    bias = t.get('initial_bias_sigma_ug', float, "the filter's initial accelerometer bias "
                 "knowledge (1 sigma) in micro-g, > 0 (required for an air start)",
                 lambda x: x > 0)
    return NavSpec(initial_bias_sigma_mps2=bias * UG, **lateral)


def _timeline(top, aircraft, initial, nav, duration):
    af = airframe(aircraft)
    supported = [k for k, (kind, _) in TIMELINE_KEYS.items() if kind in af.commands]
    terrain_m = initial.alt_m if initial.on_ground else 0.0
    limits = {  # kind -> (check on the SI value, what is expected)
        'heading': (lambda x: 0 <= x < 2 * math.pi, 'a true heading in [0, 360) deg'),
        'altitude': (lambda x: terrain_m < x <= 15000, f'an ellipsoid height above the terrain '
                                                       f'({terrain_m:g} m), <= 15000 m'),
        'airspeed': (lambda x: x > 0, 'a positive true airspeed'),
        'throttle': (lambda x: 0 <= x <= 1, 'a throttle setting in [0, 1]'),
        'bank': (lambda x: abs(x) < math.pi / 2, 'a bank angle in (-90, 90) deg'),
        'brakes': (lambda x: 0 <= x <= 1, 'a brake setting in [0, 1]'),
        'flaps': (lambda x: 0 <= x <= af.flaps_max_deg * DEG * (1 + 1e-12),
                  f'a flap angle in [0, {af.flaps_max_deg:g}] deg'),
    }
    commands, t_before = [], 0.0
    for t in top.tables('timeline', ('t_s', *TIMELINE_KEYS), 'a table with t_s and one command'):
        keys = [k for k in t.data if k != 't_s']
        if len(keys) != 1:
            found = f"{len(keys)} commands ({', '.join(keys)})" if keys else 'no command'
            t.fail('', f"{found}; expected t_s plus exactly one of {', '.join(supported)}")
        key = keys[0]
        kind, factor = TIMELINE_KEYS[key]
        if kind not in af.commands:
            t.fail(key, f"the {aircraft} cannot execute {kind} commands; expected one of "
                        f"{', '.join(supported)}")
        ok, expected = limits[kind]
        value = t.get(key, float, expected, lambda x: ok(x * factor)) * factor
        t_s = t.get('t_s', float, f'a time in [{t_before:g}, {duration:g}] s (in order, within '
                    'the flight)', lambda x: t_before <= x <= duration)
        if nav.alignment_s is not None and t_s < nav.alignment_s:
            t.fail('t_s', f"{t_s:g} s is inside the parked alignment; expected >= "
                          f"nav.alignment_s = {nav.alignment_s:g} s")
        commands.append(Command(t_s, kind, value))
        t_before = t_s
    return tuple(commands)
