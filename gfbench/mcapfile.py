"""MCAP files a batch at a time: a writer of whole batches of messages, a reader of their data.

Why not the mcap library's Writer and StreamReader: they spend tens of µs of Python on each
message (a record object, field-by-field serialisation, a Python object per record read
back), which for a run's ~140,000 messages was most of the recorder's CPU and a second of
every read-back. Here a batch of messages is only kept until its chunk is written, when the
chunk's messages become their records at once (headers packed by numpy, one join), chunks
are compressed and checked by C code (zstandard, zlib.crc32), and reading walks the records
with struct, keeping only the data of the topics asked for and counting the others, from
the message indexes of chunks that hold nothing else. The mcap library stays the reference:
the tests read what McapWriter writes with its StreamReader (CRCs checked) and its indexed
reader, and check every index against the records.

File layout (MCAP spec, https://mcap.dev/spec): magic, Header; Schema and Channel records
(top level, each written as it is registered, so before any chunk holding its messages);
Metadata records; zstd Chunks of Message records, each followed by its Message Index records
(one per channel, sorted by log time); then Data End and the summary: Schemas, Channels,
Statistics (with per-channel counts), Chunk Indexes, Metadata Indexes, Summary Offsets,
Footer (with the summary's CRC), magic. Channels are put in chunk groups: a chunk holds the
messages of one group. Every record reaches the OS whole as it is finished (the file is
unbuffered): a writer killed hard leaves every finished chunk readable.
"""
import struct
import time
import zlib
from collections import Counter
from dataclasses import dataclass, field

import lz4.frame
import numpy as np
import zstandard

MAGIC = b'\x89MCAP0\r\n'
CHUNK_BYTES = 1 << 20           # uncompressed, as the mcap library's Writer makes them
FLUSH_S = 1.0                   # a chunk is closed at least this often: bounded loss on a hard kill
ZSTD_LEVEL = 1                  # on this JSON, smaller and half the CPU of zstd's default 3

# record opcodes
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE = 0x01, 0x02, 0x03, 0x04, 0x05
OP_CHUNK, OP_MESSAGE_INDEX, OP_CHUNK_INDEX = 0x06, 0x07, 0x08
OP_STATISTICS, OP_METADATA, OP_METADATA_INDEX = 0x0B, 0x0C, 0x0D
OP_SUMMARY_OFFSET, OP_DATA_END = 0x0E, 0x0F

_RECORD = struct.Struct('<BQ')                  # opcode, content length
# opcode, length, channel id, sequence, log time, publish time
_MESSAGE_HEADER = struct.Struct('<BQHIQQ')
_MESSAGE_HEAD = _MESSAGE_HEADER.size            # 31: a Message record's bytes before its data
_MESSAGE_LENGTH = _MESSAGE_HEAD - _RECORD.size  # its content length without the data
_MESSAGE_HEADER_DTYPE = np.dtype([('op', 'u1'), ('length', '<u8'), ('channel', '<u2'),
                                  ('sequence', '<u4'), ('log_time', '<u8'),
                                  ('publish_time', '<u8')])    # packed: _MESSAGE_HEADER's layout
_INDEX_ENTRY = np.dtype([('log_time', '<u8'), ('offset', '<u8')])
_FOOTER = struct.Struct('<BQQQI')
_ZSTD = zstandard.ZstdDecompressor()
_DECOMPRESS = {'': lambda data, size: data,
               'zstd': lambda data, size: _ZSTD.decompress(data, max_output_size=size),
               'lz4': lambda data, size: lz4.frame.decompress(data)}


def _record(op, *parts):
    body = b''.join(parts)
    return _RECORD.pack(op, len(body)) + body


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
    sizes = lengths + _MESSAGE_HEAD
    offsets = np.cumsum(sizes) - sizes
    cids = np.repeat(*(np.array(column, np.int64) for column in zip(*c.channels)))
    times = np.array(c.log_times, np.uint64)
    headers = np.empty(n, _MESSAGE_HEADER_DTYPE)
    headers['op'], headers['length'], headers['channel'] = \
        OP_MESSAGE, lengths + _MESSAGE_LENGTH, cids
    headers['sequence'] = np.array(c.sequences, np.int64) & 0xFFFFFFFF
    headers['log_time'] = headers['publish_time'] = times
    records = [None] * (2 * n)
    records[0::2] = headers.view(f'V{_MESSAGE_HEAD}').tolist()     # a bytes object each
    records[1::2] = c.datas
    return b''.join(records), cids, times, offsets


@dataclass
class _Chunk:
    """The messages of a chunk being built, as add() got them: their records are made when
    the chunk is written, all at once."""
    datas: list = field(default_factory=list)
    log_times: list = field(default_factory=list)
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

    def add(self, channel_id, log_times, sequences, datas):
        """Messages of one channel: log times (ns, ints; also their publish times), sequence
        numbers (ints, wrapped to 32 bits), data (bytes each)."""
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
        c.sequences += sequences
        c.channels.append((channel_id, len(datas)))
        c.size += _MESSAGE_HEAD * len(datas) + sum(map(len, datas))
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
            entries = np.empty(len(t), _INDEX_ENTRY)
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
        footer = _FOOTER.pack(OP_FOOTER, 20, summary_start, at, 0)[:-4]
        crc = zlib.crc32(footer, zlib.crc32(data))
        self._write(data, footer, struct.pack('<I', crc), MAGIC)
        self._file.close()


# -- reading -----------------------------------------------------------------------------
class McapError(ValueError):
    """Why a file stops being readable MCAP."""


class UnsupportedCompression(ValueError):
    """A chunk compressed in a way this reader cannot undo: the file as a whole is unreadable
    here, whatever comes before it (read_messages raises it)."""


@dataclass
class Contents:
    """What read_messages found: the data of the messages of the topics asked for (in file
    order), every topic's message count, the topics of the channels registered, how many
    bytes were read as whole records, whether the footer was reached and, if a damaged or
    cut record stopped the reading, why (None if none did)."""
    data: dict
    counts: Counter = field(default_factory=Counter)
    topics: set = field(default_factory=set)
    read_to: int = 0
    finished: bool = False
    error: str | None = None


def read_messages(data, topics):
    """Contents of MCAP bytes (magic included), read as far as the records are whole and
    intact: chunks uncompressed or in zstd or lz4 (UnsupportedCompression for others), their
    CRCs checked. A chunk whose message indexes name only channels of topics not asked for
    is counted from them, unread, when the file's summary has registered every channel
    beforehand (a chunk may hold Channel records: without the summary, skipping one could
    lose a channel)."""
    reader = _Reader(topics)
    out = reader.out
    complete = reader.summary(data)
    pos = len(MAGIC)
    try:
        while True:
            pos = out.read_to = reader.records(data, pos, len(data), top=True)
            if pos == len(data):
                break                       # whole records, but no footer
            op, end = _next_record(data, pos, len(data))
            if op == OP_FOOTER:
                if data[end:end + len(MAGIC)] != MAGIC:
                    raise McapError("no MCAP magic after the footer")
                out.finished = True
                break
            if not (complete and reader.counted(data, end)):
                chunk = _chunk_records(data, pos + _RECORD.size, end)
                reader.records(chunk, 0, len(chunk), top=False)
            pos = out.read_to = end
    except McapError as e:
        out.error = str(e)
    return out


def _next_record(data, pos, end):
    """(opcode, end) of the record at pos, which must lie whole before end."""
    if end - pos < _RECORD.size:
        raise McapError(f"{end - pos} bytes where a record was expected")
    op, length = _RECORD.unpack_from(data, pos)
    if pos + _RECORD.size + length > end:
        raise McapError(f"a record (opcode 0x{op:02x}) of {length} bytes, "
                        f"{end - pos - _RECORD.size} left")
    return op, pos + _RECORD.size + length


def _chunk_records(data, pos, end):
    """The uncompressed records of the Chunk whose content is data[pos:end]."""
    try:
        _, _, size, crc, n = struct.unpack_from('<QQQII', data, pos)
        compression = data[pos + 32:pos + 32 + n].decode()
        (length,) = struct.unpack_from('<Q', data, pos + 32 + n)
    except (struct.error, UnicodeDecodeError):
        raise McapError("a chunk with a corrupt header") from None
    start = pos + 40 + n
    if start + length > end:
        raise McapError("a chunk whose records overrun it")
    decompress = _DECOMPRESS.get(compression)
    if decompress is None:
        raise UnsupportedCompression(f"chunks compressed with {compression!r}: readable are "
                                     "zstd, lz4 and uncompressed ones")
    try:
        records = decompress(data[start:start + length], size)
    except (zstandard.ZstdError, RuntimeError) as e:
        raise McapError(f"a {compression} chunk that does not decompress ({e})") from None
    if len(records) != size:
        raise McapError(f"a chunk of {len(records)} bytes where it says {size}")
    if crc and zlib.crc32(records) != crc:
        raise McapError("a chunk whose CRC does not match its records")
    return records


class _Reader:
    """Channels as they are registered, and the messages of runs of records into Contents."""

    def __init__(self, topics):
        self.out = Contents({t: [] for t in topics})
        self.channels = {}                  # id -> topic

    def summary(self, data):
        """Register the channels of the file's summary; False unless it ends with an intact
        footer and summary (its CRC checked)."""
        foot = len(data) - len(MAGIC) - _FOOTER.size
        if foot < len(MAGIC) or not data.endswith(MAGIC):
            return False
        op, length, start, _, crc = _FOOTER.unpack_from(data, foot)
        if op != OP_FOOTER or length != _FOOTER.size - _RECORD.size or not \
                len(MAGIC) <= start <= foot:
            return False
        if crc and zlib.crc32(data[foot:foot + _FOOTER.size - 4],
                              zlib.crc32(data[start:foot])) != crc:
            return False
        try:
            summary = _Reader(())
            summary.records(data, start, foot, top=False)
        except McapError:
            return False
        self.channels.update(summary.channels)
        self.out.topics |= summary.out.topics
        return True

    def counted(self, data, pos):
        """Count the messages of the chunk whose Message Index records start at pos from
        them, if there are some and they name only channels of topics not asked for."""
        counts = Counter()
        while pos < len(data) and data[pos] == OP_MESSAGE_INDEX:
            try:
                _, end = _next_record(data, pos, len(data))
            except McapError:
                return False                # the walk that reads the chunk will say why
            cid, size = struct.unpack_from('<HI', data, pos + _RECORD.size)
            topic = self.channels.get(cid)
            if topic is None or topic in self.out.data or size % _INDEX_ENTRY.itemsize \
                    or size != end - pos - _RECORD.size - 6:
                return False
            counts[topic] += size // _INDEX_ENTRY.itemsize
            pos = end
        self.out.counts += counts
        return bool(counts)

    def records(self, data, pos, end, top):
        """Read data[pos:end] up to its end, or at the top level up to the next Chunk or
        Footer record; returns where it stopped. Messages before a damaged record count."""
        found = []                          # (channel id, start, end) of each message
        head = _RECORD.unpack_from
        try:
            while pos < end:
                # _next_record inlined: this loop runs once per message
                if end - pos < _RECORD.size:
                    _next_record(data, pos, end)
                op, length = head(data, pos)
                nxt = pos + _RECORD.size + length
                if nxt > end:
                    _next_record(data, pos, end)
                if op == OP_MESSAGE:
                    if length < _MESSAGE_LENGTH:
                        raise McapError(f"a message record of {length} bytes")
                    found.append((data[pos + 9] | data[pos + 10] << 8, pos + _MESSAGE_HEAD, nxt))
                elif op == OP_CHANNEL:
                    self._channel(data, pos + _RECORD.size, nxt)
                elif op in (OP_CHUNK, OP_FOOTER):
                    if not top:
                        raise McapError(f"a record of opcode 0x{op:02x} inside a chunk")
                    return pos
                pos = nxt
            return pos
        finally:
            self._keep(data, found)

    def _keep(self, data, found):
        if not found:
            return
        cids = Counter(cid for cid, _, _ in found)
        for cid, n in cids.items():
            # a message on a channel no record has registered is no run's: skipped
            topic = self.channels.get(cid)
            if topic is not None:
                self.out.counts[topic] += n
        kept = {cid: self.out.data.get(self.channels.get(cid)) for cid in cids}
        for cid, start, end in found:
            if kept[cid] is not None:
                kept[cid].append(data[start:end])

    def _channel(self, data, pos, end):
        """Register the Channel record whose content is data[pos:end]."""
        try:
            cid, _, n = struct.unpack_from('<HHI', data, pos)
            if pos + 8 + n > end:
                raise ValueError
            topic = data[pos + 8:pos + 8 + n].decode()
        except (struct.error, ValueError):
            raise McapError("a corrupt channel record") from None
        self.channels[cid] = topic
        self.out.topics.add(topic)
