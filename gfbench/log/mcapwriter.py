"""MCAP files a batch at a time: McapWriter writes whole batches of messages.

A batch is kept only until its chunk is written, when the chunk's messages become their
records at once (headers packed by numpy, one join); chunks are compressed (zstd) and
checked (zlib.crc32) by C code. Every record reaches the OS whole as it is finished (the
file is unbuffered): a writer killed hard leaves every finished chunk readable; a chunk is
closed at least every FLUSH_S. The mcap library stays the reference: the tests read what
McapWriter writes with its readers, CRCs and indexes checked. See docs/mcap.md.
"""
import struct
import time
import zlib
from collections import Counter
from dataclasses import dataclass, field

import numpy as np
import zstandard

from gfbench.log.mcapformat import (
    FOOTER,
    INDEX_ENTRY,
    MAGIC,
    MESSAGE_HEAD,
    MESSAGE_HEADER_DTYPE,
    MESSAGE_LENGTH,
    OP_CHANNEL,
    OP_CHUNK,
    OP_CHUNK_INDEX,
    OP_DATA_END,
    OP_FOOTER,
    OP_HEADER,
    OP_MESSAGE,
    OP_MESSAGE_INDEX,
    OP_METADATA,
    OP_METADATA_INDEX,
    OP_SCHEMA,
    OP_STATISTICS,
    OP_SUMMARY_OFFSET,
    RECORD,
)

CHUNK_BYTES = 1 << 20           # uncompressed, as the mcap library's Writer makes them
FLUSH_S = 1.0                   # a chunk is closed at least this often: bounded loss on a hard kill
ZSTD_LEVEL = 1                  # on this JSON, smaller and half the CPU of zstd's default 3


def _record(op, *parts):
    body = b''.join(parts)
    return RECORD.pack(op, len(body)) + body


def _string(text):
    data = text.encode()
    return struct.pack('<I', len(data)) + data


def _prefixed(data, width='<I'):
    return struct.pack(width, len(data)) + data


def _string_map(mapping):
    return _prefixed(b''.join(_string(k) + _string(v) for k, v in mapping.items()))


def _u64_map(mapping):
    """Map<uint16, uint64>."""
    return _prefixed(b''.join(struct.pack('<HQ', k, v) for k, v in mapping.items()))


def _message_records(c):
    """The Message records of a _Chunk, joined; each message's channel id, log time and
    offset in them (numpy arrays). The records' headers are packed by numpy, all at once."""
    n = len(c.datas)
    lengths = np.fromiter(map(len, c.datas), np.int64, n)
    sizes = lengths + MESSAGE_HEAD
    offsets = np.cumsum(sizes) - sizes
    cids = np.repeat(*(np.array(column, np.int64) for column in zip(*c.channels)))
    times = np.array(c.log_times, np.uint64)
    headers = np.empty(n, MESSAGE_HEADER_DTYPE)
    headers['op'], headers['length'], headers['channel'] = \
        OP_MESSAGE, lengths + MESSAGE_LENGTH, cids
    headers['sequence'] = np.array(c.sequences, np.int64) & 0xFFFFFFFF
    headers['log_time'] = times
    headers['publish_time'] = np.array(c.publish_times, np.uint64)
    records = [None] * (2 * n)
    records[0::2] = headers.view(f'V{MESSAGE_HEAD}').tolist()     # a bytes object each
    records[1::2] = c.datas
    return b''.join(records), cids, times, offsets


@dataclass
class _Chunk:
    """The messages of a chunk being built, as add() got them: their records are made when
    the chunk is written, all at once."""
    datas: list = field(default_factory=list)
    log_times: list = field(default_factory=list)
    publish_times: list = field(default_factory=list)
    sequences: list = field(default_factory=list)
    channels: list = field(default_factory=list)    # (channel id, messages) of each add()
    size: int = 0                                   # of its records, uncompressed


class McapWriter:
    """An MCAP file written a batch of messages at a time (see the module docstring).

    Each channel belongs to a chunk group: the messages of a group are chunked together,
    apart from other groups' (so a reader that wants some topics can skip the chunks of
    the others); every group's chunk is closed at least every FLUSH_S."""

    def __init__(self, path, library):
        self.path = str(path)
        self._file = open(self.path, 'xb', buffering=0)     # never over a file already there
        self._offset = 0
        self._zstd = zstandard.ZstdCompressor(level=ZSTD_LEVEL)
        self._schemas = {}                              # name -> id
        self._group_of = {}                             # channel id -> chunk group
        self._summary = {OP_SCHEMA: [], OP_CHANNEL: [], OP_CHUNK_INDEX: [],
                         OP_METADATA_INDEX: []}
        self._counts = Counter()                        # messages per channel id
        self._time_range = None
        self._open = {}                                 # chunk group -> _Chunk
        self._flushed = time.monotonic()
        self._write(MAGIC, _record(OP_HEADER, _string(''), _string(library)))

    def _write(self, *parts):
        """Straight to the OS, whole (a raw file may take less than it is given)."""
        data = memoryview(b''.join(parts))
        self._offset += len(data)
        try:
            while data:
                data = data[self._file.write(data):]
        except OSError as e:        # a full disk, say: which file, for the one reading it
            raise OSError(e.errno, e.strerror, self.path) from None

    def channel(self, topic, schema_name, schema, group=0, message_encoding='json',
                schema_encoding='jsonschema'):
        """Register a channel, and its schema unless one of that name is registered; its id."""
        sid = self._schemas.get(schema_name)
        if sid is None:
            sid = self._schemas[schema_name] = len(self._schemas) + 1
            self._register(OP_SCHEMA, struct.pack('<H', sid), _string(schema_name),
                           _string(schema_encoding), _prefixed(schema))
        cid = len(self._group_of) + 1
        self._group_of[cid] = group
        self._register(OP_CHANNEL, struct.pack('<HH', cid, sid), _string(topic),
                       _string(message_encoding), _string_map({}))
        return cid

    def _register(self, op, *parts):
        record = _record(op, *parts)
        self._summary[op].append(record)
        self._write(record)

    def add(self, channel_id, log_times, sequences, datas, publish_times=None):
        """Messages of one channel: log times (ns, ints), sequence numbers (ints, wrapped to
        32 bits), data (bytes each) and publish times (ns, ints; None: the log times)."""
        if not datas:
            return
        # only list extends here, the records are made per chunk (_write_chunk): most
        # batches are of a few messages, too few for numpy's per-call overhead to pay
        group = self._group_of[channel_id]
        c = self._open.get(group)
        if c is None:
            c = self._open[group] = _Chunk()
        c.datas += datas
        c.log_times += log_times
        c.publish_times += log_times if publish_times is None else publish_times
        c.sequences += sequences
        c.channels.append((channel_id, len(datas)))
        c.size += MESSAGE_HEAD * len(datas) + sum(map(len, datas))
        if time.monotonic() - self._flushed > FLUSH_S:
            self.flush()
        elif c.size >= CHUNK_BYTES:
            self._write_chunk(self._open.pop(group))

    def flush(self):
        """Write the chunks being built, if any, with their message indexes."""
        self._flushed = time.monotonic()
        for c in self._open.values():
            self._write_chunk(c)
        self._open.clear()

    def _write_chunk(self, c):
        data, cids, times, offsets = _message_records(c)
        compressed = self._zstd.compress(data)
        start_time, end_time = int(times.min()), int(times.max())
        chunk = _record(OP_CHUNK, struct.pack('<QQQI', start_time, end_time, len(data),
                                              zlib.crc32(data)),
                        _string('zstd'), _prefixed(compressed, '<Q'))
        start = self._offset
        indexes, index_offsets = [], {}
        at = start + len(chunk)
        # one Message Index per channel, in the order the chunk's first add() of each came
        for cid in dict.fromkeys(cid for cid, _ in c.channels):
            mine = cids == cid
            t, where = times[mine], offsets[mine]
            order = np.argsort(t, kind='stable')
            entries = np.empty(len(t), INDEX_ENTRY)
            entries['log_time'], entries['offset'] = t[order], where[order]
            indexes.append(_record(OP_MESSAGE_INDEX, struct.pack('<H', cid),
                                   _prefixed(entries.tobytes())))
            index_offsets[cid] = at
            at += len(indexes[-1])
            self._counts[cid] += len(entries)
        self._write(chunk, *indexes)
        self._time_range = (start_time, end_time) if self._time_range is None else \
            (min(self._time_range[0], start_time), max(self._time_range[1], end_time))
        self._summary[OP_CHUNK_INDEX].append(_record(
            OP_CHUNK_INDEX, struct.pack('<QQQQ', start_time, end_time, start, len(chunk)),
            _u64_map(index_offsets), struct.pack('<Q', at - start - len(chunk)),
            _string('zstd'), struct.pack('<QQ', len(compressed), len(data))))

    def metadata(self, name, mapping):
        """A Metadata record (str -> str)."""
        record = _record(OP_METADATA, _string(name), _string_map(mapping))
        self._summary[OP_METADATA_INDEX].append(_record(
            OP_METADATA_INDEX, struct.pack('<QQ', self._offset, len(record)), _string(name)))
        self._write(record)

    def close(self):
        """Finish the file: the last chunk, Data End, the summary, the footer."""
        self.flush()
        self._write(_record(OP_DATA_END, struct.pack('<I', 0)))
        summary_start = self._offset
        start, end = self._time_range or (0, 0)
        statistics = _record(OP_STATISTICS, struct.pack(
            '<QHIIIIQQ', sum(self._counts.values()), len(self._schemas), len(self._group_of),
            0, len(self._summary[OP_METADATA_INDEX]), len(self._summary[OP_CHUNK_INDEX]), start,
            end),
            _u64_map(dict(sorted(self._counts.items()))))
        groups = [(op, self._summary[op]) for op in (OP_SCHEMA, OP_CHANNEL)] + \
            [(OP_STATISTICS, [statistics])] + \
            [(op, self._summary[op]) for op in (OP_CHUNK_INDEX, OP_METADATA_INDEX)]
        summary, offsets, at = [], [], summary_start
        for op, records in groups:
            length = sum(map(len, records))
            if length:
                summary += records
                offsets.append(_record(OP_SUMMARY_OFFSET, struct.pack('<BQQ', op, at, length)))
                at += length
        data = b''.join(summary + offsets)
        footer = FOOTER.pack(OP_FOOTER, 20, summary_start, at, 0)[:-4]
        crc = zlib.crc32(footer, zlib.crc32(data))
        self._write(data, footer, struct.pack('<I', crc), MAGIC)
        self._file.close()
