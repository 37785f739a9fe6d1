"""The router process: a zenoh session in router mode (zenohd works just as well), serving
the runs of any number of bench, nav and recorder processes until SIGINT or SIGTERM."""
import argparse
import signal
import sys
import threading

from .bus import DEFAULT_ENDPOINT, open_session, router_config
from .proc import stderr_log


def serve(listen, stop):
    """Route on the listen endpoints until stop is set."""
    with open_session(router_config(listen)):
        stderr_log('router')(f"listening on {', '.join(listen)}")
        while not stop.wait(0.5):      # wake now and then: signal handlers run between waits
            pass


def add_arguments(p):
    p.add_argument('--listen', action='append', metavar='ENDPOINT',
                   help=f'endpoint to listen on (repeatable; default {DEFAULT_ENDPOINT})')


def run(args):
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    serve(tuple(args.listen or (DEFAULT_ENDPOINT,)), stop)
    return 0


def main(argv=None):
    p = argparse.ArgumentParser(prog='gfbench router', description=__doc__)
    add_arguments(p)
    return run(p.parse_args(argv))


if __name__ == '__main__':
    sys.exit(main())
