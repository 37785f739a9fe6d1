"""The run log: what the recorder writes is what read_run gives back, exactly; truncated
and foreign files are read as far as they go or refused clearly."""
import io
import json
import math
import re
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
from jsonschema import Draft202012Validator
from mcap.reader import make_reader
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from gfbench.bus import rundocs
from gfbench.log.runlog import LogError, LogWriter, read_run, sigma_enu_m
from gfbench.mavlink.wire import (
    STREAMS,
    Encoder,
    codec,
    decode,
    innovation_records,
    nav_records,
    truth_records,
)
from gfbench.procs.recorder import Recording, log_path
from helpers import assert_same_fixes, bench_payloads, offline, published, unannounced

TRUTH_EVERY = 10
N_GARBAGE = 3
NAV_STREAMS = ('nav/state', 'nav/sigma', 'nav/innovation')


def bus_traffic(run, res):
    """(topic, payload) of a whole run as the recorder would receive it: the bench's bus
    samples in its publication order (IMU batches of TRUTH_EVERY samples), the nav's
    answers batched as the nav sends them (whatever one IMU batch produced: one bus sample
    per stream, right after it; a state at its sim time, an innovation when its fix is
    applied, the GPS latency after its time), garbage on imu, the end documents; and the
    published counts (frames)."""
    bench = bench_payloads(run, every=TRUTH_EVERY, batch=TRUTH_EVERY)
    imu_due = np.array([s.due_s for s in bench if s.stream == 'imu'])

    def after_batch(t_s):
        """The index of the IMU batch after which what the nav made at t_s goes out."""
        return np.minimum(np.searchsorted(imu_due, np.asarray(t_s) - 1e-9), len(imu_due) - 1)

    state, sigma = nav_records(0, res.states)
    latency = run.profile.gps.latency_s
    nav = {'nav/state': (state, after_batch(res.states['t_s'])),
           'nav/sigma': (sigma, after_batch(res.states['t_s'])),
           'nav/innovation': (innovation_records(0, res.innovations),
                              after_batch(res.innovations['t_s'] + latency))}
    encoders = {name: Encoder(name) for name in NAV_STREAMS}
    garbage = after_batch(10.0 * np.arange(N_GARBAGE))
    start = rundocs.start_document('log-test', run, 'fixed-wing', TRUTH_EVERY, 2000,
                                   ('nav', 'record'))
    traffic = [('control', rundocs.encode(start))]
    b = -1
    for s in bench:
        traffic.append((s.stream, s.payload))
        if s.stream != 'imu':
            continue
        b += 1
        for name in NAV_STREAMS:
            records, batch = nav[name]
            if (batch == b).any():
                traffic.append((name, encoders[name].frames(records[batch == b])))
        for i in np.flatnonzero(garbage == b):
            traffic.append(('imu', b'\x01garbage' * (i + 1)))
    counts = {**published(bench), 'nav/state': len(state), 'nav/sigma': len(sigma),
              'nav/innovation': len(nav['nav/innovation'][0])}
    t_end = float(run.truth['t_s'][-1])
    for role, streams in (('bench', ('imu', 'gps', 'truth', 'truth/hil')),
                          ('nav', NAV_STREAMS)):
        extra = {'summary': res.summary} if role == 'nav' else {}
        traffic.append(('control', rundocs.encode(rundocs.end_document(
            role, 'log-test', t_end, {s: counts[s] for s in streams}, **extra))))
    return traffic, counts


@pytest.fixture(scope='module')
def bus(short_profile):
    """bus_traffic of the short profile's offline run."""
    return bus_traffic(*offline(short_profile, 1))


@pytest.fixture(scope='module')
def recorded(short_profile, bus, tmp_path_factory):
    run, res = offline(short_profile, 1)
    traffic, counts = bus
    path = tmp_path_factory.mktemp('log') / 'run.mcap'
    out = LogWriter(path)
    rec = Recording(out, lambda n, t, done: None, lambda text: None)
    for topic, payload in traffic:
        rec.handle(topic, payload)
    assert rec.complete()
    summary = rec.finish()
    out.close()
    return path, run, res, counts, summary


def test_read_run_gives_back_what_was_recorded(recorded):
    path, run, res, counts, summary = recorded
    log = read_run(path)
    assert not log.truncated and log.problems == ()
    assert log.meta['run_id'] == 'log-test' and log.meta['profile_text'] == run.profile.text
    # doubles on the wire and repr in the JSON: bit-identical records
    assert log.truth.tobytes() == run.truth[::TRUTH_EVERY].tobytes()
    assert_same_fixes(log.gps, run.gps[:counts['gps']])
    assert log.states.tobytes() == res.states.tobytes()
    assert log.innovations['nu'].tobytes() == res.innovations['nu'].tobytes()
    assert log.imu_count == len(run.imu) == counts['imu']
    assert log.nav_summary == json.loads(rundocs.encode(res.summary))
    m = log.messages
    # every published message is in the log; the garbage is counted apart (messages are
    # frames: the recorder logs each frame of a batched bus sample as one message)
    assert m['published'] == m['received'] == sum(counts.values()) and m['lost'] == 0
    assert m['reordered'] == 0
    assert m['malformed'] == N_GARBAGE == summary['malformed_total']
    assert unannounced(path) == set()       # a live viewer is told of each channel at once


def test_a_recording_cut_short_never_tells_the_bench_it_is_done(bus, tmp_path):
    traffic, _ = bus
    dones = []
    out = LogWriter(tmp_path / 'cut.mcap')
    rec = Recording(out, lambda n, t, done: dones.append(done), lambda text: None)
    for topic, payload in traffic[:len(traffic) // 2]:
        rec.handle(topic, payload)
    rec.finish(["the recorder was stopped before the run was over"])
    out.close()
    # a done ack would take the recorder out of the bench's watch while its last ack still
    # held the bench's window shut: the run would hang. Without it, the bench sees the
    # recorder leave before it was done, and ends the run naming it
    assert dones and not any(dones)
    log = read_run(tmp_path / 'cut.mcap')
    assert "the recorder was stopped before the run was over" in log.problems


def test_stray_documents_on_control_and_ack_are_counted_and_skipped(bus, tmp_path):
    traffic, _ = bus
    junk = [('control', b'{"type": "end", "role": "bench"}'),       # no counts
            ('control', b'{"type": "end", "role": "nav", "run_id": "x", "published": 5}'),
            ('control', b'{"type": "start", "role": "bench"}'),     # no run at all
            ('control', b'{"type": "error", "role": "nav", "message": "m", "t_s": -1}'),
            ('ack/nav', b'{"imu": 5, "done": false, "t_s": -1e30}')]   # no log time
    out = LogWriter(tmp_path / 'stray.mcap')
    rec = Recording(out, lambda n, t, done: None, lambda text: None)
    # before the real start document, and again in the middle of the run
    middle = len(traffic) // 2
    for topic, payload in traffic[:1] + junk + traffic[1:middle] + junk + traffic[middle:]:
        rec.handle(topic, payload)
    # none of them ended or broke the run: it completes, and each is counted where it came
    assert rec.complete()
    summary = rec.finish()
    out.close()
    assert summary['malformed_total'] == 2 * len(junk) + N_GARBAGE     # (and bus_traffic's)
    log = read_run(tmp_path / 'stray.mcap')
    assert not log.truncated and log.problems == ()


def test_a_batch_that_came_twice_does_not_hide_one_that_never_came(bus, tmp_path):
    traffic, counts = bus
    imu = [i for i, (topic, payload) in enumerate(traffic)
           if topic == 'imu' and decode(payload, 'imu')[0].size]
    twice, never = imu[5], imu[20]
    sent = [item for i, item in enumerate(traffic) if i != never]
    sent.insert(twice + 1, traffic[twice])
    out = LogWriter(tmp_path / 'dup.mcap')
    rec = Recording(out, lambda n, t, done: None, lambda text: None)
    for topic, payload in sent:
        rec.handle(topic, payload)
    rec.finish()
    out.close()
    row = read_run(tmp_path / 'dup.mcap').messages['streams']['imu']
    # as many IMU frames in the log as were published, and yet a batch of them is lost
    assert (row['received'], row['lost'], row['duplicates']) == \
        (counts['imu'] - TRUTH_EVERY, TRUTH_EVERY, TRUTH_EVERY)


def test_a_log_is_never_written_over_a_file(recorded, tmp_path):
    path = tmp_path / 'kept.mcap'
    path.write_bytes(recorded[0].read_bytes())
    # a recorder given a finished run's name (fly --run-id R twice, say) must not empty it
    with pytest.raises(LogError, match=r'kept.mcap: a file is there already'):
        LogWriter(path)
    assert path.read_bytes() == recorded[0].read_bytes()
    with pytest.raises(LogError, match=r'x.mcap: cannot create the log: No such file'):
        LogWriter(tmp_path / 'no-such-dir' / 'x.mcap')


def test_a_recorder_given_a_directory_names_the_log_after_the_run_and_the_time(tmp_path):
    assert log_path(str(tmp_path / 'r.mcap'), 'r7') == tmp_path / 'r.mcap'
    for out in (str(tmp_path), 'logs/'):         # a directory there, or one to be made
        path = log_path(out, 'r7')
        assert path.parent == Path(out)
        assert re.fullmatch(r'r7-\d{8}T\d{6}Z\.mcap', path.name), path.name


def test_the_log_has_foxglove_tracks_and_run_metadata(recorded):
    path, run, res, counts, _ = recorded
    with open(path, 'rb') as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        topics = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
        per_topic = {summary.channels[cid].topic: n
                     for cid, n in summary.statistics.channel_message_counts.items()}
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    # Foxglove's map panel needs exactly this schema name
    for topic in ('truth/fix', 'gps/fix', 'nav/fix'):
        assert topics[topic] == 'foxglove.LocationFix'
    assert per_topic['truth/fix'] == counts['truth'] and per_topic['nav/fix'] == len(res.states)
    assert topics['imu'] == 'mavlink.GF_IMU' and topics['gps'] == 'mavlink.HIL_GPS'
    run_meta = meta['gfbench.run']
    assert run_meta['profile_text'] == run.profile.text and run_meta['seed'] == '1'
    assert run_meta['grade'] == 'paper' and run_meta['filter'] == 'fixed-wing'
    assert 'pymavlink' in run_meta['versions']
    assert 'malformed_total' in meta['gfbench.bus']


def test_a_truncated_log_is_read_as_far_as_it_goes(recorded, tmp_path):
    path = recorded[0]
    data = path.read_bytes()
    full = read_run(path)
    previous = -1
    for fraction in (0.3, 0.6, 0.9, 0.999):
        cut = tmp_path / f'cut{fraction}.mcap'
        cut.write_bytes(data[:int(len(data) * fraction)])
        log = read_run(cut)
        assert log.truncated and any('ends early' in p or 'footer' in p for p in log.problems)
        # a prefix of what the full file holds, growing with the part kept
        assert log.states.tobytes() == full.states[:len(log.states)].tobytes()
        assert previous <= len(log.states) <= len(full.states)
        previous = len(log.states)


def test_files_that_are_no_run_logs_are_refused(recorded, tmp_path):
    junk = tmp_path / 'junk.mcap'
    junk.write_bytes(b'not an mcap file at all')
    with pytest.raises(LogError, match='junk.mcap: not an MCAP file'):
        read_run(junk)
    with pytest.raises(LogError, match='cannot open'):
        read_run(tmp_path / 'missing.mcap')
    head = tmp_path / 'head.mcap'
    head.write_bytes(recorded[0].read_bytes()[:2000])
    # a file cut before any truth or nav record: nothing to score, say which is missing
    with pytest.raises(LogError, match=r'head.mcap: not a gfbench run log: no truth'):
        read_run(head)
    only_truth = tmp_path / 'only_truth.mcap'
    out = LogWriter(only_truth)
    run = recorded[1]
    out.frames('truth', codec('truth'), truth_records(0, run.truth[:1]), [0.0], [0])
    out.close()
    with pytest.raises(LogError, match='no nav/state, control channel'):
        read_run(only_truth)


def test_nan_in_a_nav_state_reads_back_as_nan(tmp_path, recorded):
    _, run, res, _, _ = recorded
    rec = res.states[:1].copy()
    rec['lat_rad'][0], rec['sigma_v'][0, 1] = np.nan, np.inf
    out = LogWriter(tmp_path / 'nan.mcap')
    out.document('control', rundocs.start_document('nan', run, 'paper', 10, 10, ('nav',)), 0.0)
    out.frames('truth', codec('truth'), truth_records(0, run.truth[:1]), [0.0], [0])
    for topic, records in zip(('nav/state', 'nav/sigma'), nav_records(0, rec)):
        out.frames(topic, codec(topic), records, [0.0], [0])
    out.locations('nav/fix', [0.0, 0.1], rec['lat_rad'].tolist() + [0.5], [0.1, 0.1],
                  [100.0, 100.0], [(1.0, 2.0, 3.0), (1.0, math.nan, 3.0)])
    out.close()
    log = read_run(tmp_path / 'nan.mcap')
    # JSON has no NaN: the recorder writes null, the reader restores NaN (inf too)
    assert np.isnan(log.states['lat_rad'][0]) and np.isnan(log.states['sigma_v'][0][1])
    # and the schemas say so: the null fields are valid; Foxglove's LocationFix has numbers
    # only, so no fix for the NaN position and an unknown covariance for the NaN sigma
    got, _ = messages_of((tmp_path / 'nan.mcap').read_bytes())
    fixes = [json.loads(m[3]) for m in got['nav/fix']]
    assert [(f['latitude'], f['position_covariance_type']) for f in fixes] == \
        [(math.degrees(0.5), 0)]


def test_every_message_of_a_run_is_valid_under_its_schema(recorded):
    got, schemas = messages_of(recorded[0].read_bytes())
    assert {encoding for _, encoding in schemas.values()} == {'jsonschema'}
    assert {'imu', 'gps', 'truth', 'truth/hil', 'nav/state', 'nav/sigma', 'nav/innovation',
            'truth/fix', 'gps/fix', 'nav/fix', 'control', 'bus/summary'} <= set(got)


def messages_of(data):
    """topic -> [(log_time, publish_time, sequence, data)] and topic -> schema (name,
    encoding) as mcap's StreamReader reads them, CRCs checked; and every schema valid under
    JSON Schema draft 2020-12, every message valid under its channel's."""
    schemas, channels, out = {}, {}, defaultdict(list)
    for rec in StreamReader(io.BytesIO(data), validate_crcs=True).records:
        if isinstance(rec, Schema):
            schema = json.loads(rec.data)
            Draft202012Validator.check_schema(schema)
            schemas[rec.id] = (rec.name, rec.encoding), Draft202012Validator(schema)
        elif isinstance(rec, Channel):
            channels[rec.id] = (rec.topic, *schemas[rec.schema_id])
        elif isinstance(rec, Message):
            topic, _, validator = channels[rec.channel_id]
            errors = [e.message for e in validator.iter_errors(json.loads(rec.data))]
            assert not errors, (topic, errors[:3])
            out[topic].append((rec.log_time, rec.publish_time, rec.sequence, rec.data))
    return out, {topic: name for topic, name, _ in channels.values()}


def expected_frames_and_fixes(traffic, start):
    """What the recorder logs of the traffic's frames, written out one frame at a time as
    the mcap-library recorder did: each frame's json_rows dict through rundocs.encode at
    its sim time (ns) with its seq (the counted header seq of HIL messages), and the
    LocationFix of each truth record, GPS fix and nav state with its sigma."""
    out, header_seq, states = defaultdict(list), defaultdict(int), {}
    g = start['gps']

    def fix(t, lat, lon, h, sigma=None):
        t_ns = int(round(t * 1e9))
        cov = [0.0] * 9
        if sigma is not None:
            cov[0], cov[4], cov[8] = (float(x) ** 2 for x in sigma)
        return t_ns, t_ns, 0, rundocs.encode({
            'timestamp': {'sec': t_ns // 10**9, 'nsec': t_ns % 10**9}, 'frame_id': 'wgs84',
            'latitude': math.degrees(lat), 'longitude': math.degrees(lon), 'altitude': float(h),
            'position_covariance': cov, 'position_covariance_type': 0 if sigma is None else 2})

    for topic, payload in traffic:
        if topic not in STREAMS:
            continue
        records, _, _ = decode(payload, topic)
        c = codec(topic)
        for rec, row in zip(records, c.json_rows(records)):
            t = float(rec['t_s']) if 't_s' in c.fieldnames else rec['time_usec'] * 1e-6
            if 'seq' in c.fieldnames:
                seq = int(rec['seq'])
            else:
                seq, header_seq[topic] = header_seq[topic], header_seq[topic] + 1
            out[topic].append((int(round(t * 1e9)),) * 2 + (seq, rundocs.encode(row)))
            if topic == 'truth':
                out['truth/fix'].append(fix(t, rec['lat_rad'], rec['lon_rad'], rec['h_m']))
            elif topic == 'gps':
                lat, lon = math.radians(rec['lat'] / 1e7), math.radians(rec['lon'] / 1e7)
                h = rec['alt'] / 1e3
                out['gps/fix'].append(fix(t, lat, lon, h, sigma_enu_m(
                    lat, h, g['sigma_lat_rad'], g['sigma_lon_rad'], g['sigma_h_m'])))
            elif topic == 'nav/state':
                states[int(rec['seq'])] = rec
            elif topic == 'nav/sigma':
                s = states.pop(int(rec['seq']))
                out['nav/fix'].append(fix(t, s['lat_rad'], s['lon_rad'], s['h_m'], sigma_enu_m(
                    float(s['lat_rad']), float(s['h_m']), *rec['sigma_r'].tolist())))
    return out


def test_every_frame_is_logged_as_its_json(recorded, bus):
    traffic, _ = bus
    got, schemas = messages_of(recorded[0].read_bytes())
    start = rundocs.decode(traffic[0][1])
    want = expected_frames_and_fixes(traffic, start)
    # byte for byte, with its times and sequence number, in the order received
    for topic, messages in want.items():
        assert got[topic] == messages, topic
    assert schemas['imu'] == ('mavlink.GF_IMU', 'jsonschema')
    assert schemas['nav/fix'] == ('foxglove.LocationFix', 'jsonschema')
    # and the documents: the start first, at its sim time
    assert got['control'][0][3] == rundocs.encode(start) and got['control'][0][0] == 0


@pytest.mark.parametrize('compression', [CompressionType.LZ4, CompressionType.NONE])
def test_a_log_rewritten_by_the_mcap_library_reads_the_same(recorded, tmp_path, compression):
    """As `mcap compress`/`mcap convert` would leave it: other chunking, other compression,
    Channel records inside chunks."""
    path = recorded[0]
    again = tmp_path / 'again.mcap'
    with open(path, 'rb') as f, open(again, 'wb') as out:
        w = Writer(out, chunk_size=1 << 16, compression=compression)
        w.start(library='rewritten')
        ids = {}
        for rec in StreamReader(f).records:
            if isinstance(rec, Schema) and rec.id not in ids:
                ids[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data)
            elif isinstance(rec, Channel) and ('c', rec.id) not in ids:
                ids['c', rec.id] = w.register_channel(rec.topic, rec.message_encoding,
                                                      ids[rec.schema_id])
            elif isinstance(rec, Message):
                w.add_message(ids['c', rec.channel_id], rec.log_time, rec.data,
                              rec.publish_time, rec.sequence)
        w.finish()
    a, b = read_run(path), read_run(again)
    assert not b.truncated and b.problems == ()
    for name in ('truth', 'gps', 'states', 'innovations'):
        assert getattr(a, name).tobytes() == getattr(b, name).tobytes(), name
    assert (a.imu_count, a.messages, a.meta, a.nav_summary) == \
        (b.imu_count, b.messages, b.meta, b.nav_summary)


def test_a_log_in_an_unsupported_compression_is_refused_naming_it(recorded, tmp_path):
    data = recorded[0].read_bytes().replace(b'\x04\x00\x00\x00zstd', b'\x04\x00\x00\x00bz2!')
    odd = tmp_path / 'odd.mcap'
    odd.write_bytes(data)
    with pytest.raises(LogError, match=r"odd.mcap: cannot read its chunks compressed with 'bz2!'"):
        read_run(odd)
