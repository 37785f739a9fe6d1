"""The nav process: nav.runner.NavRunner fed from the bus, its solution published back.

Order: the nav applies exactly the sequence gfbench.pipeline.stream() defines, whatever
order zenoh delivers the keys in. Each GF_IMU carries gps_before, the number of fixes the
bench published before it; an IMU sample is held until fixes 0 .. gps_before-1 have been
applied (fixes are numbered by their stream's sequence). So the nav output equals the
offline navigate() bit for bit. A fix that never comes (lost) cannot stall the run: held
samples make the bench wait for credits, so when nothing at all has arrived for STALL_S
the missing fix is not on its way; the oldest sample then goes ahead without it, and the
fix counts as lost (or late, if it turns up after all). The same happens at the end.

Bus samples are batches of frames (wire); what the nav publishes goes out batched the same
way: whatever one incoming batch produced, one bus sample per stream. Malformed frames are
counted and skipped (integrity); IMU samples that arrive after a later one are dropped and
counted as reordered (the filter integrates in sample order). NavFeed is that logic alone,
with no bus: tests drive it with payloads in any order.
"""
import sys
from collections import deque

import numpy as np

from bench.sensors import imu_array
from nav.filter import INNOVATION_DTYPE, nav_dtype
from nav.runner import NavRunner, warm_up

from . import control
from .bus import Inbox, declare_publisher
from .flow import Acker, Presence
from .integrity import BusHealth
from .pipeline import nav_config
from .proc import add_process_arguments, run_process, stderr_log, module_main
from .realtime import Deadlines, summary_line
from .wire import Encoder, decode, gps_from, innovation_records, nav_records

ROLE = 'nav'
NAV_STREAMS = ('nav/state', 'nav/sigma', 'nav/innovation')
QUIET_S = 1.0       # after the bench's end document: how long to wait for stragglers
STALL_S = 2.0       # nothing arriving while samples are held: their missing fix is lost


class NavFeed:
    """One run's nav: payloads in (handle), wire records out (publish(stream, records),
    see wire.nav_records), progress out (ack(n_samples, t_s))."""

    def __init__(self, publish, ack, log):
        self.publish, self.ack, self.log = publish, ack, log
        self.health = BusHealth(log)
        self.start = None
        self.early = []             # data that overtook the start document
        self.runner = None
        self.held = deque()         # IMU samples waiting for their fixes
        self.fixes = {}             # fix index -> GPS_DTYPE record, not yet applied
        self.next_fix = 0           # fixes below this index have been applied or given up
        self.consumed = 0           # IMU samples fed to the runner
        self.t_s = None
        self.published = dict.fromkeys(NAV_STREAMS, 0)
        self.bench_end = None
        self.deadlines = None       # realtime.Deadlines of a real-time run

    @property
    def ending(self):
        return self.bench_end is not None

    # -- arrival ---------------------------------------------------------------------------
    def handle(self, name, payload):
        if name == 'control':
            self._document(payload)
        elif self.runner is None:
            self.early.append((name, payload))
        else:
            self._data(name, payload)

    def _document(self, payload):
        doc = self.health.document(payload)
        if doc is None:
            return
        if doc['type'] == 'start' and self.start is None:
            self._begin(control.RunStart.from_document(doc))
        elif doc['type'] == 'end' and doc['role'] == 'bench':
            self.bench_end = doc
            self._release()

    def _begin(self, start):
        self.start, d = start, start.doc
        profile = start.profile
        cfg = nav_config(profile, d['grade'], d['filter'])
        array = imu_array(profile.imu)
        self.runner = NavRunner(cfg, array, profile.imu.rate_hz, start.nav_start)
        self.state_dtype = nav_dtype(array.size)
        self.gps_context = start.gps_context
        if d.get('realtime'):
            # first use costs ~0.2 s (numba's cache, numpy): pay it in the start document's
            # lead time, not on the first samples' deadlines
            warm_up(cfg, array, profile.imu.rate_hz)
            self.deadlines = Deadlines(d['realtime'], 1.0 / profile.imu.rate_hz)
        self.log(f"run {d['run_id']}: {d['profile_name']}, seed {d['seed']}, {d['grade']} "
                 f"sensors, {cfg.mode} filter, {d['imu_samples']} IMU samples")
        early, self.early = self.early, []
        for name, payload in early:
            self._data(name, payload)

    def _data(self, name, payload):
        records, seqs, errors = decode(payload, name)
        for e in errors:
            self.health.bad(name, e)
        if name == 'imu':
            for t_s, seq, before, count, A in zip(records['t_s'].tolist(),
                                                  records['seq'].tolist(),
                                                  records['gps_before'].tolist(),
                                                  records['count'].tolist(), records['accel']):
                if self.health.observe('imu', seq)[1]:
                    self.log(f"IMU sample {seq} arrived after later ones: dropped")
                    continue
                self.held.append((t_s, seq, before, A[:count]))
                if self.deadlines:
                    self.deadlines.received(seq)
        else:
            fixes = gps_from(records, self.gps_context)
            for fix, seq in zip(fixes, seqs):
                index = self.health.observe('gps', seq, bits=8)[0]
                if index < self.next_fix:
                    self.log(f"GPS fix {index} arrived after the samples that needed it: "
                             "dropped")
                    continue
                self.fixes[index] = fix
        self._release()

    # -- feeding the runner ----------------------------------------------------------------
    def give_up(self):
        """Nothing is arriving: the oldest held sample goes ahead without its missing fixes."""
        if self.held:
            self._release(force=True)

    def _release(self, force=False):
        runner = self.runner
        while self.held:
            t_s, seq, before, A = self.held[0]
            waiting = before > self.next_fix and any(i not in self.fixes
                                                     for i in range(self.next_fix, before))
            if waiting and not (force or self.ending):
                break
            force = False
            for i in range(self.next_fix, before):
                fix = self.fixes.pop(i, None)
                if fix is not None:
                    runner.on_gps(fix)
                else:
                    self.log(f"IMU sample {seq} goes ahead without GPS fix {i} "
                             f"({len(self.held)} samples held)")
            self.next_fix = max(self.next_fix, before)
            runner.on_imu(t_s, A)
            if self.deadlines:
                self.deadlines.processed(seq, t_s)
            self.held.popleft()
            self.consumed += 1
            self.t_s = t_s
            self.ack(self.consumed, self.t_s)
        self._publish_new()

    def _publish_new(self):
        f = self.runner.filter
        if f is None:
            return
        n = self.published
        if n['nav/state'] < len(f.states):
            seq = n['nav/state']
            for name, records in zip(('nav/state', 'nav/sigma'),
                                     nav_records(seq, np.array(f.states[seq:],
                                                               dtype=self.state_dtype))):
                self.publish(name, records)
                n[name] += len(records)
        if n['nav/innovation'] < len(f.innovations):
            seq = n['nav/innovation']
            records = innovation_records(seq, np.array(f.innovations[seq:],
                                                       dtype=INNOVATION_DTYPE))
            self.publish('nav/innovation', records)
            n['nav/innovation'] += len(records)

    # -- the end ---------------------------------------------------------------------------
    def done(self):
        """Every IMU sample the bench published has arrived and been fed."""
        return (self.ending and not self.held
                and self.health.received('imu') >= self.bench_end['published']['imu'])

    def finish(self):
        """Feed whatever is still held; the nav's end document."""
        if self.runner is None:
            raise control.ControlError("the run ended before its start document arrived")
        if self.bench_end is None:
            raise control.ControlError("the bench left before its end document arrived")
        self._release()
        return control.end_document(ROLE, self.start.doc['run_id'], self.t_s,
                                    dict(self.published), summary=self.runner.results()[2],
                                    consumed=self.consumed,
                                    bus=self.health.summary(self.bench_end['published']),
                                    realtime=self.deadlines and self.deadlines.summary())


class NavNode:
    """NavFeed on a zenoh session: subscribe, announce, run, publish the end document."""

    def __init__(self, session, keys, log=stderr_log(ROLE)):
        self.keys, self.log = keys, log
        # one subscriber for all of them: zenoh keeps one subscriber's samples in publish
        # order, not those of several (bus)
        self._names = {keys.stream('imu'): 'imu', keys.stream('gps'): 'gps',
                       keys.control: 'control'}
        self._inbox = Inbox(session, keys.streams_one_level)
        self._pubs = {name: declare_publisher(session, keys.stream(name)) for name in NAV_STREAMS}
        self._encoders = {name: Encoder(name) for name in NAV_STREAMS}
        self._control = declare_publisher(session, keys.control)
        self._acker = Acker(session, keys, ROLE)
        self._presence = Presence(session, keys)
        # last: a token seen means the subscribers above are in place (flow.Presence)
        self._token = session.liveliness().declare_token(keys.alive(ROLE))

    def _publish(self, name, records):
        self._pubs[name].put(self._encoders[name].frames(records))

    def run(self):
        """Process one run from its start document to its end; returns the nav end document."""
        feed = NavFeed(self._publish, self._acker.progress, self.log)
        names, idle = self._names, 0.0
        while not feed.done():
            item = self._inbox.get(QUIET_S)
            if item is None:
                if feed.ending:
                    break           # the bench has ended and nothing more is coming
                self._presence.check(('bench',))
                idle += QUIET_S
                if idle >= STALL_S:
                    feed.give_up()
                continue
            idle = 0.0
            key, payload = item
            name = names.get(key)
            if name:                # the run's other one-level keys (truth) are not ours
                feed.handle(name, payload)
                if name == 'control' and feed.start:      # (follow() is idempotent)
                    self._acker.follow(feed.start.doc)
        doc = feed.finish()
        self._control.put(control.encode(doc))
        self._acker.send(feed.consumed, feed.t_s, done=True)
        return doc


def add_arguments(p):
    add_process_arguments(p)


def run(args):
    def body(session, keys, log):
        doc = NavNode(session, keys, log).run()
        log(f"done: {doc['consumed']} IMU samples, {doc['summary'].get('fixes', 0)} fixes, "
            f"{doc['bus']['malformed_total']} malformed samples skipped")
        if doc['realtime']:
            log(summary_line(doc['realtime']))
    return run_process(ROLE, args, body)


def main(argv=None):
    return module_main('gfbench nav', __doc__, add_arguments, run, argv)


if __name__ == '__main__':
    sys.exit(main())
