"""MAVLink 2 wire format of the bench's streams: our records to frames and back, one place.

Stream -> message (see mavdialect for the dialect):
  imu             GF_IMU               doubles: the filter needs every bit
  gps             HIL_GPS              degE7 / mm / cm/s: the fixes are already rounded to
                                       exactly this resolution (bench.sensors), and decode
                                       uses the same conversions, so values are bit-identical
  truth           GF_TRUTH             the full TRUTH_DTYPE record in doubles (for scoring)
  truth/hil       HIL_STATE_QUATERNION lossy, for tools that speak MAVLink HIL (saturated
                                       rather than failing where int16 fields overflow)
  nav/state       GF_NAV_STATE         doubles
  nav/sigma       GF_NAV_SIGMA         doubles (with nav/state: the whole nav_dtype record)
  nav/innovation  GF_NAV_INNOVATION    doubles; S as its upper triangle

Decoders take any object with the message's fields as attributes: a parsed MAVLink message,
or the JSON fields of a recorded one (mcaplog), so the bus and the log decode the same way.
Each stream is its own MAVLink link (Link): the header seq counts that stream's frames,
which is the sequence number of HIL_GPS / HIL_STATE_QUATERNION; the dialect messages carry
a 32-bit seq of their own.
"""
from dataclasses import dataclass

import numpy as np

from bench.sensors import GPS_DTYPE
from bench.truth import TRUTH_DTYPE
from nav.filter import INNOVATION_DTYPE, nav_dtype
from nav.sensor_spec import G0

from .mavdialect import dialect

MAX_SENSORS = 12                    # array length of GF_IMU.accel and of the nav bias fields
STREAMS = {'imu': 'GF_IMU', 'gps': 'HIL_GPS', 'truth': 'GF_TRUTH',
           'truth/hil': 'HIL_STATE_QUATERNION', 'nav/state': 'GF_NAV_STATE',
           'nav/sigma': 'GF_NAV_SIGMA', 'nav/innovation': 'GF_NAV_INNOVATION'}
MALFORMED_KINDS = ('garbage', 'bad_crc', 'unknown_id', 'truncated', 'unexpected')
_MAGIC_V2, _MIN_FRAME, _SIGNED, _SIGNATURE = 0xFD, 12, 0x01, 13   # MAVLink 2 framing
_IU = np.triu_indices(6)
_INT16 = (-32768, 32767)


class WireError(ValueError):
    """A record cannot be represented in its MAVLink message."""


class MalformedFrame(ValueError):
    def __init__(self, kind, detail):
        super().__init__(f"{kind}: {detail}")
        self.kind, self.detail = kind, detail


def message_id(name):
    return getattr(dialect(), f'MAVLINK_MSG_ID_{name}')


class Link:
    """One sending link: packs messages into frames, counting its header seq."""

    def __init__(self, system=1, component=1):
        self._mav = dialect().MAVLink(None, srcSystem=system, srcComponent=component)

    def frame(self, msg):
        buf = msg.pack(self._mav)
        self._mav.seq = (self._mav.seq + 1) % 256      # pack() leaves counting to send()
        return bytes(buf)


class FrameDecoder:
    """One bus sample must be exactly one MAVLink 2 frame of the stream's message; anything
    else raises MalformedFrame. Each sample is framed already (a zenoh payload), so there
    is no byte stream to resynchronise (what pymavlink's robust_parsing is for): the
    frame's length is checked here, then pymavlink's MAVLink.decode checks the CRC (with
    the message's CRC_EXTRA) and unpacks it."""

    def __init__(self):
        d = dialect()
        self._mav = d.MAVLink(None)
        self._unknown, self._error = d.MAVLink_unknown, d.MAVError

    def decode(self, payload, expect_id):
        n = len(payload)
        if n < _MIN_FRAME or payload[0] != _MAGIC_V2:
            if not n or payload[0] == _MAGIC_V2:
                raise MalformedFrame('truncated', f"{n} bytes, shorter than any MAVLink 2 frame")
            raise MalformedFrame('garbage', f"{n} bytes, not a MAVLink 2 frame")
        if payload[2] & ~_SIGNED:
            raise MalformedFrame('garbage', f"unknown incompat_flags 0x{payload[2]:02x}")
        size = _MIN_FRAME + payload[1] + (_SIGNATURE if payload[2] & _SIGNED else 0)
        if n != size:
            kind = 'truncated' if n < size else 'garbage'
            raise MalformedFrame(kind, f"{n} bytes where the header announces a {size}-byte frame")
        try:
            msg = self._mav.decode(bytearray(payload))
        except self._error as e:
            kind = 'bad_crc' if 'CRC' in e.message else 'garbage'
            raise MalformedFrame(kind, e.message) from None
        if isinstance(msg, self._unknown):
            raise MalformedFrame('unknown_id', f"{msg.get_type()} is not in the gfbench dialect")
        if msg.get_msgId() != expect_id:
            raise MalformedFrame('unexpected', f"{msg.get_type()} where {_name_of(expect_id)} "
                                               "was expected")
        return msg


def frame_size(buf, offset=0):
    """The size of the MAVLink 2 frame starting at buf[offset], from its header; MalformedFrame
    if no whole header is there or it is no MAVLink 2 header."""
    n = len(buf) - offset
    if n < 3 or buf[offset] != _MAGIC_V2:
        if n > 0 and buf[offset] != _MAGIC_V2:
            raise MalformedFrame('garbage', f"{n} bytes, not a MAVLink 2 frame")
        raise MalformedFrame('truncated', f"{n} bytes, shorter than any MAVLink 2 frame")
    flags = buf[offset + 2]
    if flags & ~_SIGNED:
        raise MalformedFrame('garbage', f"unknown incompat_flags 0x{flags:02x}")
    return _MIN_FRAME + buf[offset + 1] + (_SIGNATURE if flags & _SIGNED else 0)


def split_frames(payload):
    """A bus sample holds one or more whole MAVLink 2 frames back to back (a batch, as on a
    serial link); (frames, error): the frames as bytes, and a MalformedFrame for whatever
    follows the last good frame boundary (None if nothing does). Bytes after a bad header
    cannot be resynchronised reliably inside one sample, so they are all one error."""
    frames, i, n = [], 0, len(payload)
    while i < n:
        try:
            size = frame_size(payload, i)
        except MalformedFrame as e:
            return frames, e
        if i + size > n:
            return frames, MalformedFrame('truncated', f"{n - i} bytes where the header "
                                                       f"announces a {size}-byte frame")
        frames.append(bytes(payload[i:i + size]))
        i += size
    if not frames:
        return frames, MalformedFrame('truncated', "0 bytes, shorter than any MAVLink 2 frame")
    return frames, None


def _name_of(msg_id):
    cls = dialect().mavlink_map.get(msg_id)
    return cls.msgname if cls else f"message id {msg_id}"


def _padded(values, n_max, what):
    values = np.asarray(values, dtype=float).tolist()
    if len(values) > n_max:
        raise WireError(f"{what}: {len(values)} values, the message holds at most {n_max}")
    return values + [0.0] * (n_max - len(values))


def _deg_e7(rad):
    return int(round(float(np.degrees(rad)) * 1e7))


def _rad_from_e7(n):
    # the inverse of bench.sensors._deg_e7, operation for operation: bit-identical fixes
    return float(np.radians(n / 1e7))


def _int16(x, what, saturate):
    n = int(round(x))
    if _INT16[0] <= n <= _INT16[1]:
        return n
    if saturate:
        return min(max(n, _INT16[0]), _INT16[1])
    raise WireError(f"{what} = {x:g} does not fit the message's int16 field")


# -- imu ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class ImuSample:
    t_s: float
    seq: int
    gps_before: int                 # GPS fixes the nav applies before this sample
    A: np.ndarray                   # (m,) accelerometer outputs (m/s^2)


def imu_message(seq, t_s, A, gps_before):
    return dialect().MAVLink_gf_imu_message(float(t_s), seq, gps_before, len(A),
                                            _padded(A, MAX_SENSORS, 'GF_IMU.accel'))


def imu_sample(m):
    return ImuSample(m.t_s, m.seq, m.gps_before, np.array(m.accel[:m.count]))


# -- truth -------------------------------------------------------------------------------
def truth_messages(seq, rec):
    """(GF_TRUTH, HIL_STATE_QUATERNION) of a TRUTH_DTYPE record."""
    d = dialect()
    full = d.MAVLink_gf_truth_message(
        float(rec['t_s']), seq, float(rec['lat_rad']), float(rec['lon_rad']), float(rec['h_m']),
        rec['v_n'].tolist(), rec['q_nb'].tolist(), rec['omega_ib_b'].tolist(),
        rec['omega_dot_ib_b'].tolist(), rec['f_b'].tolist(), int(rec['on_ground']))
    v_cm = [_int16(100.0 * v, 'truth velocity (cm/s)', True) for v in rec['v_n']]
    acc_mg = [_int16(1e3 * f / G0, 'truth specific force (mG)', True) for f in rec['f_b']]
    w = rec['omega_ib_b'].tolist()
    hil = d.MAVLink_hil_state_quaternion_message(
        _usec(rec['t_s']), rec['q_nb'].tolist(), w[0], w[1], w[2], _deg_e7(rec['lat_rad']),
        _deg_e7(rec['lon_rad']), int(round(float(rec['h_m']) * 1e3)), *v_cm, 0, 0, *acc_mg)
    return full, hil


def truth_record(m):
    rec = np.zeros((), TRUTH_DTYPE)
    for name in TRUTH_DTYPE.names:
        rec[name] = getattr(m, name)
    return rec


def _usec(t_s):
    return int(round(float(t_s) * 1e6))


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


def gps_message(fix):
    v_cm = [_int16(100.0 * v, 'GPS velocity (cm/s)', False) for v in fix['v_n']]
    return dialect().MAVLink_hil_gps_message(
        _usec(fix['t_s']), 3, _deg_e7(fix['lat_rad']), _deg_e7(fix['lon_rad']),
        int(round(float(fix['h_m']) * 1e3)), 65535, 65535,
        min(int(round(100.0 * float(np.hypot(*fix['v_n'][:2])))), 65534), *v_cm, 65535, 255)


def gps_fix(m, ctx: GpsContext):
    rec = np.zeros((), GPS_DTYPE)
    # the sample index, not time_usec / 1e6: exact for any IMU rate, as the truth defines t_s
    t_s = round(m.time_usec * 1e-6 * ctx.imu_rate_hz) / ctx.imu_rate_hz
    rec['t_s'], rec['t_avail_s'] = t_s, t_s + ctx.latency_s
    rec['lat_rad'], rec['lon_rad'] = _rad_from_e7(m.lat), _rad_from_e7(m.lon)
    rec['h_m'] = m.alt / 1e3
    rec['v_n'] = (m.vn / 1e2, m.ve / 1e2, m.vd / 1e2)
    rec['sigma_lat_rad'], rec['sigma_lon_rad'] = ctx.sigma_lat_rad, ctx.sigma_lon_rad
    rec['sigma_h_m'], rec['sigma_v_mps'] = ctx.sigma_h_m, ctx.sigma_v_mps
    return rec


# -- nav ---------------------------------------------------------------------------------
def nav_messages(seq, rec):
    """(GF_NAV_STATE, GF_NAV_SIGMA) of a nav_dtype record."""
    d = dialect()
    m = len(rec['bias'])
    state = d.MAVLink_gf_nav_state_message(
        float(rec['t_s']), seq, float(rec['lat_rad']), float(rec['lon_rad']), float(rec['h_m']),
        rec['v_n'].tolist(), rec['q_nb'].tolist(), rec['omega_ib_b'].tolist(), m,
        _padded(rec['bias'], MAX_SENSORS, 'GF_NAV_STATE.bias'), int(rec['aligning']))
    sigma = d.MAVLink_gf_nav_sigma_message(
        float(rec['t_s']), seq, rec['sigma_r'].tolist(), rec['sigma_v'].tolist(),
        rec['sigma_eps'].tolist(), rec['sigma_omega'].tolist(), m,
        _padded(rec['sigma_bias'], MAX_SENSORS, 'GF_NAV_SIGMA.sigma_bias'))
    return state, sigma


def nav_record(state, sigma):
    if state.seq != sigma.seq or state.count != sigma.count:
        raise WireError(f"GF_NAV_SIGMA (seq {sigma.seq}, {sigma.count} sensors) does not belong "
                        f"to GF_NAV_STATE (seq {state.seq}, {state.count} sensors)")
    m = state.count
    rec = np.zeros((), nav_dtype(m))
    for name in ('t_s', 'lat_rad', 'lon_rad', 'h_m', 'v_n', 'q_nb', 'omega_ib_b'):
        rec[name] = getattr(state, name)
    rec['bias'] = state.bias[:m]
    rec['aligning'] = bool(state.aligning)
    for name in ('sigma_r', 'sigma_v', 'sigma_eps', 'sigma_omega'):
        rec[name] = getattr(sigma, name)
    rec['sigma_bias'] = sigma.sigma_bias[:m]
    return rec


def innovation_message(seq, rec):
    return dialect().MAVLink_gf_nav_innovation_message(
        float(rec['t_s']), seq, rec['nu'].tolist(), rec['S'][_IU].tolist(), float(rec['nis']),
        int(rec['accepted']))


def innovation_record(m):
    """INNOVATION_DTYPE record, S rebuilt as a full symmetric 6x6 from its upper triangle."""
    rec = np.zeros((), INNOVATION_DTYPE)
    rec['t_s'], rec['nu'], rec['nis'], rec['accepted'] = m.t_s, m.nu, m.nis, bool(m.accepted)
    S = np.zeros((6, 6))
    S[_IU] = m.s_upper
    S.T[_IU] = m.s_upper
    rec['S'] = S
    return rec
