"""MCAP files read for their data: read_messages keeps the messages of the topics asked for.

The records are walked with struct, keeping only the data of the topics asked for (and,
for those asked, their sequence numbers and times) and counting the others, from the
message indexes of chunks that hold nothing else; a file is read as far as its records are
whole and intact (a truncated or damaged tail is reported, not fatal). Chunks uncompressed,
zstd or lz4. See docs/mcap.md.
"""
import struct
import zlib
from collections import Counter
from dataclasses import dataclass, field

import lz4.frame
import zstandard

from gfbench.log.mcapformat import (
    FOOTER,
    INDEX_ENTRY,
    MAGIC,
    MESSAGE_HEAD,
    MESSAGE_LENGTH,
    OP_CHANNEL,
    OP_CHUNK,
    OP_FOOTER,
    OP_MESSAGE,
    OP_MESSAGE_INDEX,
    OP_SCHEMA,
    RECORD,
)

# a Message record's sequence number, log and publish times: after its opcode, length and
# channel id
_SEQUENCE = struct.Struct('<I')
_SEQUENCE_TIMES = struct.Struct('<IQQ')
_ZSTD = zstandard.ZstdDecompressor()
_DECOMPRESS = {'': lambda data, size: data,
               'zstd': lambda data, size: _ZSTD.decompress(data, max_output_size=size),
               'lz4': lambda data, size: lz4.frame.decompress(data)}


class McapError(ValueError):
    """Why a file stops being readable MCAP."""


class UnsupportedCompression(ValueError):
    """A chunk compressed in a way this reader cannot undo: the file as a whole is unreadable
    here, whatever comes before it (read_messages raises it)."""


@dataclass(frozen=True)
class Channel:
    """A channel as its records register it (its schema's fields None if it has none)."""
    message_encoding: str
    schema_name: str | None
    schema_encoding: str | None
    schema: bytes | None


@dataclass
class Contents:
    """What read_messages found: the data of the messages of the topics asked for (in file
    order), every topic's message count, the topics of the channels registered (and each
    one's Channel), how many bytes were read as whole records, whether the footer was
    reached and, if a damaged or cut record stopped the reading, why (None if none did);
    and, for the topics asked for them, the messages' sequence numbers, log and publish
    times (ns; beside their data)."""
    data: dict
    sequences: dict = field(default_factory=dict)
    counts: Counter = field(default_factory=Counter)
    topics: set = field(default_factory=set)
    read_to: int = 0
    finished: bool = False
    error: str | None = None
    log_times: dict = field(default_factory=dict)
    publish_times: dict = field(default_factory=dict)
    channels: dict = field(default_factory=dict)        # topic -> Channel


def read_messages(data, topics, sequences=(), times=()):
    """Contents of MCAP bytes (magic included), read as far as the records are whole and
    intact: chunks uncompressed or in zstd or lz4 (UnsupportedCompression for others), their
    CRCs checked. A chunk whose message indexes name only channels of topics not asked for
    is counted from them, unread, when the file's summary has registered every channel
    beforehand (a chunk may hold Channel records: without the summary, skipping one could
    lose a channel). `sequences`, `times`: topics asked for whose sequence numbers, or log
    and publish times, to keep too. Each of the three is a collection of topics (each of
    which gets its lists in Contents, empty if the file has no such channel) or a predicate
    of a topic (the topics it accepts get theirs as their channels are registered)."""
    reader = _Reader(topics, sequences, times)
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
                chunk = _chunk_records(data, pos + RECORD.size, end)
                reader.records(chunk, 0, len(chunk), top=False)
            pos = out.read_to = end
    except McapError as e:
        out.error = str(e)
    return out


def _next_record(data, pos, end):
    """(opcode, end) of the record at pos, which must lie whole before end."""
    if end - pos < RECORD.size:
        raise McapError(f"{end - pos} bytes where a record was expected")
    op, length = RECORD.unpack_from(data, pos)
    if pos + RECORD.size + length > end:
        raise McapError(f"a record (opcode 0x{op:02x}) of {length} bytes, "
                        f"{end - pos - RECORD.size} left")
    return op, pos + RECORD.size + length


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


def _selection(topics):
    """(predicate, topics listed beforehand) of a collection of topics or a predicate."""
    if callable(topics):
        return topics, ()
    topics = frozenset(topics)
    return topics.__contains__, topics


class _Reader:
    """Channels as they are registered, and the messages of runs of records into Contents."""

    def __init__(self, topics, sequences=(), times=()):
        self.out = Contents({})
        # (the lists of Contents a topic gets, whether it gets them): data, sequences, times
        self._wanted = []
        for lists, which in (((self.out.data,), topics), ((self.out.sequences,), sequences),
                             ((self.out.log_times, self.out.publish_times), times)):
            keeps, listed = _selection(which)
            self._wanted.append((lists, keeps))
            for topic in listed:
                for d in lists:
                    d[topic] = []
        self.keeps = self._wanted[0][1]
        self.channels = {}                  # id -> topic
        self._schemas = {}                  # id -> (name, encoding, data)

    def summary(self, data):
        """Register the channels of the file's summary; False unless it ends with an intact
        footer and summary (its CRC checked)."""
        foot = len(data) - len(MAGIC) - FOOTER.size
        if foot < len(MAGIC) or not data.endswith(MAGIC):
            return False
        op, length, start, _, crc = FOOTER.unpack_from(data, foot)
        if op != OP_FOOTER or length != FOOTER.size - RECORD.size or not \
                len(MAGIC) <= start <= foot:
            return False
        if crc and zlib.crc32(data[foot:foot + FOOTER.size - 4],
                              zlib.crc32(data[start:foot])) != crc:
            return False
        try:
            summary = _Reader(())
            summary.records(data, start, foot, top=False)
        except McapError:
            return False
        for cid, topic in summary.channels.items():
            self._register(cid, topic, summary.out.channels[topic])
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
            cid, size = struct.unpack_from('<HI', data, pos + RECORD.size)
            topic = self.channels.get(cid)
            if topic is None or self.keeps(topic) or size % INDEX_ENTRY.itemsize \
                    or size != end - pos - RECORD.size - 6:
                return False
            counts[topic] += size // INDEX_ENTRY.itemsize
            pos = end
        self.out.counts += counts
        return bool(counts)

    def records(self, data, pos, end, top):
        """Read data[pos:end] up to its end, or at the top level up to the next Chunk or
        Footer record; returns where it stopped. Messages before a damaged record count."""
        found = []                          # (channel id, start, end) of each message
        head = RECORD.unpack_from
        try:
            while pos < end:
                # _next_record inlined: this loop runs once per message
                if end - pos < RECORD.size:
                    _next_record(data, pos, end)
                op, length = head(data, pos)
                nxt = pos + RECORD.size + length
                if nxt > end:
                    _next_record(data, pos, end)
                if op == OP_MESSAGE:
                    if length < MESSAGE_LENGTH:
                        raise McapError(f"a message record of {length} bytes")
                    found.append((data[pos + 9] | data[pos + 10] << 8, pos + MESSAGE_HEAD, nxt))
                elif op == OP_CHANNEL:
                    self._channel(data, pos + RECORD.size, nxt)
                elif op == OP_SCHEMA:
                    self._schema(data, pos + RECORD.size, nxt)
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
        seqs = {cid: self.out.sequences.get(self.channels.get(cid)) for cid in cids}
        times = {cid: self.out.log_times.get(self.channels.get(cid)) for cid in cids}
        for cid, start, _ in found:
            if times[cid] is not None:
                seq, log_time, publish_time = _SEQUENCE_TIMES.unpack_from(
                    data, start - MESSAGE_HEAD + 11)
                times[cid].append(log_time)
                self.out.publish_times[self.channels[cid]].append(publish_time)
                if seqs[cid] is not None:
                    seqs[cid].append(seq)
            elif seqs[cid] is not None:
                seqs[cid].append(_SEQUENCE.unpack_from(data, start - MESSAGE_HEAD + 11)[0])

    def _channel(self, data, pos, end):
        """Register the Channel record whose content is data[pos:end]."""
        try:
            cid, sid, n = struct.unpack_from('<HHI', data, pos)
            at = pos + 8 + n
            (m,) = struct.unpack_from('<I', data, at)
            if at + 4 + m > end:
                raise ValueError
            topic = data[pos + 8:at].decode()
            encoding = data[at + 4:at + 4 + m].decode()
        except (struct.error, ValueError):
            raise McapError("a corrupt channel record") from None
        self._register(cid, topic, Channel(encoding, *self._schemas.get(sid, (None,) * 3)))

    def _schema(self, data, pos, end):
        """Register the Schema record whose content is data[pos:end]."""
        try:
            sid, n = struct.unpack_from('<HI', data, pos)
            name = data[pos + 6:pos + 6 + n].decode()
            at = pos + 6 + n
            (m,) = struct.unpack_from('<I', data, at)
            encoding = data[at + 4:at + 4 + m].decode()
            at += 4 + m
            (k,) = struct.unpack_from('<I', data, at)
            if at + 4 + k > end:
                raise ValueError
        except (struct.error, ValueError):
            raise McapError("a corrupt schema record") from None
        self._schemas[sid] = (name, encoding, bytes(data[at + 4:at + 4 + k]))

    def _register(self, cid, topic, channel):
        self.channels[cid] = topic
        self.out.topics.add(topic)
        self.out.channels[topic] = channel
        for lists, keeps in self._wanted:
            if keeps(topic):
                for d in lists:
                    d.setdefault(topic, [])
