"""MAVLink 2 wire format of the bench's streams: our records to frames and back, one place.

Stream -> message (the dialect: gfbench.mavlink.dialect):
  imu             GF_IMU               doubles: the filter needs every bit
  gps             HIL_GPS              degE7 / mm / cm/s: the fixes are already rounded to
                                       exactly this resolution (bench.sensors), and decoding
                                       uses the same conversions, so values are bit-identical
  truth           GF_TRUTH             the full TRUTH_DTYPE record in doubles (for scoring)
  truth/hil       HIL_STATE_QUATERNION lossy, for tools that speak MAVLink HIL (saturated
                                       rather than failing where int16 fields overflow)
  nav/state       GF_NAV_STATE         doubles
  nav/sigma       GF_NAV_SIGMA         doubles (with nav/state: the whole nav_dtype record)
  nav/innovation  GF_NAV_INNOVATION    doubles; S as its upper triangle
  nav/covariance  GF_NAV_COVARIANCE    doubles: the COVARIANCE_DTYPE record beside each state

One bus sample is a batch of whole frames of its stream. *_records() turn our records into
wire records (gfbench.mavlink.codec); the inverse functions turn them back, from frames
(decode) or from the log's JSON (codec(stream).from_json), so the bus and the log decode
alike. Each stream is its own link (Encoder): the header seq counts its frames; the
dialect messages carry a 32-bit seq of their own. See docs/mavlink.md.
"""
from dataclasses import dataclass
from functools import cache

import numpy as np

from bench.records import GPS_DTYPE, TRUTH_DTYPE
from gfbench.mavlink.codec import MalformedFrame, MessageCodec, split_frames
from gfbench.mavlink.dialect import dialect
from nav.sensor_spec import G0
from nav.states import COVARIANCE_DTYPE, INNOVATION_DTYPE, INS_KINDS, nav_dtype

MAX_SENSORS = 12                    # array length of GF_IMU.accel and of the nav bias fields
# an INS's own streams: its IMU's samples and its solution
INS_STREAMS = {'imu': 'GF_IMU', 'nav/state': 'GF_NAV_STATE', 'nav/sigma': 'GF_NAV_SIGMA',
               'nav/innovation': 'GF_NAV_INNOVATION', 'nav/covariance': 'GF_NAV_COVARIANCE'}


def ins_stream(ins, stream):
    """The name of an INS's stream (of INS_STREAMS, or 'nav/fix' of the log): the GF-INS's
    are the bare names (so logs from before the gyro INS read alike), another INS's are
    prefixed with its name: 'gyro/imu', 'gyro/nav/state'."""
    return stream if ins == 'gf' else f'{ins}/{stream}'


def nav_role(ins):
    """The bus role of an INS's nav process: 'nav' (the GF-INS's), 'nav-gyro'."""
    return 'nav' if ins == 'gf' else f'nav-{ins}'


STREAMS = {'gps': 'HIL_GPS', 'truth': 'GF_TRUTH', 'truth/hil': 'HIL_STATE_QUATERNION',
           **{ins_stream(ins, s): m for ins in INS_KINDS for s, m in INS_STREAMS.items()}}
MALFORMED_KINDS = ('garbage', 'bad_crc', 'unknown_id', 'truncated', 'unexpected', 'bad_time')
# a frame's sim time must be one the log can hold (MCAP log times: uint64 ns, < 1.8e10 s):
# 1e9 s is 31 years of flight, so an intact frame outside [0, 1e9) s is a sender's fault
MAX_T_S = 1e9
_IU = np.triu_indices(6)
_INT16 = (-32768, 32767)
_UINT16_UNKNOWN = 65535             # HIL_GPS eph, epv, cog: "unknown"


class WireError(ValueError):
    """A record cannot be represented in its MAVLink message."""


def message_id(name):
    return getattr(dialect(), f'MAVLINK_MSG_ID_{name}')


@cache
def codec(stream):
    """The MessageCodec of a stream's message."""
    d = dialect()
    return MessageCodec(d.mavlink_map[message_id(STREAMS[stream])], d.mavlink_map)


class Encoder:
    """One sending link of one stream: wire records to frames, counting its header seq."""

    def __init__(self, stream, system=1, component=1):
        self.codec, self.system, self.component = codec(stream), system, component
        self.seq = 0

    def frames(self, records):
        out = self.codec.pack(records, self.seq, self.system, self.component)
        self.seq = (self.seq + len(records)) % 256
        return out


def decode(payload, stream):
    """(wire records, header seqs, errors) of one bus sample of stream: every intact frame
    of the stream's message in it, and a MalformedFrame for each part that is not one."""
    c = codec(stream)
    frames, error = split_frames(payload)
    errors = [error] if error else []
    try:
        records, seqs = c.unpack(frames)
    except MalformedFrame:          # rare: salvage the good frames one by one
        records, seqs = c.empty(0), []
        parts = []
        for frame in frames:
            try:
                parts.append(c.unpack([frame]))
            except MalformedFrame as e:
                errors.append(e)
        if parts:
            records = np.concatenate([r for r, _ in parts])
            seqs = [s for _, (s,) in parts]
    if len(records):
        t_s = times_s(records, c)
        bad = ~valid_time(t_s)
        if bad.any():
            errors += [MalformedFrame('bad_time', f"{c.name} with sim time {t:g} s, expected "
                                      f"0 <= t < {MAX_T_S:g} s") for t in t_s[bad].tolist()]
            records, seqs = records[~bad], [q for q, b in zip(seqs, bad.tolist()) if not b]
    return records, seqs, errors


def valid_time(t_s):
    """Whether t_s (s, or an array of them) is a sim time a log can hold (not NaN)."""
    return (t_s >= 0.0) & (t_s < MAX_T_S)


def valid_json_time(value):
    """Whether a JSON document's t_s is null or a sim time a log can hold (a number, never
    a bool): control documents and acks alike."""
    return value is None or (type(value) in (int, float) and bool(valid_time(value)))


def times_s(records, c):
    """The sim times (s) of wire records of codec c: their t_s, or the HIL messages'
    time_usec."""
    return records['t_s'] if 't_s' in c.fieldnames else records['time_usec'] * 1e-6


def _padded(values, what):
    """(N, m) -> (N, MAX_SENSORS), zeros beyond m."""
    values = np.asarray(values, float)
    if values.shape[-1] > MAX_SENSORS:
        raise WireError(f"{what}: {values.shape[-1]} values, the message holds at most "
                        f"{MAX_SENSORS}")
    out = np.zeros(values.shape[:-1] + (MAX_SENSORS,))
    out[..., :values.shape[-1]] = values
    return out


def _deg_e7(rad):
    return np.round(np.degrees(rad) * 1e7)


def _rad_from_e7(n):
    # the inverse of bench.sensors._deg_e7, operation for operation: bit-identical fixes
    return np.radians(n / 1e7)


def _usec(t_s):
    return np.round(np.asarray(t_s, float) * 1e6)


def _int16(x, what, saturate):
    n = np.round(x)
    bad = (n < _INT16[0]) | (n > _INT16[1])
    if bad.any() and not saturate:
        raise WireError(f"{what} = {np.asarray(x)[bad].flat[0]:g} does not fit the message's "
                        "int16 field")
    return np.clip(n, *_INT16)


# -- imu ---------------------------------------------------------------------------------
def imu_records(seq0, t_s, A, gps_before):
    """GF_IMU records of consecutive samples seq0, seq0 + 1, ...: times (N,), outputs
    (N, m), and for each the GPS fixes the nav applies before it (N,)."""
    A = np.atleast_2d(A)
    out = codec('imu').empty(len(A))
    out['accel'] = _padded(A, 'GF_IMU.accel')
    out['t_s'], out['gps_before'], out['count'] = t_s, gps_before, A.shape[1]
    out['seq'] = np.arange(seq0, seq0 + len(A))
    return out


# -- truth -------------------------------------------------------------------------------
def _copied(out, records, names):
    """out with the fields names taken from records (same length, same-named fields)."""
    for name in names:
        out[name] = records[name]
    return out


def truth_records(seq0, truth):
    """GF_TRUTH records of TRUTH_DTYPE records, seqs from seq0."""
    out = _copied(codec('truth').empty(len(truth)), truth, TRUTH_DTYPE.names)
    out['seq'] = np.arange(seq0, seq0 + len(truth))
    return out


def truth_from(records):
    return _copied(np.zeros(len(records), TRUTH_DTYPE), records, TRUTH_DTYPE.names)


def hil_records(truth):
    """HIL_STATE_QUATERNION records of TRUTH_DTYPE records (lossy: see the table above)."""
    out = codec('truth/hil').empty(len(truth))
    out['time_usec'] = _usec(truth['t_s'])
    out['attitude_quaternion'] = truth['q_nb']
    out['rollspeed'], out['pitchspeed'], out['yawspeed'] = truth['omega_ib_b'].T
    out['lat'], out['lon'] = _deg_e7(truth['lat_rad']), _deg_e7(truth['lon_rad'])
    out['alt'] = np.round(truth['h_m'] * 1e3)
    v_cm = _int16(100.0 * truth['v_n'], 'truth velocity (cm/s)', True)
    acc_mg = _int16(1e3 * truth['f_b'] / G0, 'truth specific force (mG)', True)
    out['vx'], out['vy'], out['vz'] = v_cm.T
    out['xacc'], out['yacc'], out['zacc'] = acc_mg.T
    return out


# -- gps ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class GpsContext:
    """What a HIL_GPS frame lacks to fill GPS_DTYPE; from the run's start document."""
    imu_rate_hz: float              # fixes lie on the truth's sample grid t_k = k / rate
    latency_s: float
    sigma_lat_rad: float
    sigma_lon_rad: float
    sigma_h_m: float
    sigma_v_mps: float


def gps_records(fixes):
    """HIL_GPS records of GPS_DTYPE fixes (already at the message's resolution)."""
    out = codec('gps').empty(len(fixes))
    out['time_usec'] = _usec(fixes['t_s'])
    out['fix_type'] = 3
    out['lat'], out['lon'] = _deg_e7(fixes['lat_rad']), _deg_e7(fixes['lon_rad'])
    out['alt'] = np.round(fixes['h_m'] * 1e3)
    out['eph'] = out['epv'] = out['cog'] = _UINT16_UNKNOWN
    v = fixes['v_n']
    out['vel'] = np.minimum(np.round(100.0 * np.hypot(v[:, 0], v[:, 1])), _UINT16_UNKNOWN - 1)
    out['vn'], out['ve'], out['vd'] = _int16(100.0 * v, 'GPS velocity (cm/s)', False).T
    out['satellites_visible'] = 255
    return out


def gps_from(records, ctx: GpsContext):
    out = np.zeros(len(records), GPS_DTYPE)
    # the sample index, not time_usec / 1e6: exact for any IMU rate, as the truth defines t_s
    t_s = np.round(records['time_usec'] * 1e-6 * ctx.imu_rate_hz) / ctx.imu_rate_hz
    out['t_s'], out['t_avail_s'] = t_s, t_s + ctx.latency_s
    out['lat_rad'], out['lon_rad'] = _rad_from_e7(records['lat']), _rad_from_e7(records['lon'])
    out['h_m'] = records['alt'] / 1e3
    out['v_n'] = np.stack([records['vn'] / 1e2, records['ve'] / 1e2, records['vd'] / 1e2], -1)
    out['sigma_lat_rad'], out['sigma_lon_rad'] = ctx.sigma_lat_rad, ctx.sigma_lon_rad
    out['sigma_h_m'], out['sigma_v_mps'] = ctx.sigma_h_m, ctx.sigma_v_mps
    return out


# -- nav ---------------------------------------------------------------------------------
_STATE_FIELDS = ('t_s', 'lat_rad', 'lon_rad', 'h_m', 'v_n', 'q_nb', 'omega_ib_b')
_SIGMA_FIELDS = ('t_s', 'sigma_r', 'sigma_v', 'sigma_eps', 'sigma_omega')


def nav_records(seq0, states):
    """(GF_NAV_STATE, GF_NAV_SIGMA) records of nav_dtype records, seqs from seq0."""
    state = _copied(codec('nav/state').empty(len(states)), states, _STATE_FIELDS)
    sigma = _copied(codec('nav/sigma').empty(len(states)), states, _SIGMA_FIELDS)
    state['bias'] = _padded(states['bias'], 'GF_NAV_STATE.bias')
    sigma['sigma_bias'] = _padded(states['sigma_bias'], 'GF_NAV_SIGMA.sigma_bias')
    state['aligning'] = states['aligning']
    state['count'] = sigma['count'] = states.dtype['bias'].shape[0]
    state['seq'] = sigma['seq'] = np.arange(seq0, seq0 + len(states))
    return state, sigma


def nav_from(state, sigma):
    """nav_dtype records of matching GF_NAV_STATE and GF_NAV_SIGMA records."""
    bad = (state['seq'] != sigma['seq']) | (state['count'] != sigma['count'])
    if bad.any():
        i = int(np.argmax(bad))
        raise WireError(f"GF_NAV_SIGMA (seq {sigma['seq'][i]}, {sigma['count'][i]} sensors) does "
                        f"not belong to GF_NAV_STATE (seq {state['seq'][i]}, "
                        f"{state['count'][i]} sensors)")
    m = int(state['count'][0]) if len(state) else 0
    out = _copied(np.zeros(len(state), nav_dtype(m)), state, _STATE_FIELDS)
    _copied(out, sigma, _SIGMA_FIELDS)
    out['bias'], out['sigma_bias'] = state['bias'][:, :m], sigma['sigma_bias'][:, :m]
    out['aligning'] = state['aligning'] != 0
    return out


def covariance_records(seq0, covariances):
    """GF_NAV_COVARIANCE records of COVARIANCE_DTYPE records, seqs from seq0 (those of the
    nav states they go with)."""
    out = _copied(codec('nav/covariance').empty(len(covariances)), covariances,
                  COVARIANCE_DTYPE.names)
    out['seq'] = np.arange(seq0, seq0 + len(covariances))
    return out


def covariances_from(records):
    """COVARIANCE_DTYPE records of GF_NAV_COVARIANCE records (their seqs: records['seq'])."""
    return _copied(np.zeros(len(records), COVARIANCE_DTYPE), records, COVARIANCE_DTYPE.names)


def innovation_records(seq0, innovations):
    out = codec('nav/innovation').empty(len(innovations))
    out['t_s'], out['nu'], out['nis'] = (innovations[n] for n in ('t_s', 'nu', 'nis'))
    out['s_upper'] = innovations['S'][:, _IU[0], _IU[1]]
    out['accepted'] = innovations['accepted']
    out['seq'] = np.arange(seq0, seq0 + len(innovations))
    return out


def innovations_from(records):
    """INNOVATION_DTYPE records, S rebuilt as a full symmetric 6x6 from its upper triangle."""
    out = np.zeros(len(records), INNOVATION_DTYPE)
    out['t_s'], out['nu'], out['nis'] = records['t_s'], records['nu'], records['nis']
    out['accepted'] = records['accepted'] != 0
    out['S'][:, _IU[0], _IU[1]] = records['s_upper']
    out['S'][:, _IU[1], _IU[0]] = records['s_upper']
    return out
