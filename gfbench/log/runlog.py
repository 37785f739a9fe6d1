"""The run log: one MCAP file per run, written by the recorder, read back by read_run().

Layout (zstd chunks; every message's log and publish time = its sim time, in ns):
  topic = the bus key below gfbench/<run-id>/ (imu, gps, truth, truth/hil, nav/state,
          nav/sigma, nav/covariance, nav/innovation, control, ack/<role>): every frame
          that crossed the bus, MAVLink decoded into JSON (its fields, named as in the
          dialect) with a jsonschema schema titled mavlink.<MESSAGE>; control documents and
          acks as JSON. nav/covariance (GF_NAV_COVARIANCE): logs older than it lack
          it, and read_run gives them covariances None
  truth/fix, gps/fix, nav/fix   foxglove.LocationFix, so Foxglove's map shows the three tracks
  gyro/...                      a gyro reference INS's streams and track, when one flew
                                (gyro/imu, gyro/nav/state, ..., gyro/nav/fix: wire.ins_stream)
  truth/pose, nav/pose, nav/error, events (and each INS's)   derived for Foxglove's 3D
                                panel, plots of the errors with their sigma and its log
                                panel: gfbench.log.foxglove
  bus/malformed                 every malformed frame (or stray bytes): its key, kind and
                                the bus sample it came in (whose intact frames are logged)
  bus/summary                   the recorder's counts at the end (also metadata gfbench.bus)
  metadata gfbench.run          the start document: profile text, seed, grade, filter, versions

Doubles read back bit-identical; non-finite values are written as null and read back as
NaN. The file is gfbench.log.mcapwriter's; read_run reads one cut anywhere as far as it
goes. See docs/mcap.md.
"""
import base64
import json
import math
from collections import Counter
from dataclasses import dataclass, field, replace
from functools import cache
from itertools import repeat

import numpy as np
import orjson

from gfbench.bus import rundocs
from gfbench.log.mcapformat import MAGIC
from gfbench.log.mcapreader import UnsupportedCompression, read_messages
from gfbench.log.mcapwriter import McapWriter
from gfbench.mavlink.wire import (
    INS_STREAMS,
    codec,
    covariances_from,
    gps_from,
    innovations_from,
    ins_stream,
    nav_from,
    nav_role,
    truth_from,
)
from nav.earth import radii
from nav.states import COVARIANCE_DTYPE, INS_KINDS, nav_dtype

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
    'description': 'A malformed frame, or stray bytes, and the bus sample it came in '
                   '(gfbench.integrity)',
    'properties': {'topic': {'type': 'string'}, 'kind': {'type': 'string'},
                   'detail': {'type': 'string'}, 'size': {'type': 'integer'},
                   'data_base64': {'type': 'string'}},
}
SUMMARY_SCHEMA = {
    'title': 'gfbench.BusSummary', 'type': 'object',
    'description': "The recorder's counts per stream and of malformed samples",
    'properties': {
        'problems': {'type': 'array', 'items': {'type': 'string'},
                     'description': 'what the recorder saw go wrong with the run'},
        'cut_short': {'type': 'array', 'items': {'type': 'string'},
                      'description': 'why the recording ended before the run did'}},
}
# what read_run decodes: chunked apart from the rest (the IMU's 60 % of the messages,
# truth/hil, the tracks, the acks), whose chunks it counts from their indexes, unread
_NAV_STREAMS = ('nav/state', 'nav/sigma', 'nav/covariance', 'nav/innovation')
_READ_TOPICS = ('truth', 'gps', *(ins_stream(ins, s) for ins in INS_KINDS for s in _NAV_STREAMS),
                'control', 'bus/malformed', 'bus/summary')
_READ, _COUNTED = 0, 1          # chunk groups
_INTEGER_TYPES = ('int8_t', 'uint8_t', 'int16_t', 'uint16_t', 'int32_t', 'uint32_t',
                  'int64_t', 'uint64_t', 'uint8_t_mavlink_version')


class LogError(ValueError):
    """A file that is not a readable run log."""


def ns(t_s):
    return int(round(t_s * 1e9)) if t_s is not None and math.isfinite(t_s) else 0


def _ns_each(t_s):
    """ns() of each of the times t_s, the common case (all finite) without its checks."""
    try:
        return [round(t * 1e9) for t in t_s]
    except (TypeError, ValueError, OverflowError):     # None, NaN, inf
        return list(map(ns, t_s))


def mavlink_schema(cls):
    """jsonschema of a pymavlink message class, from its generated field metadata."""
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
    props = {}
    for name, ftype in zip(cls.fieldnames, cls.fieldtypes):
        # a float may be NaN or infinite (a diverged nav's state): JSON has null for it
        item = {'type': 'integer' if ftype in _INTEGER_TYPES else
                ('string' if ftype == 'char' else ['number', 'null'])}
        unit = cls.fieldunits_by_name.get(name)
        if unit:
            item['description'] = unit
        n = lengths.get(name, 0)
        props[name] = item if not n or ftype == 'char' else \
            {'type': 'array', 'items': item, 'maxItems': n}
    return {'title': f'mavlink.{cls.msgname}', 'type': 'object',
            'description': ' '.join((cls.__doc__ or '').split()), 'properties': props,
            'required': list(cls.fieldnames)}


def json_each(rows):
    """rundocs.encode of each row, in one orjson call: rows of numbers, lists of numbers
    and objects (MAVLink fields, LocationFix, gfbench.log.foxglove's: no strings that could
    hold '},{', no object after a comma inside a list), so '},{' occurs exactly between two
    rows."""
    if not rows:
        return []
    return rundocs.encode(rows)[1:-1].replace(b'},{', b'}\n{').split(b'\n')


def log_exists(path):
    return LogError(f"{path}: a file is there already, and a log is never written over one: "
                    f"give another name, or move that file")


class LogWriter:
    """A run log being written: each call logs a batch of one topic's messages
    (mcapwriter.McapWriter), registering its channel and schema on first use. A tee (a
    gfbench.procs.watch.LiveServer) gets every batch as well, and is closed with the log;
    with path None there is no file, only the tee."""

    def __init__(self, path, library='gfbench', tee=None):
        self.path, self._mcap, self._tee = None if path is None else str(path), None, tee
        if path is not None:
            try:
                self._mcap = McapWriter(self.path, library)
            except FileExistsError:
                raise log_exists(self.path) from None
            except OSError as e:
                raise LogError(f"{self.path}: cannot create the log: {e.strerror}") from None
        self._channels = {}

    def _write(self, topic, schema, datas, times_ns, seqs=None, publish_ns=None):
        """(No messages: a channel announced, to the tee only: the file has none empty.)"""
        if self._mcap is not None and datas:
            cid = self._channels.get(topic)
            if cid is None:
                cid = self._channels[topic] = self._mcap.channel(
                    topic, schema['title'], json.dumps(schema).encode(),
                    _READ if topic in _READ_TOPICS else _COUNTED)
            self._mcap.add(cid, times_ns, [0] * len(datas) if seqs is None else seqs, datas,
                           publish_ns)
        if self._tee is not None:
            self._tee.write(topic, schema, datas, times_ns)

    def messages(self, topic, schema, datas, times_ns):
        """Messages of a channel of our own (gfbench.log.foxglove's): their JSON (bytes
        each) under schema (a JSON schema with a title), at their times (ns); none: the
        channel is announced (a live viewer is told of it before its first message)."""
        self._write(topic, schema, datas, times_ns)

    def recorded(self, topic, schema, datas, times_ns, seqs, publish_ns):
        """Messages as another run log holds them (a replay's copy of its source's): their
        data, log times, sequence numbers and publish times (ns) unchanged."""
        self._write(topic, schema, datas, times_ns, seqs, publish_ns)

    def frames(self, topic, codec, records, t_s, seqs):
        """One message per frame: wire records of a mavcodec.MessageCodec, their times (s)
        and sequence numbers."""
        self._write(topic, _schema_of(codec.cls), json_each(codec.json_rows(records)),
                    _ns_each(t_s), seqs)

    def document(self, topic, doc, t_s):
        schema = ACK_SCHEMA if topic.startswith('ack/') else CONTROL_SCHEMA
        self._write(topic, schema, [rundocs.encode(doc)], [ns(t_s)])
        if topic == 'control' and self._mcap is not None:
            # on disk at once (a run has a handful): a file cut anywhere after the start
            # still says what the run was
            self._mcap.flush()

    def locations(self, topic, t_s, lat_rad, lon_rad, h_m, sigma_enu_m=None):
        """foxglove.LocationFix messages: times (s), positions (rad, rad, m) and, if known,
        each one's east, north, up 1-sigma (m). Its schema has numbers only: a position
        that is not finite (a diverged nav) has no fix, an uncertainty that is not finite
        is "unknown" (type 0)."""
        if sigma_enu_m is None:
            kind, covariances = 0, repeat([0.0] * 9)
        else:
            # float ** 2 (libm's pow), as the log has always had them, not numpy's x * x
            kind, covariances = 2, ([float(e) ** 2, 0.0, 0.0, 0.0, float(n) ** 2, 0.0, 0.0, 0.0,
                                     float(u) ** 2] for e, n, u in sigma_enu_m)
        fixes, times = [], []
        for t_ns, lat, lon, h, cov in zip(_ns_each(t_s), np.degrees(lat_rad).tolist(),
                                          np.degrees(lon_rad).tolist(),
                                          np.asarray(h_m, float).tolist(), covariances):
            if not (math.isfinite(lat) and math.isfinite(lon) and math.isfinite(h)):
                continue
            known = kind and all(map(math.isfinite, cov))
            fixes.append({'timestamp': {'sec': t_ns // 1_000_000_000,
                                        'nsec': t_ns % 1_000_000_000},
                          'frame_id': 'wgs84', 'latitude': lat, 'longitude': lon, 'altitude': h,
                          'position_covariance': cov if known else [0.0] * 9,
                          'position_covariance_type': kind if known else 0})
            times.append(t_ns)
        if fixes:
            self._write(topic, LOCATION_FIX_SCHEMA, json_each(fixes), times)

    def malformed(self, topic, err, payload, t_s):
        self._write('bus/malformed', MALFORMED_SCHEMA, [rundocs.encode(
            {'topic': topic, 'kind': err.kind, 'detail': err.detail, 'size': len(payload),
             'data_base64': base64.b64encode(payload).decode()})], [ns(t_s)])

    def summary(self, summary, t_s):
        self._write('bus/summary', SUMMARY_SCHEMA, [rundocs.encode(summary)], [ns(t_s)])
        self.metadata('gfbench.bus', summary)

    def metadata(self, name, doc):
        """A metadata record: strings as they are, anything else as JSON (the file's only)."""
        if self._mcap is not None:
            self._mcap.metadata(name, {k: v if isinstance(v, str) else
                                       rundocs.encode(v).decode() for k, v in doc.items()})

    def flush(self):
        """Put what has been logged so far on disk (the recorder calls this when the bus is
        quiet, so a hard kill then loses nothing)."""
        if self._mcap is not None:
            self._mcap.flush()

    def close(self):
        if self._mcap is not None:
            self._mcap.close()
        if self._tee is not None:
            self._tee.close()


@cache
def _schema_of(cls):
    return mavlink_schema(cls)


def stream_schema(topic):
    """The JSON schema of a bus stream's messages in the log."""
    return _schema_of(codec(topic).cls)


def sigma_enu_m(lat_rad, h_m, sigma_lat_rad, sigma_lon_rad, sigma_h_m):
    """East, north, up 1-sigma (m) of a position sigma in (rad, rad, m)."""
    R_N, R_M = radii(lat_rad)
    return (sigma_lon_rad * (R_N + h_m) * math.cos(lat_rad), sigma_lat_rad * (R_M + h_m),
            sigma_h_m)


# -- reading -----------------------------------------------------------------------------
@dataclass(frozen=True)
class InsLog:
    """What one INS of a run left in its log."""
    states: np.ndarray          # nav_dtype(its IMU's outputs)
    innovations: np.ndarray     # INNOVATION_DTYPE
    summary: dict | None        # from its nav's end document
    realtime: dict | None       # its latency figures in a real-time run
    bus: dict | None            # its nav's own bus counts
    # COVARIANCE_DTYPE, one per state (NaN blocks where one was lost); None when the log has
    # none (a log from before GF_NAV_COVARIANCE, a board that sends none): NEES diagonal only
    covariances: np.ndarray | None = None


@dataclass(frozen=True)
class RunLog:
    """A run's log. states .. realtime, and messages['nav'], are its main INS's (the first
    it flew); navs holds every INS's (for_ins gives the RunLog of one)."""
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
    navs: dict = field(default_factory=dict)    # INS name -> InsLog, in the run's order
    covariances: np.ndarray | None = None       # beside states, as InsLog's

    @property
    def ins(self):
        """The INSs of the run, its main one first."""
        return tuple(self.navs) or ('gf',)

    def for_ins(self, name):
        """The RunLog as if INS `name` had been the run's only one; LogError naming the INSs
        the log has if it has no such INS."""
        if name not in self.ins:
            raise LogError(f"{self.path}: no {name} INS in this log; it has "
                           f"{', '.join(self.ins)}")
        if name == self.ins[0] or not self.navs:
            return self
        nav = self.navs[name]
        return replace(self, meta={**self.meta, 'ins': [name]}, states=nav.states,
                       innovations=nav.innovations, nav_summary=nav.summary,
                       realtime=nav.realtime, messages={**self.messages, 'nav': nav.bus},
                       navs={name: nav}, covariances=nav.covariances)


_DATA_TOPICS = ('imu', 'gps', 'truth', 'truth/hil', 'nav/state', 'nav/sigma', 'nav/covariance',
                'nav/innovation')
# another INS's streams: counted where the log has them, or the run says it published them
_OTHER_INS_TOPICS = tuple(ins_stream(ins, s) for ins in INS_KINDS if ins != 'gf'
                          for s in INS_STREAMS)


def _read(path, topics, sequences=(), required=('truth', 'nav/state', 'control'), times=()):
    """(Contents, problems) of an MCAP run log read as far as it goes (mcapreader's
    read_messages); LogError for a file that is not MCAP or lacks a channel of `required`."""
    path = str(path)
    try:
        with open(path, 'rb') as f:
            if f.read(len(MAGIC)) != MAGIC:
                raise LogError(f"{path}: not an MCAP file (no MCAP magic at the start)")
            f.seek(0)
            data = f.read()
    except OSError as e:
        raise LogError(f"{path}: cannot open the run log: {e.strerror}") from None
    try:
        log = read_messages(data, topics, sequences, times)
    except UnsupportedCompression as e:
        raise LogError(f"{path}: cannot read its {e}") from None
    problems = []
    if log.error:
        problems.append(f"{path}: the file ends early or is corrupt after {log.read_to} bytes "
                        f"({log.error}); read as far as it goes")
    elif not log.finished:
        problems.append(f"{path}: no MCAP footer: the recorder did not finish the file")
    missing = [t for t in required if t not in log.topics]
    if missing:
        raise LogError(f"{path}: not a gfbench run log: no {', '.join(missing)} channel"
                       + (" (the file is truncated)" if problems else ""))
    return log, problems


def _start(path, docs):
    start = next((d for d in docs if d.get('type') == 'start'), None)
    if start is None:
        raise LogError(f"{path}: the control channel has no start document")
    return start


def read_run(path):
    """The RunLog of an MCAP run log; a truncated or corrupt file is read as far as it goes.
    Raises LogError for a file that is not MCAP or lacks the truth, nav or start records."""
    path = str(path)
    log, problems = _read(path, _READ_TOPICS, required=())
    truncated = bool(problems)
    # the main INS's states are required, and which INS that is the start document says
    docs = _json(path, log, 'control') if 'control' in log.topics else []
    inses = _ins_of(path, _start(path, docs)) if docs else ('gf',)
    missing = [t for t in ('truth', ins_stream(inses[0], 'nav/state'), 'control')
               if t not in log.topics]
    if missing:
        raise LogError(f"{path}: not a gfbench run log: no {', '.join(missing)} channel"
                       + (" (the file is truncated)" if problems else ""))
    start = _start(path, docs)
    ends = {d['role']: d for d in docs if d.get('type') == 'end'}
    problems += [f"{d['role']} failed: {d.get('message')}" for d in docs
                 if d.get('type') == 'error']
    ctx = rundocs.gps_context(start)
    truth = truth_from(_wire(path, log, 'truth'))
    gps = gps_from(_wire(path, log, 'gps'), ctx)
    navs = {ins: _ins_log(path, log, ins, start, ends.get(nav_role(ins)), problems)
            for ins in inses}
    summaries = _json(path, log, 'bus/summary')     # the recorder's (absent if it was killed)
    messages = _messages(path, log, ends, summaries, problems, nav_role(inses[0]))
    problems += summaries[-1].get('cut_short', []) if summaries else []
    for role in ['bench'] + [r for r in start.get('consumers', []) if r != 'record']:
        if role not in ends:
            problems.append(f"no end document from {role}: the run did not finish")
    main = navs[inses[0]]
    return RunLog(path, start, truth, gps, log.counts[ins_stream(inses[0], 'imu')], main.states,
                  main.innovations, main.summary, messages, main.realtime, truncated,
                  tuple(problems), navs, main.covariances)


def _ins_of(path, start):
    """The INSs a start document names (one from before the gyro INS: the GF-INS)."""
    inses = start.get('ins') or ['gf']
    if not isinstance(inses, list) or not inses or any(i not in INS_KINDS for i in inses):
        raise LogError(f"{path}: the start document's ins {inses!r}: expected a list of "
                       f"{', '.join(INS_KINDS)}")
    return tuple(inses)


def _ins_log(path, log, ins, start, end, problems):
    """The InsLog of one INS: its streams, and its nav's end document (None if it has none)."""
    name = {s: ins_stream(ins, s) for s in _NAV_STREAMS}
    if ins != 'gf' and name['nav/state'] not in log.topics:
        problems.append(f"{path}: the run flew the {ins} INS, and the log has no "
                        f"{name['nav/state']} channel")
    n_sensors = start['n_sensors'] if ins == 'gf' else 6
    states, seqs = _states(_wire(path, log, name['nav/state']),
                           _wire(path, log, name['nav/sigma']), n_sensors, problems)
    return InsLog(states, innovations_from(_wire(path, log, name['nav/innovation'])),
                  end['summary'] if end else None, end.get('realtime') if end else None,
                  end.get('bus') if end else None,
                  _covariances(_wire(path, log, name['nav/covariance']), states, seqs,
                               name['nav/covariance'], problems))


@dataclass(frozen=True)
class RecordedStreams:
    """What a run log holds of the bench's streams, as the recorder received them."""
    path: str
    start: dict                 # the start document
    docs: list                  # every control document, in log order
    records: dict               # stream -> its wire records (mavlink.wire codec dtypes)
    sequences: dict             # stream -> each record's sequence number (a HIL stream's
                                # count of frames, the others' own seq field)
    truncated: bool
    problems: tuple[str, ...]
    recorded: object = None     # the mcapreader.Contents of read_streams' `recorded` topics


INPUT_STREAMS = ('imu', 'gps', 'truth', 'truth/hil')


def read_streams(path, streams=INPUT_STREAMS, recorded=None):
    """RecordedStreams of a run log (what replaying it needs), which may lack any stream
    but its control documents; LogError as read_run otherwise. recorded: a predicate of
    the topics whose messages to keep as the log holds them as well (data, sequence
    numbers, times, channel: RecordedStreams.recorded)."""
    path = str(path)
    wanted = {*streams, 'control'}
    keep = wanted if recorded is None else lambda topic: topic in wanted or recorded(topic)
    log, problems = _read(path, keep, streams if recorded is None else keep,
                          required=('control',), times=recorded or ())
    for topic in wanted:        # (a predicate gets lists for the channels the log has)
        log.data.setdefault(topic, [])
        log.sequences.setdefault(topic, [])
    docs = _json(path, log, 'control')
    return RecordedStreams(path, _start(path, docs), docs,
                           {s: _wire(path, log, s) for s in streams},
                           {s: log.sequences[s] for s in streams}, bool(problems),
                           tuple(problems), log if recorded else None)


def _json(path, log, topic):
    """The JSON values of a topic's messages (one orjson call for them all)."""
    datas = log.data[topic]
    try:
        values = orjson.loads(b'[' + b','.join(datas) + b']')
    except orjson.JSONDecodeError as e:
        raise LogError(f"{path}: a {topic} message is not JSON ({e})") from None
    if len(values) != len(datas):
        raise LogError(f"{path}: a {topic} message holds more than one JSON value")
    return values


def _wire(path, log, stream):
    """The wire records of a stream's logged JSON messages."""
    return codec(stream).from_json(_json(path, log, stream))


def _states(state, sigma, n_sensors, problems):
    """(nav_dtype records of the logged GF_NAV_STATE / GF_NAV_SIGMA pairs, their seqs), by
    seq."""
    sigma_at = {seq: j for j, seq in enumerate(sigma['seq'].tolist())}
    pairs = []
    for i, seq in enumerate(state['seq'].tolist()):
        j = sigma_at.pop(seq, None)
        if j is None:
            problems.append(f"nav state {seq} (t = {state['t_s'][i]:.2f} s) has no sigma record")
        else:
            pairs.append((seq, i, j))
    if not pairs:
        return np.zeros(0, nav_dtype(n_sensors)), []
    pairs.sort()
    seqs, i, j = (list(column) for column in zip(*pairs))
    return nav_from(state[i], sigma[j]), seqs


def _covariances(records, states, seqs, topic, problems):
    """The COVARIANCE_DTYPE records of the states of these seqs, from the logged
    GF_NAV_COVARIANCE records (by seq); None if there are none at all. A state whose record
    is missing gets NaN blocks (its full-block NEES is then NaN), and a problem says so."""
    if not len(records):
        return None
    at = {seq: k for k, seq in enumerate(records['seq'].tolist())}
    index = np.array([at.get(seq, -1) for seq in seqs], int)
    found = index >= 0
    out = np.full(len(seqs), np.nan, COVARIANCE_DTYPE)
    out[found] = covariances_from(records[index[found]])
    out['t_s'][~found] = states['t_s'][~found]
    if not found.all():
        problems.append(f"{topic}: {int((~found).sum())} of {len(seqs)} nav states have no "
                        "covariance record: their full-block NEES is NaN")
    return out


def _messages(path, log, ends, summaries, problems, main_nav='nav'):
    published = {}
    for role in ('bench', *(nav_role(ins) for ins in INS_KINDS)):
        if role in ends:
            published.update(ends[role].get('published', {}))
    # the recorder's own sequence checks, in its closing summary
    seen = summaries[-1]['streams'] if summaries else None
    streams = {}
    others = [t for t in _OTHER_INS_TOPICS if log.counts[t] or t in published]
    for topic in (*_DATA_TOPICS, *others):
        checked = seen.get(topic, {}) if seen else {}
        # a frame that came twice is in the log twice, and must not stand in for a lost one
        # (a log without its summary cannot tell)
        row = {'received': log.counts[topic] - checked.get('duplicates', 0),
               'reordered': checked.get('reordered'), 'duplicates': checked.get('duplicates')}
        if topic in published:
            row['published'] = published[topic]
            row['lost'] = max(published[topic] - row['received'], 0)
            if row['lost']:
                problems.append(f"{topic}: {row['lost']} of {published[topic]} published "
                                "messages are missing from the log")
        streams[topic] = row
    malformed = Counter(d['kind'] for d in _json(path, log, 'bus/malformed'))
    nav_end = ends.get(main_nav)
    return {'published': sum(published.get(t, 0) for t in streams),
            'received': sum(row['received'] for row in streams.values()),
            'lost': sum(row.get('lost', 0) for row in streams.values()),
            'malformed': sum(malformed.values()),
            'reordered': sum(r['reordered'] or 0 for r in streams.values()) if seen else None,
            'malformed_by_kind': dict(malformed), 'streams': streams,
            'nav': nav_end.get('bus') if nav_end else None}
