"""The nav process: nav.runner.NavRunner fed from the bus, its solution published back.
One process per INS of the run (--ins): the GF-INS on the GF array's samples, or the gyro
reference INS on the reference IMU's, each with its own streams and role
(wire.ins_stream, wire.nav_role).

The nav applies exactly the sequence gfbench.offline.pipeline.stream() defines, whatever
order zenoh delivers the keys in, so its output equals the offline navigate() bit for bit:
each GF_IMU carries gps_before, and an IMU sample is held until fixes 0 .. gps_before-1
have been applied. A fix that never comes cannot stall the run: when nothing at all has
arrived for STALL_S, the oldest held sample goes ahead without it, and the fix counts as
lost (or late, if it turns up after all).

What one incoming batch produced goes out as one bus sample per stream. Malformed frames
are counted and skipped (gfbench.bus.integrity); IMU samples that arrive after a later one,
or twice, are dropped and counted (reordered, duplicates). NavFeed is that logic alone,
with no bus. See docs/bus.md.
"""
from collections import deque

import numpy as np

from bench.sensors import imu_array
from gfbench.bus import rundocs
from gfbench.bus.flow import Acker, Presence, announce
from gfbench.bus.integrity import BusHealth
from gfbench.bus.session import Inbox, declare_publisher
from gfbench.mavlink.wire import (
    Encoder,
    MalformedFrame,
    covariance_records,
    decode,
    gps_from,
    innovation_records,
    ins_stream,
    nav_records,
    nav_role,
)
from gfbench.offline.pipeline import gyro_config, nav_config
from gfbench.perf.budget import BUDGET
from gfbench.procs.process import (
    add_process_arguments,
    exit_now,
    module_main,
    run_process,
    stderr_log,
)
from gfbench.procs.realtime import Deadlines, off_the_clock, on_the_clock, summary_line
from nav.gyro_imu import GyroImu
from nav.runner import NavRunner, warm_up_ins
from nav.states import INNOVATION_DTYPE, INS_KINDS

ROLE = 'nav'        # the GF-INS's; another INS's: nav_role(ins)
# an INS's: ins_stream(ins, ..)
NAV_STREAMS = ('nav/state', 'nav/sigma', 'nav/covariance', 'nav/innovation')
QUIET_S = 1.0       # after the bench's end document: how long to wait for stragglers
STALL_S = 2.0       # nothing arriving while samples are held: their missing fix is lost


class NavFeed:
    """One run's nav of one INS: payloads in (handle: 'control', 'gps', and 'imu' for the
    samples of this INS's IMU), wire records out (publish(stream, records), on this INS's
    stream names, see wire.nav_records), progress out (ack(n_samples, t_s))."""

    def __init__(self, publish, ack, log, config_file=None, ins='gf'):
        self.publish, self.ack, self.log = publish, ack, log
        self.config_file = config_file      # the nav config (None: nav/defaults.toml)
        self.ins = ins
        self.role = nav_role(ins)
        self.streams = {name: ins_stream(ins, name) for name in NAV_STREAMS}
        self.health = BusHealth(log)
        self.start = None
        self.early = []             # data that overtook the start document
        self.runner = None
        self.held = deque()         # runs of samples awaiting fixes: (t_s, seq, gps_before, A)
        self.fixes = {}             # fix index -> GPS_DTYPE record, not yet applied
        self.next_fix = 0           # fixes below this index have been applied or given up
        self.consumed = 0           # IMU samples fed to the runner
        self.t_s = None
        self.published = dict.fromkeys(self.streams.values(), 0)
        self.bench_end = None
        self.deadlines = None       # realtime.Deadlines of a real-time run

    @property
    def ending(self):
        return self.bench_end is not None

    def _fixes_all_in(self):
        """The bench has ended and every fix it published has arrived: a fix still missing
        is lost, not late."""
        return self.ending and \
            self.health.received('gps') >= self.bench_end['published'].get('gps', 0)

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
            self._begin(rundocs.RunStart.from_document(doc))
        elif doc['type'] == 'end' and doc['role'] == 'bench':
            self.bench_end = doc
            self._release()

    def _begin(self, start):
        d = start.doc
        if self.ins not in start.ins:
            raise rundocs.ControlError(f"run {d['run_id']} flies {', '.join(start.ins)}, not "
                                       f"{self.ins}: this nav process has nothing to do")
        self.start = start
        profile = start.profile
        cfg = nav_config(profile, d['grade'], d['filter'], self.config_file)
        if self.ins == 'gyro':
            cfg, imu = gyro_config(cfg, profile.imu, d['gyro_grade']), GyroImu()
        else:
            imu = imu_array(profile.imu)
        self.runner = NavRunner(cfg, imu, profile.imu.rate_hz, start.start_of(self.ins))
        self.gps_context = start.gps_context
        if d.get('realtime'):
            self.deadlines = Deadlines(d['realtime'], 1.0 / profile.imu.rate_hz,
                                       scheduling=on_the_clock())
        what = (f"the gyro INS ({d['gyro_grade']} gyros, {d['grade']} accelerometers)"
                if self.ins == 'gyro' else f"the GF-INS ({d['grade']} sensors)")
        self.log(f"run {d['run_id']}: {d['profile_name']}, seed {d['seed']}, {what}, "
                 f"{cfg.mode} filter, {d['imu_samples']} IMU samples")
        early, self.early = self.early, []
        for name, payload in early:
            self._data(name, payload)

    def _data(self, name, payload):
        with BUDGET.section('decode'):
            records, seqs, errors = decode(payload, name)
        for e in errors:
            self.health.bad(name, e)
        self.frames(name, records, seqs)

    def frames(self, name, records, seqs):
        """Decoded frames of 'imu' or 'gps' (seqs: their MAVLink header seqs), once the start
        document has come: as handle() has them (a replay hands over its recorded records so)."""
        if name == 'imu':
            m = self.runner.array.size
            wrong = records['count'] != m
            for seq, count in zip(records['seq'][wrong].tolist(), records['count'][wrong].tolist()):
                self.health.bad(name, MalformedFrame('unexpected', f"GF_IMU {seq} has {count} "
                                                     f"accelerometers, the run's array {m}"))
            if wrong.any():
                records = records[~wrong]
            late = self.health.observe_run('imu', records['seq'])
            for seq in records['seq'][late].tolist():
                self.log(f"IMU sample {seq} arrived after later ones, or twice: dropped")
            if late.any():
                records = records[~late]
            if len(records):
                # a run of samples, handed to the runner in pieces as their fixes come
                self.held.append((records['t_s'], records['seq'], records['gps_before'],
                                  records['accel'][:, :m]))
                if self.deadlines:
                    for seq in records['seq'].tolist():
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
        """Feed the held samples whose fixes are all here, in order, a piece at a time: the
        leading samples of the oldest run that need the same fixes."""
        runner = self.runner
        while self.held:
            t_s, seq, before, A = self.held[0]
            need = int(before[0])
            waiting = need > self.next_fix and any(i not in self.fixes
                                                   for i in range(self.next_fix, need))
            if waiting and not (force or self._fixes_all_in()):
                break
            # forced, the first sample goes without its missing fixes; the samples after
            # it that need no other fix then follow as usual
            force = False
            for i in range(self.next_fix, need):
                fix = self.fixes.pop(i, None)
                if fix is not None:
                    with BUDGET.section('filter'):
                        runner.on_gps(fix)
                else:
                    self.log(f"IMU sample {seq[0]} goes ahead without GPS fix {i} "
                             f"({sum(len(run[0]) for run in self.held)} samples held)")
            self.next_fix = max(self.next_fix, need)
            k = int(np.argmax(before != need)) or len(before)
            with BUDGET.section('filter'):
                runner.on_imu(t_s[:k], A[:k])
            if self.deadlines:
                for n, t in zip(seq[:k].tolist(), t_s[:k].tolist()):
                    self.deadlines.processed(n, t)
            if k == len(before):
                self.held.popleft()
            else:
                self.held[0] = (t_s[k:], seq[k:], before[k:], A[k:])
            self.consumed += k
            self.t_s = float(t_s[k - 1])
            self.ack(self.consumed, self.t_s)
        self._publish_new()

    def _publish_new(self):
        with BUDGET.section('publish'):
            self._publish(self.runner.filter)

    def _publish(self, f):
        if f is None:
            return
        n, name = self.published, self.streams
        if n[name['nav/state']] < len(f.states):
            seq = n[name['nav/state']]
            for stream, records in zip((name['nav/state'], name['nav/sigma'],
                                        name['nav/covariance']),
                                       (*nav_records(seq, f.states[seq:]),
                                        covariance_records(seq, f.covariances[seq:]))):
                self.publish(stream, records)
                n[stream] += len(records)
        if n[name['nav/innovation']] < len(f.innovations):
            seq = n[name['nav/innovation']]
            records = innovation_records(seq, np.array(f.innovations[seq:],
                                                       dtype=INNOVATION_DTYPE))
            self.publish(name['nav/innovation'], records)
            n[name['nav/innovation']] += len(records)

    # -- the end ---------------------------------------------------------------------------
    def done(self):
        """Every IMU sample the bench published has arrived and been fed."""
        return (self.ending and not self.held
                and self.health.received('imu') >= self.bench_end['published']['imu'])

    def finish(self):
        """Feed whatever is still held; the nav's end document."""
        if self.deadlines:
            off_the_clock()
        if self.runner is None:
            raise rundocs.ControlError("the run ended before its start document arrived")
        if self.bench_end is None:
            raise rundocs.ControlError("the bench left before its end document arrived")
        while self.held:        # nothing more is coming: what waits for a lost fix goes now
            self._release(force=True)
        return rundocs.end_document(self.role, self.start.doc['run_id'], self.t_s,
                                    dict(self.published), summary=self.runner.results()[2],
                                    consumed=self.consumed,
                                    bus=self.health.summary(self.bench_end['published']),
                                    realtime=self.deadlines and self.deadlines.summary())


class NavNode:
    """NavFeed of one INS on a zenoh session: subscribe, announce, run, publish the end
    document."""

    def __init__(self, session, keys, log=stderr_log(ROLE), ins='gf'):
        self.keys, self.log, self.ins = keys, log, ins
        role = nav_role(ins)
        # a subscriber each, so that the router sends this process nothing else (the truth
        # is a third of the bench's samples); the order across them does not matter: the
        # samples wait for their fixes (gps_before) and for the start document, and the end
        # is known from the published counts
        self._names = {keys.stream(ins_stream(ins, 'imu')): 'imu', keys.stream('gps'): 'gps',
                       keys.control: 'control'}
        self._inbox = Inbox(session, *self._names)
        streams = [ins_stream(ins, name) for name in NAV_STREAMS]
        self._pubs = {name: declare_publisher(session, keys.stream(name)) for name in streams}
        self._encoders = {name: Encoder(name) for name in streams}
        self._control = declare_publisher(session, keys.control)
        self._acker = Acker(session, keys, role)
        self._presence = Presence(session, keys, claim=role)
        # last: a token seen means the subscribers above are in place (flow.Presence)
        self._token = announce(session, keys, role)

    def _publish(self, name, records):
        self._pubs[name].put(self._encoders[name].frames(records))

    def run(self):
        """Process one run from its start document to its end; returns the nav end document."""
        # numba's cached kernels take ~0.25 s to load on first use: load them while the bench
        # starts up (samples queue meanwhile), not on the run's first samples or deadlines
        with BUDGET.section('kernels'):
            warm_up_ins(self.ins)
        feed = NavFeed(self._publish, self._acker.progress, self.log, ins=self.ins)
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
            name = names[key]
            feed.handle(name, payload)
            if name == 'control' and feed.start:      # (follow() is idempotent)
                self._acker.follow(feed.start.doc)
        doc = feed.finish()
        self._control.put(rundocs.encode(doc))
        self._acker.send(feed.consumed, feed.t_s, done=True)
        return doc


def add_arguments(p):
    p.add_argument('--ins', choices=INS_KINDS, default='gf',
                   help='the INS this process runs: gf (the GF-INS, default) or gyro (the gyro '
                        'reference INS, on the reference IMU the bench adds for it)')
    add_process_arguments(p)


def run(args):
    def body(session, keys, log):
        doc = NavNode(session, keys, log, args.ins).run()
        log(f"done: {doc['consumed']} IMU samples, {doc['summary'].get('fixes', 0)} fixes, "
            f"{doc['bus']['malformed_total']} malformed samples skipped")
        if doc['realtime']:
            log(summary_line(doc['realtime']))
    return run_process(nav_role(args.ins), args, body)


def main(argv=None):
    return module_main('gfbench nav', __doc__, add_arguments, run, argv)


if __name__ == '__main__':
    exit_now(main())
