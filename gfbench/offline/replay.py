"""`gfbench replay LOG.mcap`: the nav re-run on a log's recorded sensors, without JSBSim or a bus.

The log's IMU, GPS and start document go through the nav process's own logic
(procs.navproc.NavFeed, which restores the bench's order from gps_before), and the new log
is written the recorder's way (procs.recorder.Recording) for what the replay computes:
every replayed INS's streams and what derives from them (its track, errors, poses; the
events), the documents and the bus summary. Every other channel of the source (truth,
sensors, their tracks and poses: copied()) is copied as recorded, its messages' data,
times and sequence numbers unchanged, not decoded and encoded again. Recording still gets
every recorded record (its bus counts, the truth the errors are taken against), in the
bench's order a stretch of sim time at a time, so a nav state's truth is there before it.
With nothing changed, the new log is the recorded one on every channel but the bus's acks:
a bus run's, or a board's that runs this filter. A changed filter (--filter, --config, or
the code itself) is then tried on exactly the inputs the recorded nav saw. A truncated log
is copied as far as it goes and replayed as far as its inputs are whole, and said so.
`gfbench review OLD NEW` overlays the two. See docs/scoring.md.
"""
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gfbench.bus import rundocs
from gfbench.cli.args import ins_list
from gfbench.cli.errors import guarded
from gfbench.eval.score import format_text, score
from gfbench.log.foxglove import EVENTS
from gfbench.log.runlog import INPUT_STREAMS, LogError, LogWriter, ns, read_run, read_streams
from gfbench.mavlink.wire import codec, ins_stream, times_s
from gfbench.procs.navproc import NavFeed
from gfbench.procs.recorder import Recording, log_path
from nav.config import MODES
from nav.states import INS_KINDS

IMU_BATCH = 1000        # IMU samples per stretch of the replay: any size gives the same output
# what the replay writes itself: every INS's nav topics ('nav/...', 'gyro/nav/...': its
# streams, track, errors and poses), the events, the documents and the bus summary; a bus
# run's acks and malformed samples are its bus's, not the replay's
_OWN = ('control', EVENTS, 'bus/summary', 'bus/malformed')
_OWN_PREFIXES = ('ack/', *(ins_stream(ins, 'nav/') for ins in INS_KINDS))


def copied(topic):
    """Whether a replay copies the source's channel of this topic as recorded: all but the
    ones it writes itself (above)."""
    return topic not in _OWN and not topic.startswith(_OWN_PREFIXES)


@dataclass(frozen=True)
class Replay:
    path: Path                  # the new log
    source: str                 # the log replayed
    truncated: bool             # the source ended early: replayed as far as it went
    problems: tuple[str, ...]   # the source's


def replay(source, out=None, mode=None, config_file=None, log=lambda text: None, ins=None):
    """Replay run log `source` into a new log (out: a file, or a directory; default the
    source's directory) with the filter mode and nav config given (None: the recorded
    run's mode, nav/defaults.toml), for the INSs ins (None: those of the run whose IMU
    the log holds). LogError for a log that cannot be replayed."""
    imu_streams = {name: ins_stream(name, 'imu') for name in INS_KINDS}
    rec = read_streams(source, (*INPUT_STREAMS, *(s for s in imu_streams.values()
                                                  if s not in INPUT_STREAMS)), copied)
    records, seqs = rec.records, rec.sequences
    fed = _complete(rec, imu_streams.values())
    flown = rundocs.RunStart.from_document(rec.start).ins
    held = [name for name in INS_KINDS if fed[imu_streams[name]]]
    ins = ins or tuple(name for name in flown if name in held)
    lacking = [name for name in ins if name not in held]
    if lacking or not ins:
        name = (lacking or flown)[0]
        raise LogError(f"{source}: no IMU samples of the {name} INS in the log (its "
                       f"{imu_streams[name]} channel is missing or empty"
                       + (", or cut before its first GPS fix" if rec.truncated else "")
                       + "): nothing to replay")
    if not len(records['truth']):
        raise LogError(f"{source}: no truth records in the log (cut before the first): a "
                       "replay could not be scored")
    if mode is not None and mode not in MODES:
        raise ValueError(f"filter mode {mode!r}: expected one of {', '.join(MODES)}")
    copies = [_Copy(source, topic, rec.recorded) for topic in sorted(rec.recorded.data)
              if copied(topic) and rec.recorded.data[topic]]
    start = dict(rec.start, ins=list(ins), **({'filter': mode} if mode else {}))
    bench_docs = [d for d in rec.docs if d['role'] == 'bench' and d is not rec.start]
    bench_end = next((d for d in bench_docs if d['type'] == 'end'), None)
    path = log_path(str(out) if out else f"{Path(source).parent}/",
                    f"{start['run_id']}-replay")
    writer = LogWriter(path)
    try:
        recording = Recording(_Without(writer, {c.topic for c in copies}),
                              lambda n, t_s, done: None, log, left=frozenset)
        navs = [NavFeed(lambda stream, out: recording.frames(stream, out, ()),
                        lambda n, t_s: None, log, config_file, name) for name in ins]
        control = rundocs.encode(start)
        recording.handle('control', control)
        for nav in navs:
            nav.handle('control', control)
        inputs = _Inputs(records, seqs, fed, imu_streams.values(), recording, navs)
        main = records[imu_streams[ins[0]]]['t_s']
        for t_s in (*main[IMU_BATCH - 1::IMU_BATCH].tolist(), math.inf):
            for copy in copies:
                copy.until(writer, t_s)
            inputs.until(t_s)
        # a truncated log may lack the bench's end: the navs then end on what they have
        main_fed = fed[imu_streams[ins[0]]]
        end = rundocs.encode(bench_end or rundocs.end_document(
            'bench', start['run_id'], float(main[main_fed - 1]),
            {s: fed.get(s, len(records[s])) for s in records if fed.get(s, len(records[s]))}))
        nav_ends = []
        for nav in navs:
            nav.handle('control', end)
            nav_ends.append(nav.finish())
        for doc in [*bench_docs, *nav_ends]:
            recording.handle('control', rundocs.encode(doc))
        recording.finish()
        writer.metadata('gfbench.replay', {'source': str(source), 'filter': start['filter'],
                                           'config': str(config_file) if config_file else ''})
    finally:
        writer.close()
    return Replay(path, str(source), rec.truncated, rec.problems)


def _complete(rec, imu_streams):
    """How many of each IMU stream's recorded samples the navs get: as far as the inputs are
    whole. A truncated log's streams end at different times (each its own chunks), and an
    IMU sample that needs a fix beyond the last recorded one would go ahead without it,
    which the recorded nav did not do."""
    fixes = (max(rec.sequences['gps']) + 1) if rec.sequences['gps'] else 0
    # (gps_before never falls along a stream: those samples are its first ones)
    return {s: int((rec.records[s]['gps_before'] <= fixes).sum()) if rec.truncated
            else len(rec.records[s]) for s in imu_streams}


class _Inputs:
    """The recorded streams handed to the recording and the navs a stretch of sim time at a
    time, in the bench's order: the fixes the stretch's IMU samples need (each a bus sample
    of its own), the truth, each IMU's samples (to its INS's nav as far as they are whole:
    fed)."""

    def __init__(self, records, seqs, fed, imu_streams, recording, navs):
        self.records, self.seqs, self.fed = records, seqs, fed
        self.recording, self.navs = recording, navs
        self.imu = tuple(imu_streams)
        self.done = dict.fromkeys(records, 0)
        # where a stretch ends in each stream: its times (the fixes' indices) as they grow,
        # so a late record goes with those before it; and the fixes an IMU stream's samples
        # need so far
        self.reach = {s: np.maximum.accumulate(np.asarray(times_s(r, codec(s)), float))
                      for s, r in records.items() if s != 'gps'}
        self.reach['gps'] = np.maximum.accumulate(np.asarray(seqs['gps'], np.int64))
        self.need = {s: np.maximum.accumulate(records[s]['gps_before']) for s in self.imu}

    def until(self, t_s):
        """Hand over every record up to sim time t_s (inf: all that are left); t_s grows
        from one call to the next."""
        ends = {s: self._end(s, t_s) for s in ('truth', 'truth/hil', *self.imu)}
        need = max((int(self.need[s][ends[s] - 1]) for s in self.imu if ends[s]), default=0)
        fixes = len(self.reach['gps']) if t_s == math.inf else \
            int(np.searchsorted(self.reach['gps'], need))
        for i in range(self.done['gps'], fixes):
            self._give('gps', i, i + 1, self.navs)
        self.done['gps'] = fixes
        for s, end in ends.items():
            self._give(s, self.done[s], end,
                       [nav for nav in self.navs if ins_stream(nav.ins, 'imu') == s])
            self.done[s] = end

    def _end(self, stream, t_s):
        reach = self.reach[stream]
        return len(reach) if t_s == math.inf else int(np.searchsorted(reach, t_s, 'right'))

    def _give(self, stream, lo, hi, navs):
        if hi <= lo:
            return
        records = self.records[stream][lo:hi]
        header_seqs = [q % 256 for q in self.seqs[stream][lo:hi]]
        self.recording.frames(stream, records, header_seqs)
        name = 'gps' if stream == 'gps' else 'imu'
        whole = min(hi, self.fed.get(stream, hi)) - lo
        for nav in navs if whole > 0 else ():
            nav.frames(name, records[:whole], header_seqs[:whole])


class _Copy:
    """One channel of the source, copied as recorded a stretch of log time at a time."""

    def __init__(self, source, topic, contents):
        channel = contents.channels[topic]
        if (channel.message_encoding, channel.schema_encoding) != ('json', 'jsonschema'):
            raise LogError(f"{source}: channel {topic} has {channel.message_encoding} messages "
                           f"and a {channel.schema_encoding} schema: a run log's are json and "
                           "jsonschema")
        self.topic, self.schema = topic, json.loads(channel.schema)
        self.datas, self.seqs = contents.data[topic], contents.sequences[topic]
        self.log_ns, self.publish_ns = contents.log_times[topic], contents.publish_times[topic]
        # a late message goes with those before it
        self.reach = np.maximum.accumulate(np.array(self.log_ns, np.uint64))
        self.done = 0

    def until(self, writer, t_s):
        end = len(self.datas) if t_s == math.inf else \
            int(np.searchsorted(self.reach, ns(t_s), 'right'))
        if end > self.done:
            part = slice(self.done, end)
            writer.recorded(self.topic, self.schema, self.datas[part], self.log_ns[part],
                            self.seqs[part], self.publish_ns[part])
            self.done = end


def _unless_copied(method):
    def write(self, topic, *args):
        if topic not in self.copied:
            getattr(self.writer, method)(topic, *args)
    return write


class _Without:
    """The new log's LogWriter as the recording writes into it: without the channels copied
    from the source (the copies are there already)."""

    def __init__(self, writer, copied):
        self.writer, self.copied = writer, copied

    frames, locations, messages = map(_unless_copied, ('frames', 'locations', 'messages'))

    def __getattr__(self, name):
        return getattr(self.writer, name)


# -- the command ---------------------------------------------------------------------------
def add_arguments(p):
    p.add_argument('log', metavar='LOG.mcap', help='a run log written by gfbench fly / record')
    p.add_argument('-o', '--out', metavar='NEW.mcap|DIR/',
                   help="the new log, or a directory for it (default: the log's directory, "
                        "<run-id>-replay-<UTC time>.mcap); never written over")
    p.add_argument('--filter', choices=MODES, dest='filter_mode',
                   help="filter mode (default: the recorded run's)")
    p.add_argument('--config', metavar='NAV.toml',
                   help='a nav config file in place of nav/defaults.toml')
    p.add_argument('--ins', type=ins_list, metavar='gf,gyro',
                   help="the INSs to re-run (default: those of the run whose IMU the log holds)")
    p.add_argument('--json', action='store_true', help="print the new log's score as JSON")


def run(args):
    def body():
        result = replay(args.log, args.out, args.filter_mode, args.config, ins=args.ins)
        for text in result.problems:
            print(f"gfbench replay: {text}", file=sys.stderr)
        doc = score(read_run(result.path))
        if args.json:
            print(json.dumps(doc, indent=2))
        else:
            print(format_text(doc))
            print(f"\nreplayed {result.source}" + (" (truncated: as far as it goes)"
                                                   if result.truncated else "")
                  + f"; new log: {result.path}")
        return 0
    return guarded('replay', body)
