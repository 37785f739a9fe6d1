"""The bench process: fly the profile, make the sensor outputs, publish them in stream order.

simulate() first (the whole flight and its sensors), then the samples of
gfbench.pipeline.stream(run), in exactly that order, each IMU sample stamped with the
number of GPS fixes published before it so the nav can restore the order whatever the bus
does. Truth goes out beside the IMU at truth_every-sample intervals (GF_TRUTH for scoring,
HIL_STATE_QUATERNION for MAVLink tools). The consumers named in the start document must
join before anything is sent, and ack their progress (gfbench.flow): the bench waits for
them, and for every consumer to have all of the run before it leaves.
"""
import argparse
import sys
from dataclasses import dataclass

from bench.profile import GRADES, load_profile
from gfbench import control, flow
from gfbench.bus import declare_publisher
from gfbench.env import env
from gfbench.pipeline import nav_config, simulate, stream
from gfbench.proc import add_process_arguments, run_process, stderr_log, module_main
from gfbench.realtime import Pacer
from gfbench.wire import Link, gps_message, imu_message, truth_messages
from nav.config import MODES

BENCH_STREAMS = ('imu', 'gps', 'truth', 'truth/hil')
DEFAULT_TRUTH_RATE_HZ = 10.0    # the nav's output rate: every nav state has its truth


@dataclass(frozen=True)
class BenchOptions:
    seed: int
    grade: str | None = None            # None: the profile's
    mode: str | None = None             # filter mode; None: nav/defaults.toml's
    truth_rate_hz: float = DEFAULT_TRUTH_RATE_HZ
    window: int = flow.DEFAULT_WINDOW
    consumers: tuple[str, ...] = ('nav', 'record')
    realtime: bool = False              # pace the IMU samples at the wall-clock rate


def truth_every(profile, truth_rate_hz):
    """IMU samples per truth record; ControlError unless the rate divides the IMU rate."""
    n = profile.imu.rate_hz / truth_rate_hz if truth_rate_hz > 0 else 0.0
    if abs(n - round(n)) > 1e-9 or round(n) < 1:
        raise control.ControlError(f"truth rate {truth_rate_hz:g} Hz: expected a rate dividing "
                                   f"the IMU rate {profile.imu.rate_hz:g} Hz of {profile.name}")
    return int(round(n))


def publish_run(session, keys, profile, opts: BenchOptions, log=stderr_log('bench')):
    """Simulate and publish one run; returns the published counts per stream."""
    every = truth_every(profile, opts.truth_rate_hz)
    cfg = nav_config(profile, opts.grade, opts.mode)
    run = simulate(profile, opts.seed, opts.grade, cfg)
    pubs = {name: declare_publisher(session, keys.stream(name)) for name in BENCH_STREAMS}
    links = {name: Link() for name in BENCH_STREAMS}
    control_pub = declare_publisher(session, keys.control)
    credits = flow.Credits(session, keys, opts.consumers, opts.window)
    token = session.liveliness().declare_token(keys.alive('bench'))
    try:
        credits.wait_for_consumers(log=log)
        doc = control.start_document(keys.run_id, run, cfg.mode, every, opts.window,
                                     opts.consumers)
        pacer = Pacer(doc['t_s']) if opts.realtime else None
        if pacer:
            doc['realtime'] = pacer.document()
        control_pub.put(control.encode(doc))
        counts = dict.fromkeys(BENCH_STREAMS, 0)
        imu, gps, truth, hil = (pubs[name].put for name in BENCH_STREAMS)
        imu_link, gps_link, truth_link, hil_link = (links[name] for name in BENCH_STREAMS)
        k = 0
        for item in stream(run):
            if item[0] == 'gps':
                gps(gps_link.frame(gps_message(item[1])))
                counts['gps'] += 1
                continue
            credits.wait(k)
            if pacer:
                pacer.wait(item[1])
            imu(imu_link.frame(imu_message(k, item[1], item[2], counts['gps'])))
            if k % every == 0:
                full, lossy = truth_messages(counts['truth'], run.truth[k])
                truth(truth_link.frame(full))
                hil(hil_link.frame(lossy))
                counts['truth'] += 1
                counts['truth/hil'] += 1
            k += 1
        counts['imu'] = k
        t_end = float(run.truth['t_s'][-1])
        control_pub.put(control.encode(control.end_document('bench', keys.run_id, t_end, counts)))
        credits.wait_done()
        return counts
    finally:
        token.undeclare()
        credits.close()


def add_arguments(p):
    p.add_argument('profile', nargs='?' if env('PROFILE') else None, default=env('PROFILE'),
                   help='a bundled profile name or a path to a .toml file '
                        '(default $GFBENCH_PROFILE)')
    p.add_argument('--seed', type=int, required=env('SEED') is None, default=env('SEED'),
                   help='random seed of the sensors (default $GFBENCH_SEED)')
    p.add_argument('--grade', choices=GRADES, help="sensor grade (default: the profile's)")
    p.add_argument('--filter', choices=MODES, dest='filter_mode', help='filter mode (default: nav '
                   'defaults), recorded in the start document for the nav')
    p.add_argument('--truth-rate', type=float, default=DEFAULT_TRUTH_RATE_HZ, metavar='HZ',
                   help=f'truth publication rate (default {DEFAULT_TRUTH_RATE_HZ:g} Hz)')
    p.add_argument('--window', type=int, default=flow.DEFAULT_WINDOW, metavar='SAMPLES',
                   help=f'flow-control window (default {flow.DEFAULT_WINDOW})')
    p.add_argument('--consumers', default='nav,record', type=_roles,
                   help='roles that must join and ack before and while publishing '
                        '(default nav,record)')
    p.add_argument('--realtime', action='store_true',
                   help='publish at the wall-clock rate (default: as fast as the nav takes it)')
    add_process_arguments(p)


def _roles(text):
    roles = tuple(r for r in text.split(',') if r)
    bad = [r for r in roles if r not in ('nav', 'record')]
    if bad or not roles:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a comma-separated list of nav, "
                                         "record")
    return roles


def run(args):
    opts = BenchOptions(args.seed, args.grade, args.filter_mode, args.truth_rate, args.window,
                        args.consumers, args.realtime)

    def body(session, keys, log):
        counts = publish_run(session, keys, load_profile(args.profile), opts, log)
        log(f"published {sum(counts.values())} messages: "
            + ', '.join(f"{n} {name}" for name, n in counts.items()))
    return run_process('bench', args, body)


def main(argv=None):
    return module_main('gfbench bench', __doc__, add_arguments, run, argv)


if __name__ == '__main__':
    sys.exit(main())
