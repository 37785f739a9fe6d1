"""The recorder process: everything a run puts on the bus, into one MCAP file
(gfbench.log.runlog).

It joins like a consumer (its token says its subscribers are ready; it acks the IMU
samples it has written, so the bench never outruns the log), decodes every frame of every
batch with the same parser as the nav (counting what is malformed) and logs each frame as
one message, adds the LocationFix tracks and the derived Foxglove channels
(gfbench.log.foxglove), and finishes the file when the run is over: the
bench has ended, every other consumer has ended or left, and what they said they published
has arrived (or nothing more came for QUIET_S). SIGINT/SIGTERM finish the file early.
With --foxglove it serves the run to Foxglove as it logs it (gfbench.procs.live).
See docs/mcap.md.
"""
import signal
import threading
import time
from pathlib import Path

import numpy as np

from gfbench.bus import rundocs
from gfbench.bus.flow import Acker, Presence, announce, parse_ack
from gfbench.bus.integrity import BusHealth
from gfbench.bus.session import Inbox, on_bus
from gfbench.cli.env import env
from gfbench.log.foxglove import FoxgloveChannels
from gfbench.log.runlog import LogWriter, sigma_enu_m
from gfbench.mavlink.wire import (
    STREAMS,
    MalformedFrame,
    codec,
    decode,
    ins_stream,
    times_s,
)
from gfbench.perf.budget import BUDGET
from gfbench.procs.live import LiveServer, address_argument, run_channels
from gfbench.procs.process import (
    add_process_arguments,
    exit_now,
    module_main,
    run_process,
    stderr_log,
)
from nav.states import INS_KINDS

ROLE = 'record'
QUIET_S = 1.0
POLL_S = 0.2            # how often a waiting recorder looks at its stop flag
# Stopped (SIGTERM, fly ending a failed run), the recorder still logs what has reached it,
# for at most this long: a recorder behind the bench holds the run's last seconds and the
# failed process's error document in its queue. Below supervise.STOP_GRACE_S (SIGKILL).
DRAIN_S = 5.0
# an INS's solution streams -> (the INS, which of its streams)
_NAV_TOPICS = {ins_stream(ins, s): (ins, s) for ins in INS_KINDS
               for s in ('nav/state', 'nav/sigma')}


class Recording:
    """One run's log: bus samples in (handle(topic, payload)), MCAP records out (a
    mcaplog.LogWriter), progress out (ack(n, t_s, done)); left() gives the roles whose
    processes have left the bus. No bus in here: tests drive it directly."""

    def __init__(self, out, ack, log, left=frozenset):
        self.out, self.ack, self.log, self.left = out, ack, log, left
        self.health = BusHealth(log)
        self.start = None
        self.ends = {}
        self.t_s = None             # the latest sim time seen: the log time of what has none
        # per INS, its nav states waiting for their sigma (seq -> position)
        self.states = {ins: {} for ins in INS_KINDS}
        self.imu = 0
        self.done_sent = False
        self.problems = []
        self.derived = FoxgloveChannels(out.messages)     # poses, errors, events

    def problem(self, text):
        self.problems.append(text)
        self.log(text)

    def handle(self, topic, payload):
        if topic in STREAMS:
            self._frames(topic, payload)
        elif topic == 'control' or topic.startswith('ack/'):
            self._document(topic, payload)
        else:
            err = MalformedFrame('unexpected', f"a sample on {topic}, which is no stream of a run")
            self.health.bad(topic, err)
            self.out.malformed(topic, err, payload, self.t_s)

    def _frames(self, topic, payload):
        with BUDGET.section('decode'):
            records, header_seqs, errors = decode(payload, topic)
        for e in errors:
            self.health.bad(topic, e)
            self.out.malformed(topic, e, payload, self.t_s)
        if len(records):
            self.frames(topic, records, header_seqs)

    def frames(self, topic, records, header_seqs):
        """Decoded frames of a stream (header_seqs: their MAVLink header seqs), as handle()
        has them: counted, logged, tracked, derived from, acked (a replay hands over its
        recorded records so)."""
        c = codec(topic)
        if 'seq' in c.fieldnames:
            seqs = records['seq'].tolist()
            self.health.observe_run(topic, records['seq'])
        else:                       # HIL messages: the stream's MAVLink header seq
            seqs = [self.health.observe(topic, s, bits=8)[0] for s in header_seqs]
        t_s = times_s(records, c).tolist()
        self.t_s = t_s[-1]
        with BUDGET.section('log'):         # JSON, records, chunks, zstd
            self.out.frames(topic, c, records, t_s, seqs)
        with BUDGET.section('tracks'):
            self._track(topic, records, t_s)
        with BUDGET.section('derived'):
            self.derived.frames(topic, records, t_s)
        if topic == 'imu':
            # one ack per batch: every sample of it is logged by now
            self.imu += len(records)
            self.ack(self.imu, self.t_s, False)
            self._maybe_done()

    def _track(self, topic, records, t_s):
        """The LocationFix tracks (Foxglove's map)."""
        if topic == 'truth':
            self.out.locations('truth/fix', t_s, records['lat_rad'], records['lon_rad'],
                               records['h_m'])
        elif topic == 'gps' and self.start is not None:
            g = self.start['gps']
            lat, lon = np.radians(records['lat'] / 1e7), np.radians(records['lon'] / 1e7)
            h = records['alt'] / 1e3
            sigma = ([sigma_enu_m(la, hh, g['sigma_lat_rad'], g['sigma_lon_rad'], g['sigma_h_m'])
                      for la, hh in zip(lat.tolist(), h.tolist())]
                     if g['sigma_lat_rad'] is not None else None)
            self.out.locations('gps/fix', t_s, lat, lon, h, sigma)
        elif topic in _NAV_TOPICS:
            ins, stream = _NAV_TOPICS[topic]
            states = self.states[ins]
            if stream == 'nav/state':
                states.update(zip(records['seq'].tolist(),
                                  records[['lat_rad', 'lon_rad', 'h_m']].tolist()))
                return
            fixes = [(t, states.pop(seq), sigma_r) for seq, t, sigma_r in
                     zip(records['seq'].tolist(), t_s, records['sigma_r'].tolist())
                     if seq in states]
            if fixes:
                t, position, sigma_r = zip(*fixes)
                lat, lon, h = np.array(position).T
                self.out.locations(ins_stream(ins, 'nav/fix'), t, lat, lon, h,
                                   [sigma_enu_m(la, hh, *s) for la, hh, s in
                                    zip(lat.tolist(), h.tolist(), sigma_r)])

    def _document(self, topic, payload):
        try:
            doc = rundocs.decode(payload) if topic == 'control' else parse_ack(payload)
        except ValueError as e:
            err = MalformedFrame('garbage', str(e))
            self.health.bad(topic, err)
            self.out.malformed(topic, err, payload, self.t_s)
            return
        t_s = doc.get('t_s') if isinstance(doc.get('t_s'), (int, float)) else self.t_s
        self.out.document(topic, doc, t_s)
        if topic != 'control':
            return
        self.derived.document(doc)
        if doc['type'] == 'start' and self.start is None:
            self.start = doc
            self.out.metadata('gfbench.run', doc)
        elif doc['type'] == 'end':
            self.ends[doc['role']] = doc
            self._maybe_done()
        elif doc['type'] == 'error':
            self.problem(f"{doc['role']} failed: {doc.get('message')}")

    # -- the end ---------------------------------------------------------------------------
    def _published(self, role):
        return self.ends[role]['published'] if role in self.ends else {}

    def _has_all_of(self, role):
        return all(self.health.received(name) >= n for name, n in self._published(role).items())

    def _maybe_done(self):
        """Once all of the bench's samples are in: tell it we are done (flow.Credits)."""
        if not self.done_sent and 'bench' in self.ends and self._has_all_of('bench'):
            self.ack(self.imu, self.t_s, True)
            self.done_sent = True

    def _others(self):
        consumers = self.start['consumers'] if self.start else []
        return [r for r in consumers if r != ROLE]

    def waiting_only_for_stragglers(self):
        """Every process has ended or left: only late samples could still come."""
        left = self.left()
        return all(r in self.ends or r in left for r in ['bench'] + self._others())

    def complete(self):
        roles = ['bench'] + self._others()
        return all(r in self.ends and self._has_all_of(r) for r in roles)

    def finish(self, cut_short=()):
        """Write the bus summary (a message and metadata); returns it. The caller closes
        the LogWriter. cut_short: why the recording ended before the run did, which only
        the recorder knows (gfbench.mcaplog reports it from the summary)."""
        for why in cut_short:
            self.problem(why)
        if not self.done_sent and not cut_short:
            # the bench has ended and the stragglers are given up: let it leave. Cut short,
            # the recorder only leaves, and the bench ends the run naming it (flow.Credits)
            self.ack(self.imu, self.t_s, True)
        for role in ['bench'] + self._others():
            if role not in self.ends:
                self.problem(f"no end document from {role}: the run did not finish")
        published = {name: n for role in ['bench'] + self._others()
                     for name, n in self._published(role).items()}
        bus = self.health.summary(published)
        for name, row in bus['streams'].items():
            if row['lost']:
                self.problem(f"{name}: {row['lost']} messages lost")
        self.derived.close()
        summary = {**bus, 'problems': list(self.problems), 'cut_short': list(cut_short)}
        self.out.summary(summary, self.t_s)
        return summary


class Recorder:
    """Recording on a zenoh session: subscribe, announce, record until the run is over."""

    def __init__(self, session, keys, path, log=stderr_log(ROLE), tee=None):
        """tee: a live.LiveServer that gets what the log gets, or None."""
        self.keys, self.log, self._session = keys, log, session
        # one subscriber: the publication order holds within one only (bus)
        self._inbox = Inbox(session, keys.everything)
        self._acker = Acker(session, keys, ROLE)
        self._presence = Presence(session, keys, claim=ROLE)
        self.log_file = LogWriter(path, tee=tee)
        self._token = announce(session, keys, ROLE)

    def _ack(self, n, t_s, done):
        if done:
            self._acker.send(n, t_s, done=True)
        else:
            self._acker.progress(n, t_s)

    def run(self, stop=None):
        """Record until the run is over (or stop is set); returns the bus summary."""
        stop = stop or threading.Event()
        rec = Recording(self.log_file, self._ack, self.log, lambda: self._presence.left)
        quiet, drain_until = 0.0, None
        try:
            while not rec.complete():
                if stop.is_set():
                    drain_until = drain_until or time.monotonic() + DRAIN_S
                    item = self._inbox.get(0) if time.monotonic() < drain_until else None
                    if item is None:
                        break
                else:
                    item = self._inbox.get(POLL_S)
                if item is None:
                    self.log_file.flush()       # a quiet bus: what came is on disk
                    quiet += POLL_S
                    if rec.waiting_only_for_stragglers() and quiet >= QUIET_S:
                        break
                    continue
                quiet = 0.0
                key, payload = item
                topic = self.keys.topic(key)
                rec.handle(topic, payload)
                if topic == 'control' and rec.start:    # (follow() is idempotent)
                    self._acker.follow(rec.start)
            cut_short = [why for cond, why in (
                (stop.is_set() and not rec.complete(),
                 "the recorder was stopped before the run was over"),
                (not on_bus(self._session),
                 "the recorder lost the zenoh bus (no router or peer reachable)")) if cond]
            return rec.finish(cut_short)
        finally:
            self.log_file.close()


LOGS = 'logs/'


def log_path(out, run_id):
    """The file to record run_id into: out itself, or, where out is a directory (one that
    exists, or a path ending in /), <run-id>-<UTC time>.mcap in it: so a run id used again
    (docker compose's default, say) starts a log of its own; none is written over (mcaplog)."""
    if out.endswith('/') or Path(out).is_dir():
        return Path(out) / f"{run_id}-{time.strftime('%Y%m%dT%H%M%SZ', time.gmtime())}.mcap"
    return Path(out)


def add_arguments(p):
    p.add_argument('--out', default=env('OUT', LOGS), metavar='FILE.mcap|DIR/',
                   help=f'the MCAP file to write, or a directory to write it in (default '
                        f'$GFBENCH_OUT, else {LOGS}); an existing file is never written over')
    p.add_argument('--foxglove', type=address_argument, metavar='[HOST:]PORT',
                   help='also serve the run to Foxglove over WebSocket there (gfbench.procs.live)')
    add_process_arguments(p)


def run(args):
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())     # finish the file, then exit

    def body(session, keys, log):
        path = log_path(args.out, keys.run_id)
        path.parent.mkdir(parents=True, exist_ok=True)
        tee = (LiveServer(*args.foxglove, f'gfbench {keys.run_id}', run_channels())
               if args.foxglove else None)
        recorder = Recorder(session, keys, path, log, tee)
        log(f"recording run {keys.run_id} into {path}"
            + (f", serving it on {tee.url}" if tee else ''))
        summary = recorder.run(stop)
        log(f"wrote {path}: {sum(r['received'] for r in summary['streams'].values())} "
            f"messages, {summary['malformed_total']} malformed samples")
    return run_process(ROLE, args, body)


def main(argv=None):
    return module_main('gfbench record', __doc__, add_arguments, run, argv)


if __name__ == '__main__':
    exit_now(main())
