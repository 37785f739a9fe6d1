"""`gfbench watch --run-id R`: serve a run on the bus to Foxglove while it flies.

A recording of the run (recorder.Recording, the recorder's own decoding and channels,
gfbench.log.foxglove's derived ones included) without a file, its messages served by a
live server (gfbench.procs.live.LiveServer). It is no consumer of the run: it joins no
flow control and acks nothing, so the bench never waits for it, and it may join late
(then the run's start document has gone by: the GPS track waits for it in vain, and the
'enu' frame is anchored at the first truth record it sees). It ends when the run is over
(every process ended or gone), or when interrupted. See docs/mcap.md.
"""
import signal
import threading

from gfbench.bus.flow import Presence
from gfbench.bus.session import BusError, Inbox, RunKeys, bus_config, open_session
from gfbench.log.runlog import LogWriter
from gfbench.procs.live import (
    DEFAULT_ADDRESS,
    LiveError,
    LiveServer,
    address,
    address_argument,
    how_to_connect,
    run_channels,
)
from gfbench.procs.process import (
    EXIT_FAILED,
    add_process_arguments,
    exit_now,
    module_main,
    start_lifeline,
    stderr_log,
)
from gfbench.procs.recorder import POLL_S, QUIET_S, Recording

ROLE = 'watch'


def serve_run(session, keys, server, log, stop=None):
    """Serve the run of keys to server until it is over (as the recorder judges: every
    process ended or gone) or stop is set; returns the recording. Closes the server."""
    stop = stop or threading.Event()
    out = LogWriter(None, tee=server)
    presence = Presence(session, keys)
    inbox = Inbox(session, keys.everything)
    rec = Recording(out, lambda *_: None, log, lambda: presence.left)
    quiet = 0.0
    try:
        while not stop.is_set() and not rec.complete():
            item = inbox.get(POLL_S)
            if item is None:
                quiet += POLL_S
                if rec.start is not None and rec.waiting_only_for_stragglers() \
                        and quiet >= QUIET_S:
                    break
                continue
            quiet = 0.0
            key, payload = item
            rec.handle(keys.topic(key), payload)
        rec.derived.close()
        return rec
    finally:
        out.close()


def add_arguments(p):
    p.add_argument('--foxglove', type=address_argument, default=address(DEFAULT_ADDRESS),
                   metavar='[HOST:]PORT',
                   help=f'where to serve Foxglove WebSocket (default {DEFAULT_ADDRESS}; '
                        'port 0: any free one)')
    add_process_arguments(p)


def run(args):
    """Not a run's process (process.run_process): a watcher's failure is its own, never
    an error document of the run it watches."""
    log = stderr_log(ROLE)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    if args.lifeline:
        start_lifeline()
    keys = RunKeys(args.run_id)
    try:
        server = LiveServer(*args.foxglove, f'gfbench {keys.run_id}', run_channels())
    except LiveError as e:
        log(f"error: {e}")
        return EXIT_FAILED
    try:
        with open_session(bus_config(args)) as session:
            log(f"serving run {keys.run_id} on {server.url} ({how_to_connect(server.url)})")
            rec = serve_run(session, keys, server, log, stop)
    except BusError as e:
        server.close()
        log(f"error: {e}")
        return EXIT_FAILED
    log(f"run {keys.run_id} is over: stopped serving" if rec.complete() else
        f"stopped serving run {keys.run_id}")
    return 0


def main(argv=None):
    return module_main('gfbench watch', __doc__, add_arguments, run, argv)


if __name__ == '__main__':
    exit_now(main())
