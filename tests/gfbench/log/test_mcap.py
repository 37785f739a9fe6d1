"""MCAP files a batch at a time, against the mcap library, the reference: what McapWriter
writes its StreamReader (CRCs checked) and its indexed reader read back exactly, every
index points where it says, and read_messages reads what the library reads, of files cut
anywhere and of files the library's own Writer made."""
import errno
import io
import os
import signal
import struct
import subprocess
import sys
import time
import zlib
from collections import defaultdict

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Message, MessageIndex
from mcap.stream_reader import StreamReader, get_chunk_data_stream
from mcap.writer import CompressionType, Writer

from gfbench.log import mcapreader, mcapwriter
from gfbench.log.mcapreader import UnsupportedCompression, read_messages
from gfbench.log.mcapwriter import McapWriter
from helpers import checkout_env

RNG = np.random.default_rng(20261213)
TOPICS = ('a', 'b/c', 'd', 'e')
GROUPS = {'a': 0, 'b/c': 1, 'd': 1, 'e': 0}
SCHEMAS = {'a': 'S1', 'b/c': 'S2', 'd': 'S1', 'e': 'S3'}


def random_batches(n_batches=400):
    """(topic, log times, sequences, datas) of batches of 1..40 messages of 0..600 bytes,
    times not sorted within a topic (the bus delivers some late), sequences beyond 32 bits
    and negative (the writer wraps them)."""
    out = []
    for _ in range(n_batches):
        topic = TOPICS[RNG.integers(len(TOPICS))]
        n = int(RNG.integers(1, 41))
        times = RNG.integers(0, 10**12, n).tolist()
        seqs = RNG.integers(-2**33, 2**33, n).tolist()
        datas = [RNG.bytes(int(k)) for k in RNG.integers(0, 600, n)]
        out.append((topic, times, seqs, datas))
    return out


def write(path, batches, metadata=()):
    w = McapWriter(path, 'test')
    cids = {t: w.channel(t, SCHEMAS[t], f'schema of {SCHEMAS[t]}'.encode(), GROUPS[t])
            for t in TOPICS}
    for topic, times, seqs, datas in batches:
        w.add(cids[topic], times, seqs, datas)
    for name, mapping in metadata:
        w.metadata(name, mapping)
    w.close()
    return path


def expected(batches):
    """topic -> [(log_time, sequence, data)] in the order written."""
    out = defaultdict(list)
    for topic, times, seqs, datas in batches:
        out[topic] += [(t, s & 0xFFFFFFFF, d) for t, s, d in zip(times, seqs, datas)]
    return out


def streamed(path_or_bytes):
    """topic -> [(log_time, sequence, data)] as mcap's StreamReader reads it (CRCs checked),
    as far as it can; and whether it stopped on an error."""
    data = path_or_bytes if isinstance(path_or_bytes, bytes) else open(path_or_bytes, 'rb').read()
    out, channels = defaultdict(list), {}
    try:
        for rec in StreamReader(io.BytesIO(data), validate_crcs=True).records:
            if isinstance(rec, Channel):
                channels[rec.id] = rec.topic
            elif isinstance(rec, Message):
                # publish time = log time, as the writer promises
                assert rec.publish_time == rec.log_time
                out[channels[rec.channel_id]].append((rec.log_time, rec.sequence, rec.data))
    except Exception:           # noqa: BLE001 (whatever the library raises for a cut file)
        return out, True
    return out, False


@pytest.fixture(scope='module', autouse=True)
def small_chunks():
    """Chunks of 16 kB instead of 1 MB, so a test file has many."""
    saved, mcapwriter.CHUNK_BYTES = mcapwriter.CHUNK_BYTES, 1 << 14
    yield
    mcapwriter.CHUNK_BYTES = saved


@pytest.fixture(scope='module')
def written(tmp_path_factory):
    batches = random_batches()
    path = write(tmp_path_factory.mktemp('mcap') / 'w.mcap', batches,
                 [('run', {'seed': '1', 'text': 'é\n{}'}), ('bus', {})])
    return path, batches


def test_the_mcap_library_reads_back_exactly_what_was_written(written):
    path, batches = written
    got, failed = streamed(path)
    assert not failed and got == expected(batches)
    with open(path, 'rb') as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        stats = summary.statistics
        by_topic = {summary.channels[c].topic: n for c, n in stats.channel_message_counts.items()}
        assert by_topic == {t: len(m) for t, m in expected(batches).items()}
        assert stats.message_count == sum(len(b[3]) for b in batches)
        assert stats.channel_count == len(TOPICS)
        assert stats.schema_count == len(set(SCHEMAS.values()))
        times = [t for b in batches for t in b[1]]
        assert (stats.message_start_time, stats.message_end_time) == (min(times), max(times))
        assert stats.chunk_count == len(summary.chunk_indexes) > 10
        schemas = {summary.channels[c].topic: summary.schemas[summary.channels[c].schema_id]
                   for c in summary.channels}
        assert all(schemas[t].name == SCHEMAS[t] and schemas[t].encoding == 'jsonschema' and
                   schemas[t].data == f'schema of {SCHEMAS[t]}'.encode() for t in TOPICS)
        # the indexed (seeking) reader, one topic at a time
        for topic in TOPICS:
            read = [(m.log_time, m.sequence, m.data)
                    for _, _, m in reader.iter_messages(topics=[topic], log_time_order=False)]
            assert sorted(read) == sorted(expected(batches)[topic])
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        assert meta == {'run': {'seed': '1', 'text': 'é\n{}'}, 'bus': {}}


def test_the_summary_crc_covers_the_summary_and_the_footer(written):
    data = written[0].read_bytes()
    foot = len(data) - 8 - 29
    op, length, start, offsets, crc = struct.unpack_from('<BQQQI', data, foot)
    # the mcap spec: CRC-32 of the summary and summary offset sections and of the footer up
    # to the CRC itself
    assert (op, length) == (2, 20) and start < offsets < foot and crc != 0
    assert zlib.crc32(data[foot:foot + 25], zlib.crc32(data[start:foot])) == crc


def test_chunk_and_message_indexes_point_at_their_records(written):
    path, batches = written
    data = path.read_bytes()
    summary = make_reader(io.BytesIO(data)).get_summary()
    group_of = {c: GROUPS[ch.topic] for c, ch in summary.channels.items()}
    seen = 0
    for ci in summary.chunk_indexes:
        chunk = next(StreamReader(io.BytesIO(data[ci.chunk_start_offset:]), skip_magic=True,
                                  emit_chunks=True).records)
        # opcode and length, times, size and CRC, compression, records
        assert isinstance(chunk, Chunk) and ci.chunk_length == \
            9 + 28 + 4 + len(chunk.compression) + 8 + len(chunk.data)
        records, _ = get_chunk_data_stream(chunk, validate_crc=True)
        records = bytes(records.read(chunk.uncompressed_size))
        assert (ci.compression, ci.uncompressed_size) == ('zstd', len(records))
        # one group per chunk: the channels a reader can skip never share a chunk with others
        assert len({group_of[c] for c in ci.message_index_offsets}) == 1
        index_end = ci.chunk_start_offset + ci.chunk_length
        for cid, offset in ci.message_index_offsets.items():
            index = next(StreamReader(io.BytesIO(data[offset:]), skip_magic=True).records)
            assert isinstance(index, MessageIndex) and index.channel_id == cid
            times = [t for t, _ in index.records]
            assert times == sorted(times)          # in log time order, as readers expect
            for t, at in index.records:
                message = next(StreamReader(io.BytesIO(records[at:]), skip_magic=True).records)
                assert (message.channel_id, message.log_time) == (cid, t)
            seen += len(index.records)
            index_end = max(index_end, offset + 15 + 16 * len(index.records))
        assert index_end == ci.chunk_start_offset + ci.chunk_length + ci.message_index_length
        assert ci.message_start_time <= ci.message_end_time
    assert seen == sum(len(b[3]) for b in batches)


def test_read_messages_reads_what_was_written(written):
    path, batches = written
    want = expected(batches)
    for wanted in (TOPICS, ('a', 'd'), ('a', 'e')):
        log = read_messages(path.read_bytes(), wanted)
        assert log.finished and log.error is None and log.topics == set(TOPICS)
        assert log.data == {t: [d for _, _, d in want[t]] for t in wanted}
        # the others counted too; with ('a', 'e') group 1's chunks from their indexes
        assert log.counts == {t: len(m) for t, m in want.items()}


def test_a_predicate_keeps_its_topics_with_their_times_and_channels(tmp_path):
    """Messages with publish times of their own (a replay copies a log's messages with
    theirs) read back as the mcap library reads them, with topics, sequence numbers and
    times asked for by a predicate; and each channel's schema."""
    batches = random_batches(200)
    path = tmp_path / 'times.mcap'
    w = McapWriter(path, 'test')
    cids = {t: w.channel(t, SCHEMAS[t], f'schema of {SCHEMAS[t]}'.encode(), GROUPS[t])
            for t in TOPICS}
    written = defaultdict(list)
    for topic, times, seqs, datas in batches:
        publish = RNG.integers(0, 10**12, len(times)).tolist()
        w.add(cids[topic], times, seqs, datas, publish)
        written[topic] += [(t, p, s & 0xFFFFFFFF, d)
                           for t, p, s, d in zip(times, publish, seqs, datas)]
    w.close()
    with open(path, 'rb') as f:
        library = defaultdict(list)
        for _, channel, m in make_reader(f).iter_messages(log_time_order=False):
            library[channel.topic].append((m.log_time, m.publish_time, m.sequence, m.data))
    assert library == written
    keeps = lambda topic: topic != 'b/c'     # noqa: E731
    log = read_messages(path.read_bytes(), keeps, keeps, keeps)
    assert set(log.data) == set(log.log_times) == set(TOPICS) - {'b/c'}
    for t in log.data:
        assert list(zip(log.log_times[t], log.publish_times[t], log.sequences[t],
                        log.data[t])) == written[t], t
    assert log.counts['b/c'] == len(written['b/c'])
    assert log.channels == {t: mcapreader.Channel('json', SCHEMAS[t], 'jsonschema',
                                                  f'schema of {SCHEMAS[t]}'.encode())
                            for t in TOPICS}


def test_chunks_of_topics_not_asked_for_are_not_read(written):
    path, _ = written
    data = bytearray(path.read_bytes())
    summary = make_reader(io.BytesIO(bytes(data))).get_summary()
    ci = next(c for c in summary.chunk_indexes if GROUPS[summary.channels[
        next(iter(c.message_index_offsets))].topic] == 1)
    data[ci.chunk_start_offset + ci.chunk_length - 100] ^= 0x55      # damage a group-1 chunk
    # counted from its indexes, unread: no error; but reading group 1 meets the damage
    log = read_messages(bytes(data), ('a', 'e'))
    assert log.finished and log.error is None
    assert 'chunk' in read_messages(bytes(data), ('d',)).error


def test_a_file_cut_anywhere_reads_as_far_as_the_mcap_library_reads_it(written):
    data = written[0].read_bytes()
    cuts = sorted(set(RNG.integers(8, len(data), 60).tolist()) | {len(data) - 1, 2000})
    for cut in cuts:
        part = data[:cut]
        ref, failed = streamed(part)
        log = read_messages(part, TOPICS)
        # the same messages as the library up to its first error: whole chunks only
        assert {t: d for t, d in log.data.items() if d} == \
            {t: [m[2] for m in ms] for t, ms in ref.items()}, cut
        assert not log.finished and log.read_to <= cut
        # a cut inside a record is an error; at a record boundary only the footer is missing
        assert (log.error is not None) == (log.read_to < cut) and failed


def test_a_corrupt_chunk_stops_the_reading_there(written):
    path, batches = written
    data = bytearray(path.read_bytes())
    summary = make_reader(io.BytesIO(bytes(data))).get_summary()
    ci = summary.chunk_indexes[len(summary.chunk_indexes) // 2]
    data[ci.chunk_start_offset + ci.chunk_length - 100] ^= 0x55      # in its zstd data
    log = read_messages(bytes(data), TOPICS)
    assert log.read_to == ci.chunk_start_offset and 'chunk' in log.error
    # what came before it is all there
    before = [c for c in summary.chunk_indexes if c.chunk_start_offset < ci.chunk_start_offset]
    assert sum(log.counts.values()) == sum(indexed(data, c) for c in before)


def indexed(data, chunk_index):
    """The number of messages the message indexes of a chunk list."""
    return sum(len(next(StreamReader(io.BytesIO(bytes(data[o:])), skip_magic=True).records)
                   .records) for o in chunk_index.message_index_offsets.values())


@pytest.mark.parametrize('compression', [CompressionType.ZSTD, CompressionType.LZ4,
                                         CompressionType.NONE, None])
def test_files_of_the_mcap_writer_are_read(tmp_path, compression):
    """Logs written by the library (older recorders, or re-written with the mcap tools): any
    chunk compression it makes, or no chunks at all (None)."""
    batches = random_batches(100)
    path = tmp_path / 'lib.mcap'
    with open(path, 'wb') as f:
        w = Writer(f, chunk_size=1 << 14, compression=compression or CompressionType.NONE,
                   use_chunking=compression is not None)
        w.start()
        schemas = {name: w.register_schema(name, 'jsonschema', b'{}')
                   for name in sorted(set(SCHEMAS.values()))}
        cids = {t: w.register_channel(t, 'json', schemas[SCHEMAS[t]]) for t in TOPICS}
        for topic, times, seqs, datas in batches:
            for t, s, d in zip(times, seqs, datas):
                w.add_message(cids[topic], t, d, t, s & 0xFFFFFFFF)
        w.finish()
    ref, failed = streamed(path)
    for wanted in (TOPICS, ('a',)):
        log = read_messages(path.read_bytes(), wanted)
        assert log.finished and log.error is None and not failed
        assert log.data == {t: [m[2] for m in ref[t]] for t in wanted}
        # every topic counted, though its Channel record may be inside a chunk
        assert log.counts == {t: len(ref[t]) for t in TOPICS}


def test_an_unsupported_compression_is_named(written, tmp_path):
    data = written[0].read_bytes()
    # the first chunk's compression string, 'zstd', made 'brot' (a same-length name)
    at = data.index(b'\x04\x00\x00\x00zstd')
    bad = data[:at] + b'\x04\x00\x00\x00brot' + data[at + 8:]
    with pytest.raises(UnsupportedCompression, match="'brot'.*zstd, lz4 and uncompressed"):
        read_messages(bad, TOPICS)


def test_an_open_chunk_is_written_within_flush_s(tmp_path, monkeypatch):
    monkeypatch.setattr(mcapwriter, 'FLUSH_S', 0.05)
    w = McapWriter(tmp_path / 'f.mcap', 'test')
    cid = w.channel('a', 'S', b'{}')
    w.add(cid, [1], [1], [b'first'])
    # an open chunk is not in the file yet (the writer still holds it)...
    assert read_messages((tmp_path / 'f.mcap').read_bytes(), ('a',)).data['a'] == []
    time.sleep(0.06)
    w.add(cid, [2], [2], [b'second'])
    # ...but once FLUSH_S has passed the next batch closes it: both on disk, unfinished file
    log = read_messages((tmp_path / 'f.mcap').read_bytes(), ('a',))
    assert log.data['a'] == [b'first', b'second'] and not log.finished and log.error is None
    w.close()


WRITER = '''
import sys, time
from gfbench.log.mcapwriter import McapWriter
w = McapWriter(sys.argv[1], 'test')
cid = w.channel('a', 'S', b'{}')
n = 0
while True:
    w.add(cid, list(range(n, n + 10)), list(range(n, n + 10)), [b'x' * 1000] * 10)
    n += 10
    if n % 1000 == 0:
        print(n, flush=True)
        time.sleep(0.01)
'''


def test_a_write_that_fails_names_the_file(tmp_path):
    class FullDisk:
        def write(self, data):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

        def close(self):
            pass
    w = McapWriter(tmp_path / 'f.mcap', 'test')
    w._file = FullDisk()
    # the recorder's last words must say which file could not be written, not only why
    with pytest.raises(OSError, match=r"No space left on device: '.*f\.mcap'"):
        w.metadata('m', {'k': 'v'})


def test_a_writer_killed_hard_leaves_its_finished_chunks(tmp_path):
    path = tmp_path / 'killed.mcap'
    p = subprocess.Popen([sys.executable, '-c', WRITER, str(path)], stdout=subprocess.PIPE,
                         text=True, env=checkout_env())
    # a few 1 MB chunks out (the child has the module's own chunk size), then SIGKILL
    while int(p.stdout.readline()) < 5000:
        pass
    p.send_signal(signal.SIGKILL)
    p.wait(10)
    data = path.read_bytes()
    log = read_messages(data, ('a',))
    ref, _ = streamed(data)
    # no footer; every finished chunk read, as the library reads them; the messages in order
    assert not log.finished and len(log.data['a']) == len(ref['a']) >= 3000
    assert log.data['a'] == [b'x' * 1000] * len(ref['a'])
