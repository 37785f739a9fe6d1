"""What every bus process shell shares: logging, exit statuses, the parent lifeline.

A failing process says why on stderr and, while it still can, in an error document on
the run's control key, so the recorder logs it and `fly` can name it (on stderr only if
the run refused it: flow.RoleTaken, its role is another process's). Exit statuses:
0 done, 1 failed, flow.EXIT_PEER_LOST a process it depends on left, 130 interrupted.
With --lifeline (what `fly` passes) a process ends when its stdin closes, i.e. when the
parent that started it is gone however it died: no orphans keep a run half alive.
See docs/processes.md.
"""
import argparse
import os
import signal
import sys
import threading
import traceback

from gfbench.bus import rundocs
from gfbench.bus.flow import EXIT_PEER_LOST, PeerLost, RoleTaken
from gfbench.bus.session import (
    BusError,
    RunKeys,
    add_bus_arguments,
    bus_config,
    declare_publisher,
    lost_bus_message,
    on_bus,
    open_session,
)
from gfbench.perf.budget import BUDGET

EXIT_FAILED = 1
EXIT_INTERRUPTED = 130


def stderr_log(role):
    def log(message):
        print(f"{role}: {message}", file=sys.stderr, flush=True)
    return log


def add_process_arguments(parser):
    """What run_process reads: the bus options and --lifeline."""
    add_bus_arguments(parser)
    parser.add_argument('--lifeline', action='store_true',
                        help='end when stdin closes (set by the parent that starts this process)')


def start_lifeline():
    """SIGTERM this process once stdin reaches end of file (the parent went away)."""
    fd = sys.stdin.fileno()

    def watch():
        # os.read, not sys.stdin: a daemon thread blocked inside a buffered reader makes
        # the interpreter abort at exit
        while os.read(fd, 65536):
            pass
        os.kill(os.getpid(), signal.SIGTERM)
    threading.Thread(target=watch, name='lifeline', daemon=True).start()


def run_process(role, args, body):
    """Join the bus as args say (bus.add_bus_arguments), run body(session, keys, log) and
    turn its outcome into an exit status, reporting failures."""
    log = stderr_log(role)
    BUDGET.started()
    if args.lifeline:
        start_lifeline()
    keys = RunKeys(args.run_id)
    try:
        cfg = bus_config(args)
        session = open_session(cfg)
    except BusError as e:
        log(f"error: {e}")
        return EXIT_FAILED
    try:
        body(session, keys, log)
        return 0
    except KeyboardInterrupt:
        return EXIT_INTERRUPTED
    except PeerLost as e:
        # every peer gone at once: the bus itself went (a router that died)
        cause = '' if on_bus(session) else lost_bus_message(cfg.connect or cfg.listen) + ': '
        _report(session, keys, role, cause + str(e), log)
        return EXIT_PEER_LOST
    except RoleTaken as e:      # not on the run: its control key is another process's run's
        log(f"error: {e}")
        return EXIT_FAILED
    except Exception as e:      # the process's last word: whatever it was, say it and exit
        if _interrupted(e):
            return EXIT_INTERRUPTED
        _report(session, keys, role, f"{type(e).__name__}: {e}", log)
        if os.environ.get('GFBENCH_TRACEBACK'):
            traceback.print_exc()
        return EXIT_FAILED
    finally:
        session.close()
        BUDGET.write(role)


def _interrupted(e):
    """A SIGINT that lands inside a compiled kernel (numba's dispatcher) comes out as a
    SystemError ('returned a result with an exception set') chained to the
    KeyboardInterrupt: an interrupt all the same, not a failure."""
    while e is not None:
        if isinstance(e, KeyboardInterrupt):
            return True
        e = e.__cause__ or e.__context__
    return False


def _report(session, keys, role, message, log):
    log(f"error: {message}")
    try:
        declare_publisher(session, keys.control).put(
            rundocs.encode(rundocs.error_document(role, keys.run_id, message)))
    except Exception as e:       # the bus may be what failed; stderr already has the message
        log(f"(could not publish the error document: {e})")


def exit_now(status):
    """End a process shell whose work is done (files closed, sessions closed) without the
    interpreter's teardown: unloading numba's and zenoh's native state took 0.1-0.2 s per
    process, time a run's end waits for. A profiler or tracer (coverage) that is watching
    gets the normal exit, which writes its results."""
    if sys.getprofile() is not None or sys.gettrace() is not None:
        sys.exit(status)
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(status)


def module_main(prog, doc, add_arguments, run, argv=None):
    """The `main()` of a process module (`python -m ...` as fly starts its children)."""
    p = argparse.ArgumentParser(prog=prog, description=doc)
    add_arguments(p)
    return run(p.parse_args(argv))
