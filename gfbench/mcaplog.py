"""The run log: one MCAP file per run, written by the recorder, read back by read_run().

Layout (zstd chunks; every message's log and publish time = its sim time, in ns):
  topic = the bus key below gfbench/<run-id>/ (imu, gps, truth, truth/hil, nav/state,
          nav/sigma, nav/innovation, control, ack/<role>): every sample that crossed the
          bus, MAVLink decoded into JSON (its fields, named as in the dialect) with a
          jsonschema schema titled mavlink.<MESSAGE>; control documents and acks as JSON
  truth/fix, gps/fix, nav/fix   foxglove.LocationFix, so Foxglove's map shows the three tracks
  bus/malformed                 every sample skipped as malformed: its key, kind and bytes
  bus/summary                   the recorder's counts at the end (also metadata gfbench.bus)
  metadata gfbench.run          the start document: profile text, seed, grade, filter, versions

JSON numbers are written in their shortest round-trip form, so doubles read back
bit-identical; non-finite values are written as null and read back as NaN. The file is written straight through to the OS
one record at a time (chunks are written whole), so a recorder killed hard leaves every
finished chunk readable; read_run reads such a file as far as it goes.
"""
import base64
import json
import math
import struct
import time
from collections import Counter
from dataclasses import dataclass
from functools import cache

import numpy as np
import orjson
import zstandard
from mcap.exceptions import McapError
from mcap.records import Channel, Footer, Message
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from nav.earth import radii
from nav.filter import nav_dtype

from . import control
from .wire import codec, gps_from, innovations_from, nav_from, truth_from

MCAP_MAGIC = b'\x89MCAP0\r\n'
CHUNK_BYTES = 1 << 20
FLUSH_S = 1.0           # a chunk is closed at least this often: bounded loss on a hard kill
FIX_TOPICS = ('truth/fix', 'gps/fix', 'nav/fix')
LOCATION_FIX_SCHEMA = {
    'title': 'foxglove.LocationFix', 'type': 'object',
    'description': 'A navigation satellite fix for any Global Navigation Satellite System',
    'properties': {
        'timestamp': {'type': 'object', 'properties': {'sec': {'type': 'integer'},
                                                       'nsec': {'type': 'integer'}}},
        'frame_id': {'type': 'string'},
        'latitude': {'type': 'number', 'description': 'Latitude in degrees'},
        'longitude': {'type': 'number', 'description': 'Longitude in degrees'},
        'altitude': {'type': 'number', 'description': 'Altitude in meters'},
        'position_covariance': {'type': 'array', 'items': {'type': 'number'},
                                'minItems': 9, 'maxItems': 9,
                                'description': 'ENU position covariance (m^2), row-major'},
        'position_covariance_type': {'type': 'integer',
                                     'description': '0 unknown, 1 approximated, '
                                                    '2 diagonal known, 3 known'},
    },
}
CONTROL_SCHEMA = {
    'title': 'gfbench.Control', 'type': 'object',
    'description': 'A run control document (gfbench.control)',
    'properties': {'type': {'type': 'string'}, 'role': {'type': 'string'},
                   'run_id': {'type': 'string'}, 't_s': {'type': ['number', 'null']}},
    'required': ['type', 'role'],
}
ACK_SCHEMA = {
    'title': 'gfbench.Ack', 'type': 'object',
    'description': "A consumer's progress (gfbench.flow)",
    'properties': {'imu': {'type': 'integer'}, 't_s': {'type': ['number', 'null']},
                   'done': {'type': 'boolean'}},
}
MALFORMED_SCHEMA = {
    'title': 'gfbench.MalformedSample', 'type': 'object',
    'description': 'A bus sample skipped as malformed (gfbench.integrity)',
    'properties': {'topic': {'type': 'string'}, 'kind': {'type': 'string'},
                   'detail': {'type': 'string'}, 'size': {'type': 'integer'},
                   'data_base64': {'type': 'string'}},
}
SUMMARY_SCHEMA = {
    'title': 'gfbench.BusSummary', 'type': 'object',
    'description': "The recorder's counts per stream and of malformed samples",
}
_INTEGER_TYPES = ('int8_t', 'uint8_t', 'int16_t', 'uint16_t', 'int32_t', 'uint32_t',
                  'int64_t', 'uint64_t', 'uint8_t_mavlink_version')


class LogError(ValueError):
    """A file that is not a readable run log."""


def ns(t_s):
    return int(round(t_s * 1e9)) if t_s is not None and math.isfinite(t_s) else 0


def mavlink_schema(cls):
    """jsonschema of a pymavlink message class, from its generated field metadata."""
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
    props = {}
    for name, ftype in zip(cls.fieldnames, cls.fieldtypes):
        item = {'type': 'integer' if ftype in _INTEGER_TYPES else
                ('string' if ftype == 'char' else 'number')}
        unit = cls.fieldunits_by_name.get(name)
        if unit:
            item['description'] = unit
        n = lengths.get(name, 0)
        props[name] = item if not n or ftype == 'char' else \
            {'type': 'array', 'items': item, 'maxItems': n}
    return {'title': f'mavlink.{cls.msgname}', 'type': 'object',
            'description': ' '.join((cls.__doc__ or '').split()), 'properties': props,
            'required': list(cls.fieldnames)}


class _PassThrough:
    """Unbuffered file for mcap.Writer (which would wrap a raw file in a BufferedWriter):
    each record reaches the OS as it is written."""

    def __init__(self, f):
        self._f = f

    def write(self, data):
        return self._f.write(data)

    def tell(self):
        return self._f.tell()

    def flush(self):
        pass


class LogWriter:
    def __init__(self, path, library='gfbench'):
        self.path = str(path)
        self._file = open(self.path, 'wb', buffering=0)
        self._mcap = Writer(_PassThrough(self._file), chunk_size=CHUNK_BYTES,
                            compression=CompressionType.ZSTD)
        self._mcap.start(profile='', library=library)
        self._schemas, self._channels = {}, {}
        self._flushed = time.monotonic()
        self.counts = Counter()

    def _channel(self, topic, schema):
        cid = self._channels.get(topic)
        if cid is None:
            title = schema['title']
            sid = self._schemas.get(title)
            if sid is None:
                sid = self._schemas[title] = self._mcap.register_schema(
                    title, 'jsonschema', json.dumps(schema).encode())
            cid = self._channels[topic] = self._mcap.register_channel(topic, 'json', sid)
        return cid

    def _write(self, topic, schema, data, t_s, seq=0):
        t = ns(t_s)
        self._mcap.add_message(self._channel(topic, schema), t, data, t, seq)
        self.counts[topic] += 1
        if time.monotonic() - self._flushed > FLUSH_S:
            self._mcap.flush()
            self._flushed = time.monotonic()

    def frames(self, topic, codec, records, t_s, seqs):
        """One message per frame: wire records of a mavcodec.MessageCodec, their times (s)
        and sequence numbers."""
        schema = _schema_of(codec.cls)
        for fields, t, seq in zip(codec.json_rows(records), t_s, seqs):
            self._write(topic, schema, control.encode(fields), t, seq)

    def document(self, topic, doc, t_s):
        schema = ACK_SCHEMA if topic.startswith('ack/') else CONTROL_SCHEMA
        self._write(topic, schema, control.encode(doc), t_s)

    def location(self, topic, t_s, lat_rad, lon_rad, h_m, sigma_enu_m=None):
        t = ns(t_s)
        cov = [0.0] * 9
        if sigma_enu_m is not None:
            cov[0], cov[4], cov[8] = (float(s) ** 2 for s in sigma_enu_m)
        fix = {'timestamp': {'sec': t // 1_000_000_000, 'nsec': t % 1_000_000_000},
               'frame_id': 'wgs84', 'latitude': math.degrees(lat_rad),
               'longitude': math.degrees(lon_rad), 'altitude': float(h_m),
               'position_covariance': cov,
               'position_covariance_type': 0 if sigma_enu_m is None else 2}
        self._write(topic, LOCATION_FIX_SCHEMA, control.encode(fix), t_s)

    def malformed(self, topic, err, payload, t_s):
        self._write('bus/malformed', MALFORMED_SCHEMA, control.encode(
            {'topic': topic, 'kind': err.kind, 'detail': err.detail, 'size': len(payload),
             'data_base64': base64.b64encode(payload).decode()}), t_s)

    def summary(self, summary, t_s):
        self._write('bus/summary', SUMMARY_SCHEMA, control.encode(summary), t_s)
        self.metadata('gfbench.bus', summary)

    def metadata(self, name, doc):
        """A metadata record: strings as they are, anything else as JSON."""
        self._mcap.add_metadata(name, {k: v if isinstance(v, str) else control.encode(v).decode()
                                       for k, v in doc.items()})

    def close(self):
        self._mcap.finish()
        self._file.close()


@cache
def _schema_of(cls):
    return mavlink_schema(cls)


def sigma_enu_m(lat_rad, h_m, sigma_lat_rad, sigma_lon_rad, sigma_h_m):
    """East, north, up 1-sigma (m) of a position sigma in (rad, rad, m)."""
    R_N, R_M = radii(lat_rad)
    return (sigma_lon_rad * (R_N + h_m) * math.cos(lat_rad), sigma_lat_rad * (R_M + h_m),
            sigma_h_m)


# -- reading -----------------------------------------------------------------------------
@dataclass(frozen=True)
class RunLog:
    path: str
    meta: dict                  # the start document: profile_text, profile_name, seed, ...
    truth: np.ndarray           # TRUTH_DTYPE (from GF_TRUTH)
    gps: np.ndarray             # GPS_DTYPE
    imu_count: int
    states: np.ndarray          # nav_dtype(n_sensors)
    innovations: np.ndarray     # INNOVATION_DTYPE (S rebuilt as a full symmetric 6x6)
    nav_summary: dict | None    # from the nav's end document
    messages: dict              # published, received, lost, malformed, reordered (None:
                                # unknown); streams: per stream; nav: the nav's own counts
    realtime: dict | None       # a real-time run's latency figures (realtime.Deadlines)
    truncated: bool             # the file ended early or has a corrupt tail
    problems: tuple[str, ...]   # what was wrong with the file or the run, for humans


_DATA_TOPICS = ('imu', 'gps', 'truth', 'truth/hil', 'nav/state', 'nav/sigma', 'nav/innovation')


def read_run(path):
    """The RunLog of an MCAP run log; a truncated or corrupt file is read as far as it goes.
    Raises LogError for a file that is not MCAP or lacks the truth, nav or start records."""
    path = str(path)
    try:
        f = open(path, 'rb')
    except OSError as e:
        raise LogError(f"{path}: cannot open the run log: {e.strerror}") from None
    with f:
        if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            raise LogError(f"{path}: not an MCAP file (no MCAP magic at the start)")
        f.seek(0)
        raw, topics, truncated, problems = _read_records(f, path)
    missing = [t for t in ('truth', 'nav/state', 'control') if t not in topics]
    if missing:
        raise LogError(f"{path}: not a gfbench run log: no {', '.join(missing)} channel"
                       + (" (the file is truncated)" if truncated else ""))
    docs = [orjson.loads(d) for d in raw['control']]
    start = next((d for d in docs if d.get('type') == 'start'), None)
    if start is None:
        raise LogError(f"{path}: the control channel has no start document")
    ends = {d['role']: d for d in docs if d.get('type') == 'end'}
    problems += [f"{d['role']} failed: {d.get('message')}" for d in docs if d.get('type') == 'error']
    ctx = control.gps_context(start)
    truth = truth_from(_wire(raw, 'truth'))
    gps = gps_from(_wire(raw, 'gps'), ctx)
    states = _states(_wire(raw, 'nav/state'), _wire(raw, 'nav/sigma'), start['n_sensors'],
                     problems)
    innovations = innovations_from(_wire(raw, 'nav/innovation'))
    nav_end = ends.get('nav')
    messages = _messages(raw, ends, problems)
    for role in ['bench'] + [r for r in start.get('consumers', []) if r != 'record']:
        if role not in ends:
            problems.append(f"no end document from {role}: the run did not finish")
    return RunLog(path, start, truth, gps, len(raw['imu']), states, innovations,
                  nav_end['summary'] if nav_end else None, messages,
                  nav_end.get('realtime') if nav_end else None, truncated, tuple(problems))


def _read_records(f, path):
    """Messages' data per topic, the topics registered, truncated?, problems."""
    raw = {t: [] for t in _DATA_TOPICS + ('control', 'bus/malformed', 'bus/summary')}
    channels, truncated, problems = {}, False, []
    finished = False
    try:
        for rec in StreamReader(f, validate_crcs=True).records:
            if isinstance(rec, Message):
                topic = channels.get(rec.channel_id)
                if topic in raw:
                    raw[topic].append(rec.data)
            elif isinstance(rec, Channel):
                channels[rec.id] = rec.topic
            elif isinstance(rec, Footer):
                finished = True
    except (McapError, zstandard.ZstdError, ValueError, EOFError, struct.error) as e:
        truncated = True
        problems.append(f"{path}: the file ends early or is corrupt after {f.tell()} bytes "
                        f"({type(e).__name__}{': ' + str(e) if str(e) else ''}); read as far "
                        "as it goes")
    if not finished and not truncated:
        truncated = True
        problems.append(f"{path}: no MCAP footer: the recorder did not finish the file")
    return raw, set(channels.values()), truncated, problems


def _wire(raw, stream):
    """The wire records of a stream's logged JSON messages."""
    return codec(stream).from_json([orjson.loads(d) for d in raw[stream]])


def _states(state, sigma, n_sensors, problems):
    """nav_dtype records of the logged GF_NAV_STATE / GF_NAV_SIGMA pairs, by seq."""
    sigma_at = {seq: j for j, seq in enumerate(sigma['seq'].tolist())}
    pairs = []
    for i, seq in enumerate(state['seq'].tolist()):
        j = sigma_at.pop(seq, None)
        if j is None:
            problems.append(f"nav state {seq} (t = {state['t_s'][i]:.2f} s) has no sigma record")
        else:
            pairs.append((seq, i, j))
    if not pairs:
        return np.zeros(0, nav_dtype(n_sensors))
    pairs.sort()
    _, i, j = (list(column) for column in zip(*pairs))
    return nav_from(state[i], sigma[j])


def _messages(raw, ends, problems):
    published = {}
    for role in ('bench', 'nav'):
        if role in ends:
            published.update(ends[role].get('published', {}))
    streams = {}
    for topic in _DATA_TOPICS:
        row = {'received': len(raw[topic])}
        if topic in published:
            row['published'] = published[topic]
            row['lost'] = max(published[topic] - row['received'], 0)
            if row['lost']:
                problems.append(f"{topic}: {row['lost']} of {published[topic]} published "
                                "messages are missing from the log")
        streams[topic] = row
    malformed = Counter(orjson.loads(d)['kind'] for d in raw['bus/malformed'])
    # the recorder's own sequence checks, in its closing summary (absent if it was killed)
    seen = orjson.loads(raw['bus/summary'][-1])['streams'] if raw['bus/summary'] else None
    for topic, row in streams.items():
        row['reordered'] = seen[topic]['reordered'] if seen and topic in seen else None
    nav_end = ends.get('nav')
    return {'published': sum(published.get(t, 0) for t in _DATA_TOPICS),
            'received': sum(len(raw[t]) for t in _DATA_TOPICS),
            'lost': sum(row.get('lost', 0) for row in streams.values()),
            'malformed': sum(malformed.values()),
            'reordered': sum(r['reordered'] or 0 for r in streams.values()) if seen else None,
            'malformed_by_kind': dict(malformed), 'streams': streams,
            'nav': nav_end.get('bus') if nav_end else None}
