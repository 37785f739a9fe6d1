"""The zenoh bus: session configuration, a run's key expressions, publisher QoS.

Every run lives under gfbench/<run-id>/, so several runs share one router without crosstalk:

  imu  gps  truth  truth/hil  nav/state  nav/sigma  nav/covariance  nav/innovation
                              MAVLink frames (wire)
  control                     JSON documents: start and end of the run (rundocs)
  ack/<role>                  JSON progress of each consumer, for the bench's flow control
  alive/<role>/<zenoh id>     liveliness tokens: who is on the run, and who went away

zenoh keeps the publication order within one subscriber, not across subscribers: where the
order across keys matters, subscribe with ONE subscriber on a wildcard (streams_one_level,
everything). Multicast scouting is always off: sessions meet only through the endpoints
given. Publishers are reliable with blocking congestion control. See docs/bus.md.
"""
import argparse
import json
import queue
import re
import socket
import time
from dataclasses import dataclass

import zenoh

from gfbench.cli.env import env, env_list
from gfbench.mavlink.wire import STREAMS
from gfbench.perf.budget import BUDGET

MODES = ('client', 'peer', 'router')
DEFAULT_ENDPOINT = 'tcp/127.0.0.1:7447'
_RUN_ID = re.compile(r'[A-Za-z0-9][A-Za-z0-9_.-]{0,99}')


class BusError(RuntimeError):
    pass


@dataclass(frozen=True)
class BusConfig:
    """How a process joins the bus: its zenoh mode and endpoints."""
    mode: str = 'client'
    connect: tuple[str, ...] = (DEFAULT_ENDPOINT,)
    listen: tuple[str, ...] = ()
    config_file: str | None = None      # a zenoh JSON5 config (auth, TLS, access control)

    def __post_init__(self):
        if self.mode not in MODES:
            raise BusError(f"bus mode {self.mode!r}: expected one of {', '.join(MODES)}")
        if self.mode == 'client' and not self.connect:
            raise BusError("a client needs at least one endpoint to connect to (e.g. "
                           f"{DEFAULT_ENDPOINT})")
        if self.mode == 'router' and not self.listen:
            raise BusError(f"a router needs at least one endpoint to listen on (e.g. "
                           f"{DEFAULT_ENDPOINT})")

    def zenoh_config(self):
        """The config file's settings, with our mode, endpoints and scouting on top."""
        c = zenoh.Config() if self.config_file is None else _config_file(self.config_file)
        c.insert_json5('mode', json.dumps(self.mode))
        c.insert_json5('scouting/multicast/enabled', 'false')
        # with no scouting there is nothing to wait for: zenoh would spend 0.5 s in open()
        c.insert_json5('scouting/delay', '0')
        c.insert_json5('connect/endpoints', json.dumps(list(self.connect)))
        c.insert_json5('listen/endpoints', json.dumps(list(self.listen)))
        return c


def _config_file(path):
    try:
        return zenoh.Config.from_file(str(path))
    except (zenoh.ZError, OSError) as e:
        raise BusError(f"zenoh config {path}: {e}") from None


def open_session(cfg: BusConfig):
    try:
        return zenoh.open(cfg.zenoh_config())
    except zenoh.ZError as e:
        endpoints = cfg.connect or cfg.listen
        config = f"zenoh config {cfg.config_file}" if cfg.config_file else "no zenoh config file"
        reason = str(e).strip().rstrip('.')
        raise BusError(f"cannot join the zenoh bus as a {cfg.mode} ({', '.join(endpoints)}; "
                       f"{config}): {reason}{_tls_hint(cfg.mode, endpoints)}") from None


def on_bus(session):
    """Whether the session still reaches anyone (a router, or a peer): a router that died
    leaves its clients alone, and every token they saw goes away at once, so a process
    that finds its peers gone asks this to tell which of the two happened."""
    return any(True for _ in session.info.routers_zid()) or \
        any(True for _ in session.info.peers_zid())


def lost_bus_message(endpoints):
    return f"lost the zenoh bus: no router or peer reachable any more ({', '.join(endpoints)})"


def _tls_hint(mode, endpoints):
    """What a tls/ endpoint needs from the config file: zenoh's own error for a refused
    handshake says only that it could not connect."""
    if not any(e.startswith('tls/') for e in endpoints):
        return ''
    if mode == 'router':
        return ("; a tls/ listen endpoint needs transport/link/tls/listen_certificate and "
                "listen_private_key (PEM files) in the zenoh config")
    return ("; a tls/ endpoint needs transport/link/tls/root_ca_certificate in the zenoh "
            "config naming the CA that signed the router's certificate, and the endpoint's "
            "host among that certificate's names (or verify_name_on_connect: false); a "
            "router with enable_mtls also needs enable_mtls, connect_certificate and "
            "connect_private_key, a certificate from a CA the router trusts")


def free_local_endpoint():
    """A loopback TCP endpoint on a port that is free now (for an embedded router)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(('127.0.0.1', 0))
        return f"tcp/127.0.0.1:{sock.getsockname()[1]}"


def router_config(listen, config_file=None):
    return BusConfig(mode='router', connect=(), listen=tuple(listen), config_file=config_file)


def check_run_id(run_id):
    if not isinstance(run_id, str) or not _RUN_ID.fullmatch(run_id):
        raise BusError(f"run id {run_id!r}: expected 1-100 characters from A-Z a-z 0-9 _ . -, "
                       "starting with a letter or digit (it becomes a key expression chunk)")
    return run_id


@dataclass(frozen=True)
class RunKeys:
    run_id: str

    def __post_init__(self):
        check_run_id(self.run_id)

    @property
    def prefix(self):
        return f'gfbench/{self.run_id}'

    def stream(self, name):
        if name not in STREAMS:
            raise BusError(f"unknown stream {name!r}; expected one of {', '.join(STREAMS)}")
        return f'{self.prefix}/{name}'

    @property
    def streams_one_level(self):
        """imu, gps, truth and control: the run's one-chunk keys."""
        return f'{self.prefix}/*'

    @property
    def everything(self):
        return f'{self.prefix}/**'

    @property
    def control(self):
        return f'{self.prefix}/control'

    def ack(self, role='*'):
        return f'{self.prefix}/ack/{role}'

    def alive(self, role, instance):
        """A process's liveliness token: its role and its own zenoh id (flow.announce)."""
        return f'{self.prefix}/alive/{role}/{instance}'

    def topic(self, key):
        """The key relative to the run prefix ('imu', 'ack/nav', ...): MCAP topic names."""
        key = str(key)
        if not key.startswith(self.prefix + '/'):
            raise BusError(f"key {key!r} is not under {self.prefix}/")
        return key[len(self.prefix) + 1:]


class Inbox:
    """Subscribers (one per key expression) whose samples wait in one queue until get()
    takes them. Each subscriber's samples keep their publication order; samples of
    different ones may interleave in any order (see above).

    The subscriber's callback (on a zenoh thread) only queues the key and bytes, and get()
    blocks on the queue without polling, so an idle consumer costs no CPU that JSBSim or
    the filter could use, and a real-time sample is taken the moment it arrives. Bus
    samples are batches (wire), so the callback's GIL hand-over is paid per batch, not per
    frame. The queue is unbounded: the credits (flow) bound what can be in flight."""

    def __init__(self, session, *keys):
        self._queue = queue.SimpleQueue()
        put = self._queue.put
        self._subs = [session.declare_subscriber(
            key, lambda sample: put((str(sample.key_expr), sample.payload.to_bytes())))
            for key in keys]

    def get(self, timeout):
        """(key, payload) of the next sample, or None after timeout seconds without one."""
        t = time.monotonic() if BUDGET.on else None
        try:
            return self._queue.get(timeout=timeout)
        except queue.Empty:
            return None
        finally:
            if t is not None:
                BUDGET.waited('input', time.monotonic() - t)


def declare_publisher(session, key):
    return session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK,
                                     reliability=zenoh.Reliability.RELIABLE)


def add_bus_arguments(parser):
    g = parser.add_argument_group('bus')
    g.add_argument('--connect', action='append', metavar='ENDPOINT',
                   help='zenoh endpoint to connect to (repeatable; default $GFBENCH_CONNECT, '
                        f'comma-separated, or {DEFAULT_ENDPOINT})')
    add_config_argument(g)
    g.add_argument('--mode', choices=('client', 'peer'), default='client',
                   help='zenoh session mode (default client: through a router)')
    g.add_argument('--run-id', required=env('RUN_ID') is None, default=env('RUN_ID'),
                   type=run_id_argument,
                   help='the run: keys live under gfbench/<run-id>/ (default $GFBENCH_RUN_ID)')


def add_config_argument(parser):
    parser.add_argument('--config', default=env('CONFIG'), metavar='FILE.json5',
                        help="a zenoh config file (user/password, TLS, access control) under "
                             "gfbench's mode and endpoints (default $GFBENCH_CONFIG)")


def bus_config(args):
    connect = args.connect or env_list('CONNECT') or (DEFAULT_ENDPOINT,)
    return BusConfig(mode=args.mode, connect=tuple(connect), config_file=args.config)


def run_id_argument(text):
    """check_run_id for argparse's type=."""
    try:
        return check_run_id(text)
    except BusError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
