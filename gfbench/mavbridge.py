"""`gfbench mavlink-bridge`: a run's MAVLink frames relayed to a UDP endpoint, for MAVLink
tools (MAVProxy, QGroundControl, mavlink-router) that listen on UDP.

Each bus sample of a MAVLink stream is one complete MAVLink 2 frame, so it goes out as one
datagram, unchanged (sequence numbers and CRCs are the publisher's). The control and ack
documents are JSON, not MAVLink, and are not relayed. Runs until SIGINT or SIGTERM.
"""
import argparse
import signal
import socket
import sys
import threading

from .proc import add_process_arguments, run_process, module_main
from .wire import STREAMS

ROLE = 'bridge'
DEFAULT_UDP = '127.0.0.1:14550'     # where MAVLink ground stations listen by convention


class Bridge:
    """Relays the run's MAVLink streams (all, or those named) to one UDP address."""

    def __init__(self, session, keys, address, streams=tuple(STREAMS)):
        self.address, self.keys = address, keys
        self.wanted = frozenset(streams)
        self.sent = dict.fromkeys(streams, 0)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        # one wildcard subscriber: zenoh keeps one subscriber's samples in order (bus)
        self._sub = session.declare_subscriber(keys.everything, self._relay)

    def _relay(self, sample):
        topic = self.keys.topic(sample.key_expr)
        if topic in self.wanted:
            self._sock.sendto(sample.payload.to_bytes(), self.address)
            self.sent[topic] += 1

    def close(self):
        self._sub.undeclare()
        self._sock.close()


def udp_address(text):
    host, sep, port = text.rpartition(':')
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise argparse.ArgumentTypeError(f"{text!r}: expected HOST:PORT, e.g. {DEFAULT_UDP}")
    return host, int(port)


def _streams(text):
    names = tuple(s for s in text.split(',') if s)
    bad = [s for s in names if s not in STREAMS]
    if bad or not names:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a comma-separated list of "
                                         f"{', '.join(STREAMS)}")
    return names


def add_arguments(p):
    p.add_argument('--udp', type=udp_address, default=udp_address(DEFAULT_UDP),
                   metavar='HOST:PORT', help=f'where to send the frames (default {DEFAULT_UDP})')
    p.add_argument('--streams', type=_streams, default=tuple(STREAMS),
                   help=f"streams to relay (default all: {','.join(STREAMS)})")
    add_process_arguments(p)


def run(args):
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())

    def body(session, keys, log):
        bridge = Bridge(session, keys, args.udp, args.streams)
        log(f"relaying {keys.prefix}/ to udp {args.udp[0]}:{args.udp[1]}")
        try:
            while not stop.wait(0.5):   # wake now and then: signal handlers run between waits
                pass
        finally:
            bridge.close()
        log("sent " + ', '.join(f"{n} {name}" for name, n in bridge.sent.items()))
    return run_process(ROLE, args, body)


def main(argv=None):
    return module_main('gfbench mavlink-bridge', __doc__, add_arguments, run, argv)


if __name__ == '__main__':
    sys.exit(main())
