"""One whole run, each part in its own OS process: fly(FlyOptions) -> FlyResult.

Starts a zenoh router inside this process (or uses the routers of `connect`), then the nav,
the recorder and the bench as child processes on a fresh run id (forked from this process,
sharing its imports, or spawned: gfbench.procs.launch), supervises them
(gfbench.procs.supervise) while showing their progress, and reads the finished log back.
Children run in their own sessions (a terminal's Ctrl-C reaches only this process, which
then stops them in order) and hold a lifeline to it (gfbench.procs.process): if this
process dies, however it dies, they end too. The command line is gfbench.cli.fly.
See docs/processes.md.
"""
import io
import os
import secrets
import signal
import sys
import tempfile
import time
from dataclasses import dataclass, replace
from pathlib import Path

from bench.profile import DEFAULT_PROFILE, load_profile
from gfbench import SOURCE_ROOT
from gfbench.bus.flow import DEFAULT_WINDOW
from gfbench.bus.session import (
    BusConfig,
    BusError,
    RunKeys,
    check_run_id,
    free_local_endpoint,
    open_session,
    router_config,
)
from gfbench.cli.progress import Progress
from gfbench.log.runlog import LogError, log_exists, read_run
from gfbench.mavlink.dialect import ensure_generated
from gfbench.mavlink.wire import nav_role
from gfbench.offline.pipeline import DEFAULT_GYRO_GRADE
from gfbench.perf.budget import BUDGET
from gfbench.procs.benchproc import DEFAULT_TRUTH_RATE_HZ, truth_every
from gfbench.procs.launch import Forker, release, spawn
from gfbench.procs.live import check_free, how_to_connect, spelled, ws_url
from gfbench.procs.realtime import normal_scheduling, prioritise, zenoh_threads
from gfbench.procs.recorder import log_path
from gfbench.procs.relay import ground_station
from gfbench.procs.supervise import Child, Watch, hold_interrupts, stop_all

# role -> its process module, whose main() the child runs (not gfbench.cli's, which would
# make a spawned child pay for the imports of gfbench's other commands); every INS's nav
# role runs the nav module
PROCESS_MODULES = {'nav': 'gfbench.procs.navproc', 'record': 'gfbench.procs.recorder',
                   'bench': 'gfbench.procs.benchproc'}
# In lockstep the bench is the run's critical path and the consumers only have to keep
# within a window of it; with fewer cores than busy processes the scheduler shared them
# evenly, and the bench waited ~1.3 s on the run queue in a 7 s run. At this nice value
# the consumers yield to it (they still have the other cores, and all of the bench's
# idle time when the window is full). Not in real time, where the nav's latency counts.
CONSUMER_NICE = 10
INTERRUPTED = "interrupted"


@dataclass(frozen=True)
class FlyOptions:
    profile: str = DEFAULT_PROFILE      # a bundled name or a .toml path
    seed: int = 1
    grade: str | None = None            # None: the profile's
    mode: str | None = None             # filter mode; None: nav/defaults.toml's
    out: str | Path | None = None       # a file or a directory (recorder.log_path); None:
                                        # logs/<run-id>.mcap
    connect: tuple[str, ...] = ()       # router endpoints; empty: an embedded router
    run_id: str | None = None           # None: made from the profile, seed and a random tag
    truth_rate_hz: float = DEFAULT_TRUTH_RATE_HZ
    window: int = DEFAULT_WINDOW
    verbose: bool = False               # echo the children's stderr
    progress: bool | None = None        # None: a bar on a terminal, plain lines otherwise
    config: str | None = None           # zenoh client config of this process and its children
    router_config: str | None = None    # zenoh config of the embedded router (auth, ACL)
    realtime: bool = False              # the bench publishes at the wall-clock rate
    ins: tuple[str, ...] = ('gf',)      # the INSs that fly (nav.states.INS_KINDS), the first
                                        # the main one; a nav process each
    gyro_grade: str = DEFAULT_GYRO_GRADE    # the gyro reference INS's gyros
    mavlink: tuple[str, int] | None = None  # (host, port): ground-station telemetry of the
                                            # run to this UDP address (relay.ground_station)
    foxglove: tuple[str, int] | None = None     # (host, port): serve the run live to
                                                # Foxglove there (procs.live; port 0: any)


@dataclass(frozen=True)
class FlyResult:
    run_id: str
    mcap: Path
    failure: str | None                 # None: the run completed
    wall_s: float
    pids: dict                          # role -> pid of the child processes
    runlog: object = None               # mcaplog.RunLog of a completed run
    cpu_s: dict | None = None           # role -> CPU seconds of the children that exited
    forked: bool = False                # the children were forked from this process

    @property
    def ok(self):
        return self.failure is None


def roles(opts):
    """The run's processes in start order: the consumers first (they must be ready), a
    nav per INS, the recorder, then the bench."""
    return (*(nav_role(ins) for ins in opts.ins), 'record', 'bench')


def _module(role):
    return PROCESS_MODULES['nav' if role.startswith('nav') else role]


def make_run_id(profile_name, seed):
    return check_run_id(f"{profile_name}-s{seed}-{time.strftime('%Y%m%dT%H%M%S')}-"
                        f"{secrets.token_hex(2)}")


def fly(opts: FlyOptions, err=None):
    """Fly one run in child processes; a FlyResult, whether it completed or failed. Progress
    and the children's messages go to err (default: stderr, if this process has one)."""
    err = err if err is not None else (sys.stderr or io.StringIO())
    t0 = time.perf_counter()
    if opts.connect and opts.router_config:
        raise BusError("--router-config configures the embedded router, and with --connect "
                       "there is none: give the config to that router (gfbench router --config)")
    profile = load_profile(opts.profile)
    truth_every(profile, opts.truth_rate_hz)        # bad options fail here, not in a child
    ensure_generated()      # once here, not raced by three children
    run_id = opts.run_id or make_run_id(profile.name, opts.seed)
    keys = RunKeys(run_id)
    mcap = _new_log(opts.out, run_id)
    if opts.foxglove:       # a port in use fails here, not in the recorder; 0: a free one
        opts = replace(opts, foxglove=(opts.foxglove[0], check_free(*opts.foxglove)))
    endpoints = opts.connect or (free_local_endpoint(),)
    order = roles(opts)
    argvs = {role: _argv(role, profile, opts, keys, endpoints, mcap) for role in order}
    progress = Progress(err, opts)
    children, router, forker = [], None, None
    router_threads = set()              # in real time: the router's, under SCHED_FIFO
    held = {}                           # the interrupt handlers while stopping: fly's own
    try:
        forker = Forker() if Forker.usable() else None
        if forker:
            # all forked before this process opens a session: zenoh's threads must not
            # exist when it forks; they wait to be released
            try:
                for role in order:
                    children.append(Child(role, forker.fork(
                        _module(role), argvs[role], f'gfbench-{role}', _nice(role, opts))))
            finally:
                forker.done()
        router = None if opts.connect else open_session(router_config(endpoints,
                                                                      opts.router_config))
        progress.line(f"run {run_id} on {', '.join(endpoints)} (watch it: gfbench "
                      f"mavlink-bridge --connect {endpoints[0]} --run-id {run_id})")
        if opts.foxglove:
            url = ws_url(*opts.foxglove)
            progress.line(f"serving it live on {url} ({how_to_connect(url)})")
        with open_session(BusConfig(connect=endpoints, config_file=opts.config)) as session, \
                ground_station(session, keys, opts.mavlink, progress.line):
            watch = Watch(session, keys, endpoints, progress, opts.verbose, order[0])
            for i, role in enumerate(order):
                if forker:
                    release(children[i].launched)
                else:
                    children.append(Child(role, spawn(_module(role), argvs[role],
                                                       _child_env(), _nice(role, opts))))
                children[i].read(watch)
                progress.line(f"{role} started (pid {children[i].pid})")
            if opts.realtime and router is not None:
                # the router's threads are on the latency path; this one stays normal
                router_threads = zenoh_threads()
                progress.line(f"real time: the router under {prioritise(router_threads)}")
            try:
                failure = watch.supervise(children)
            except KeyboardInterrupt:
                hold_interrupts(held)
                failure = INTERRUPTED
            progress.close()
    except KeyboardInterrupt:           # while starting up
        failure = INTERRUPTED
    finally:
        hold_interrupts(held)
        stop_all(children)
        if router is not None:
            router.close()
        normal_scheduling(router_threads)
        for sig, handler in held.items():
            signal.signal(sig, handler)
    pids = {c.role: c.pid for c in children}
    cpu = {c.role: c.cpu_s for c in children if c.cpu_s is not None}
    wall = time.perf_counter() - t0
    forked = forker is not None
    if failure:
        return FlyResult(run_id, mcap, failure, wall, pids, cpu_s=cpu, forked=forked)
    try:
        with BUDGET.section('read-back'):
            runlog = read_run(mcap)
    except LogError as e:
        return FlyResult(run_id, mcap, f"the recorder left an unreadable log: {e}", wall, pids,
                         cpu_s=cpu, forked=forked)
    return FlyResult(run_id, mcap, None, wall, pids, runlog, cpu, forked)


def _new_log(out, run_id):
    """The file the recorder is to write (recorder.log_path), checked before anything
    starts: not there yet, its directory made."""
    path = Path('logs') / f'{run_id}.mcap' if out is None else log_path(str(out), run_id)
    if path.exists():
        raise log_exists(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise LogError(f"{path}: {path.parent} is a file, not a directory") from None
    except OSError as e:
        raise LogError(f"{path}: cannot make its directory {path.parent}: {e.strerror}") \
            from None
    try:        # now, not in the recorder once the run is under way (a nameless file)
        tempfile.TemporaryFile(dir=path.parent).close()
    except OSError as e:
        raise LogError(f"{path}: cannot create a file in {path.parent} ({e.strerror})") \
            from None
    return path


def _argv(role, profile, opts, keys, endpoints, mcap):
    """The command-line arguments of a role's process module."""
    args = ['--run-id', keys.run_id, '--lifeline']
    for e in endpoints:
        args += ['--connect', e]
    args += ['--config', opts.config] if opts.config else []
    if role == 'record':
        args += ['--out', str(mcap)]
        args += ['--foxglove', spelled(*opts.foxglove)] if opts.foxglove else []
    elif role == 'bench':
        args += [profile.path, '--seed', str(opts.seed), '--truth-rate', repr(opts.truth_rate_hz),
                 '--window', str(opts.window), '--ins', ','.join(opts.ins),
                 '--gyro-grade', opts.gyro_grade]
        args += ['--grade', opts.grade] if opts.grade else []
        args += ['--filter', opts.mode] if opts.mode else []
        args += ['--realtime'] if opts.realtime else []
    else:
        args += ['--ins', next(ins for ins in opts.ins if nav_role(ins) == role)]
    return args


def _nice(role, opts):
    return CONSUMER_NICE if role != 'bench' and not opts.realtime else 0


def _child_env():
    """A spawned child's environment: this one, with this checkout first on the path."""
    env = dict(os.environ)
    env['PYTHONPATH'] = os.pathsep.join(filter(None, [str(SOURCE_ROOT), env.get('PYTHONPATH')]))
    return env


