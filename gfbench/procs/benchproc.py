"""The bench process: fly the profile, make the sensor outputs, publish them in stream order.

The flight and its sensors are made piece by piece (gfbench.offline.pipeline.SensorStream)
and each piece is published as soon as it is made, so the nav and the recorder work while
JSBSim flies on. IMU samples go out in batches of --batch samples per bus sample (0.5 s of
flight by default; 1 in real time), each carrying the number of GPS fixes the nav applies
before it (gps_before); each fix goes out before the batch that first needs it. Truth
goes out with the batch of its sample, every truth_every samples (GF_TRUTH and
HIL_STATE_QUATERNION). The consumers named in the start document must join before
anything is sent and ack their progress (gfbench.bus.flow); JSBSim flies on up to
FLY_AHEAD_SAMPLES ahead of the bus before the bench waits for them, and the bench leaves
once every consumer has all of the run. See docs/bus.md.
"""
import argparse
from collections import deque
from dataclasses import dataclass

import numpy as np

from bench.profile import GRADES, load_profile
from bench.truth import CHUNK_SAMPLES
from gfbench.bus import flow, rundocs
from gfbench.bus.session import declare_publisher
from gfbench.cli.args import gyro_grade_argument, ins_list, seed_argument
from gfbench.cli.env import env
from gfbench.mavlink.wire import (
    Encoder,
    gps_records,
    hil_records,
    imu_records,
    ins_stream,
    nav_role,
    truth_records,
)
from gfbench.offline.pipeline import DEFAULT_GYRO_GRADE, SensorStream, gps_before, nav_config
from gfbench.procs.process import (
    add_process_arguments,
    exit_now,
    module_main,
    run_process,
    stderr_log,
)
from gfbench.procs.realtime import Pacer, off_the_clock, on_the_clock
from nav.config import MODES
from nav.states import INS_KINDS

BENCH_STREAMS = ('imu', 'gps', 'truth', 'truth/hil')
REFERENCE_STREAM = ins_stream('gyro', 'imu')    # the reference IMU's, when a gyro INS flies
DEFAULT_TRUTH_RATE_HZ = 10.0    # the nav's output rate: every nav state has its truth
# Lockstep batches: IMU samples of this many truth intervals per bus sample (0.5 s of
# flight by default). Each zenoh message costs the publisher, the router and every
# subscriber tens of microseconds, whatever its size; fewer, larger ones are what keeps
# `fly` near JSBSim's own speed (make bench).
BATCH_TRUTH_INTERVALS = 5
# Real time: the bench flies all it may hold (FLY_AHEAD_SAMPLES) before the first sample is
# due; a longer flight's next pieces are made in the gaps between samples (Pacer.wait's
# idle), in pieces of this many samples: a piece made when a sample is due makes it late by
# what the piece takes (on a loaded machine 0.25 s of flight: 2-5 ms, 1 s: 12-30 ms; 20 s:
# 130 ms; docs/realtime.md).
REALTIME_PIECE_SAMPLES = 25
# How far the bench flies ahead of what its consumers have taken (then it waits): enough for
# their start-up (~1 s, ~30,000 samples at JSBSim's pace), bounded in memory (~10 MB).
FLY_AHEAD_SAMPLES = 30_000


@dataclass(frozen=True)
class BenchOptions:
    seed: int
    grade: str | None = None            # None: the profile's
    mode: str | None = None             # filter mode; None: nav/defaults.toml's
    truth_rate_hz: float = DEFAULT_TRUTH_RATE_HZ
    window: int = flow.DEFAULT_WINDOW
    ins: tuple[str, ...] = ('gf',)      # the INSs that fly (INS_KINDS): one nav process each
    gyro_grade: str = DEFAULT_GYRO_GRADE    # the reference IMU's gyros, when 'gyro' flies
    consumers: tuple[str, ...] | None = None    # None: the INSs' nav roles and the recorder
    realtime: bool = False              # pace the IMU samples at the wall-clock rate
    batch: int | None = None            # IMU samples per bus sample; None:
                                        # BATCH_TRUTH_INTERVALS truth intervals, 1 in real time


def truth_every(profile, truth_rate_hz):
    """IMU samples per truth record; ControlError unless the rate divides the IMU rate."""
    n = profile.imu.rate_hz / truth_rate_hz if truth_rate_hz > 0 else 0.0
    if abs(n - round(n)) > 1e-9 or round(n) < 1:
        raise rundocs.ControlError(f"truth rate {truth_rate_hz:g} Hz: expected a rate dividing "
                                   f"the IMU rate {profile.imu.rate_hz:g} Hz of {profile.name}")
    return int(round(n))


def batch_size(opts, every):
    if opts.batch is None:
        return 1 if opts.realtime else BATCH_TRUTH_INTERVALS * every
    if opts.batch < 1:
        raise rundocs.ControlError(f"batch {opts.batch}: expected >= 1 IMU sample per bus sample")
    return opts.batch


def consumers(opts):
    """The roles that must join and ack: opts.consumers, or a nav per INS and the recorder."""
    if opts.consumers is not None:
        return opts.consumers
    return (*(nav_role(ins) for ins in opts.ins), 'record')


class _Streams:
    """The bench's publishers, each its own MAVLink link, and what each has sent."""

    def __init__(self, session, keys, names):
        self._put = {name: declare_publisher(session, keys.stream(name)).put for name in names}
        self._enc = {name: Encoder(name) for name in names}
        self.counts = dict.fromkeys(names, 0)

    def send(self, name, records):
        self._put[name](self._enc[name].frames(records))
        self.counts[name] += len(records)


def publish_run(session, keys, profile, opts: BenchOptions, log=stderr_log('bench')):
    """Simulate and publish one run; returns the published counts per stream."""
    every = truth_every(profile, opts.truth_rate_hz)
    batch = batch_size(opts, every)
    cfg = nav_config(profile, opts.grade, opts.mode)
    reference = 'gyro' in opts.ins
    sensors = SensorStream(profile, opts.seed, opts.grade, cfg,
                           REALTIME_PIECE_SAMPLES if opts.realtime else CHUNK_SAMPLES,
                           opts.gyro_grade if reference else None)
    out = _Streams(session, keys, BENCH_STREAMS + ((REFERENCE_STREAM,) if reference else ()))
    control_pub = declare_publisher(session, keys.control)
    roles = consumers(opts)
    credits = flow.Credits(session, keys, roles, opts.window)
    token = flow.announce(session, keys, 'bench')
    flight = _Flight(iter(sensors))
    try:
        # fly on while the consumers start up; nothing goes out before they are here. An
        # air start is known from the first piece on.
        flight.fly()
        while not credits.consumers_here() and flight.fly():
            pass
        credits.wait_for_consumers(log=log)
        while opts.realtime and flight.fly():
            pass
        doc = rundocs.start_document(keys.run_id, sensors, cfg.mode, every, opts.window,
                                     roles, opts.ins)
        pacer = Pacer(doc['t_s']) if opts.realtime else None
        if pacer:
            doc['realtime'] = pacer.document()
        control_pub.put(rundocs.encode(doc))
        if pacer:
            log(f"real time: {flight._samples_ahead} IMU samples made before the first is due; "
                f"pacing under {on_the_clock()}")
        t_end = None
        for name, records, due_s in bus_batches(iter(flight), every, batch,
                                                paced=pacer is not None):
            if name == 'imu':
                k = int(records['seq'][-1])
                # a consumer a window behind (the nav loading its kernels, say): fly on
                # meanwhile, not in real time (a piece made now makes the next samples late)
                while pacer is None and not credits.allows(k) and flight.fly():
                    pass
                credits.wait(k)
                t_end = float(records['t_s'][-1])
            if pacer:
                pacer.wait(due_s, idle=flight.fly)
            out.send(name, records)
        if pacer:
            off_the_clock()
        control_pub.put(rundocs.encode(rundocs.end_document('bench', keys.run_id, t_end,
                                                            out.counts)))
        credits.wait_done()
        return out.counts
    finally:
        token.undeclare()
        credits.close()


class _Flight:
    """The flight's pieces (SensorChunks) as the bus takes them, flown ahead of it on
    request (fly()) by up to FLY_AHEAD_SAMPLES: JSBSim need not wait for the consumers."""

    def __init__(self, chunks):
        self._chunks, self._ahead, self._samples_ahead = chunks, deque(), 0
        self._landed = False

    def fly(self):
        """Fly one more piece; False if FLY_AHEAD_SAMPLES are waiting or the flight is over."""
        if self._landed or self._samples_ahead >= FLY_AHEAD_SAMPLES:
            return False
        chunk = next(self._chunks, None)
        if chunk is None:
            self._landed = True
            return False
        self._ahead.append(chunk)
        self._samples_ahead += len(chunk.truth)
        return True

    def __iter__(self):
        while self._ahead or self.fly():
            chunk = self._ahead.popleft()
            self._samples_ahead -= len(chunk.truth)
            yield chunk


def bus_batches(chunks, every, batch, paced=False):
    """What the bench publishes, in order, from SensorChunks: (stream, wire records, due_s),
    one bus sample each; due_s is the sim time at which it may go out (a fix: when it is
    available; an IMU batch: its last sample's time; truth: its own). GPS fixes go out
    together before the IMU batch that first needs them, or one by one when paced."""
    # the fixes made so far: when each is available, and as wire records
    t_avail, wire_fixes, n_gps, n_truth = np.zeros(0), None, 0, 0
    for chunk in chunks:
        t_avail = np.concatenate([t_avail, chunk.gps['t_avail_s']])
        wire = gps_records(chunk.gps)
        wire_fixes = wire if wire_fixes is None else np.concatenate([wire_fixes, wire])
        t = chunk.truth['t_s']
        before = gps_before(t, t_avail)
        # the wire records of the whole piece at once (its fixes' above), then cut into bus
        # samples
        imu = imu_records(chunk.k0, t, chunk.imu, before)
        ref = (None if chunk.ref_imu is None else
               imu_records(chunk.k0, t, chunk.ref_imu, before))
        k_truth = np.flatnonzero((chunk.k0 + np.arange(len(t))) % every == 0)
        truth = chunk.truth[k_truth]
        wire_truth, wire_hil = truth_records(n_truth, truth), hil_records(truth)
        n_truth += len(truth)
        for i in range(0, len(t), batch):
            j = slice(i, i + batch)
            due = range(n_gps, before[j][-1])
            for part in ([slice(n, n + 1) for n in due] if paced else [slice(due.start, due.stop)]):
                if part.stop > part.start:
                    yield 'gps', wire_fixes[part], float(t_avail[part.start])
            n_gps = due.stop
            yield 'imu', imu[j], float(t[j][-1])
            if ref is not None:
                yield REFERENCE_STREAM, ref[j], float(t[j][-1])
            m = slice(*np.searchsorted(k_truth, [i, i + batch]))
            if m.stop > m.start:
                yield 'truth', wire_truth[m], float(truth['t_s'][m.start])
                yield 'truth/hil', wire_hil[m], float(truth['t_s'][m.start])


def add_arguments(p):
    p.add_argument('profile', nargs='?' if env('PROFILE') else None, default=env('PROFILE'),
                   help='a bundled profile name or a path to a .toml file '
                        '(default $GFBENCH_PROFILE)')
    p.add_argument('--seed', type=seed_argument, required=env('SEED') is None, default=env('SEED'),
                   help='random seed of the sensors (default $GFBENCH_SEED)')
    p.add_argument('--grade', choices=GRADES, help="sensor grade (default: the profile's)")
    p.add_argument('--filter', choices=MODES, dest='filter_mode', help='filter mode (default: nav '
                   'defaults), recorded in the start document for the nav')
    p.add_argument('--truth-rate', type=float, default=DEFAULT_TRUTH_RATE_HZ, metavar='HZ',
                   help=f'truth publication rate (default {DEFAULT_TRUTH_RATE_HZ:g} Hz)')
    p.add_argument('--window', type=int, default=flow.DEFAULT_WINDOW, metavar='SAMPLES',
                   help=f'flow-control window (default {flow.DEFAULT_WINDOW})')
    p.add_argument('--ins', default=('gf',), type=ins_list,
                   help="the INSs that fly, comma-separated: gf (the GF-INS), gyro (the gyro "
                        "reference INS, on a reference IMU this process adds); default gf")
    p.add_argument('--gyro-grade', default=DEFAULT_GYRO_GRADE, type=gyro_grade_argument,
                   help=f'the reference IMU\'s gyro grade (default {DEFAULT_GYRO_GRADE})')
    p.add_argument('--consumers', type=_roles,
                   help='roles that must join and ack before and while publishing '
                        '(default: a nav per INS, and record)')
    p.add_argument('--batch', type=int, metavar='SAMPLES',
                   help=f'IMU samples per bus sample (default: {BATCH_TRUTH_INTERVALS} truth '
                        'intervals, 1 with --realtime)')
    p.add_argument('--realtime', action='store_true',
                   help='publish at the wall-clock rate (default: as fast as the nav takes it)')
    add_process_arguments(p)


def _roles(text):
    valid = (*(nav_role(ins) for ins in INS_KINDS), 'record')
    roles = tuple(r for r in text.split(',') if r)
    bad = [r for r in roles if r not in valid]
    if bad or not roles:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a comma-separated list of "
                                         f"{', '.join(valid)}")
    return roles


def run(args):
    opts = BenchOptions(args.seed, args.grade, args.filter_mode, args.truth_rate, args.window,
                        args.ins, args.gyro_grade, args.consumers, args.realtime, args.batch)

    def body(session, keys, log):
        counts = publish_run(session, keys, load_profile(args.profile), opts, log)
        log(f"published {sum(counts.values())} messages: "
            + ', '.join(f"{n} {name}" for name, n in counts.items()))
    return run_process('bench', args, body)


def main(argv=None):
    return module_main('gfbench bench', __doc__, add_arguments, run, argv)


if __name__ == '__main__':
    exit_now(main())
