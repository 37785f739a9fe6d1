"""A run served live to Foxglove over its WebSocket protocol (foxglove-sdk): LiveServer,
a tee of gfbench.log.runlog.LogWriter, and the [HOST:]PORT it listens on.

Every batch of messages the log gets (the MAVLink streams as JSON, the LocationFix tracks,
gfbench.log.foxglove's derived channels, the documents) goes out as it is written, with
the log's topics, schemas and JSON bytes: one definition of each channel. `fly --foxglove`
serves from its recorder, which encodes them anyway (gfbench.procs.recorder);
`gfbench watch` from a recording of its own (gfbench.procs.watch).

Every channel a run can have (run_channels: both INSs', whichever the run flies) is made
before the server listens, so a viewer is told of them all as it connects, and gets each
from its first message; one that connects late gets the run from then on. A channel made
while a viewer is connected can be lost to it: foxglove-sdk 0.30 sends the advertisement
before it records the channel as advertised to that viewer, and refuses ("Unknown channel
ID") a subscription that comes back in between (seen on a loaded machine: a whole channel
missing for one viewer). A topic outside run_channels is still made on first use.

A slow or vanished viewer never holds the run back: foxglove-sdk keeps at most
MESSAGE_BACKLOG messages queued per client, dropping the oldest beyond, and logging on a
channel never blocks; a channel no viewer subscribes to costs one check per batch. The
subprotocol is foxglove.sdk.v1 (foxglove-sdk's, the successor of foxglove.websocket.v1
with the same messages), which Foxglove asks for.
See docs/mcap.md.
"""
import argparse
import json
import socket
import threading

from gfbench.log.foxglove import derived_channels
from gfbench.log.runlog import (
    ACK_SCHEMA,
    CONTROL_SCHEMA,
    LOCATION_FIX_SCHEMA,
    MALFORMED_SCHEMA,
    SUMMARY_SCHEMA,
    stream_schema,
)
from gfbench.mavlink.wire import STREAMS, ins_stream, nav_role
from nav.states import INS_KINDS

DEFAULT_HOST, DEFAULT_PORT = '127.0.0.1', 8765
DEFAULT_ADDRESS = f'{DEFAULT_HOST}:{DEFAULT_PORT}'
# per client: ~0.1 s of a lockstep run's messages, ~25 s of a real-time run's
MESSAGE_BACKLOG = 4096
# for the viewers to be told the server closes: a reading viewer takes its close frame
# within ~10 ms (measured on a loaded machine); a stalled one never, and the wait is the
# whole of what a stalled viewer costs a run (fly waits for the recorder to exit)
CLOSE_WAIT_S = 0.1


class LiveError(OSError):
    """A live server that cannot listen where it was asked to."""


def address(text):
    """(host, port) of '[HOST:]PORT' (HOST by default DEFAULT_HOST); ValueError naming
    what was expected."""
    host, _, port = str(text).rpartition(':')
    number = int(port) if port.isdigit() else -1
    if not 0 <= number <= 65535 or any(c.isspace() for c in host):
        raise ValueError(f"{text!r}: expected [HOST:]PORT with a port 0-65535 (e.g. "
                         f"{DEFAULT_ADDRESS}; port 0: any free one)")
    return host.strip('[]') or DEFAULT_HOST, number


def address_argument(text):
    """address() for argparse's type=."""
    try:
        return address(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def spelled(host, port):
    """The [HOST:]PORT text of (host, port), as address() reads it."""
    return f"[{host}]:{port}" if ':' in host else f"{host}:{port}"


def check_free(host, port):
    """The port (the one the OS picks for 0) if a server could listen on (host, port)
    now, else LiveError: fly asks before it starts anything, so a port in use fails the
    command, not a run under way."""
    try:
        family = socket.AF_INET6 if ':' in host else socket.AF_INET
        with socket.create_server((host, port), family=family) as sock:
            return sock.getsockname()[1]
    except OSError as e:
        raise LiveError(f"--foxglove {host}:{port}: cannot listen there ({e.strerror}): give "
                        "another port, or stop what uses it") from None


def run_channels():
    """(topic, schema) of every channel a run's log can have, whichever INSs it flies:
    the bus streams, the control documents and the consumers' acks (the recorder's,
    'record', and each nav's), the LocationFix tracks, the derived channels, the
    malformed samples and the bus summary (gfbench.log.runlog)."""
    tracks = ('truth/fix', 'gps/fix', *(ins_stream(i, 'nav/fix') for i in INS_KINDS))
    return (*((topic, stream_schema(topic)) for topic in STREAMS),
            ('control', CONTROL_SCHEMA),
            *((f'ack/{role}', ACK_SCHEMA) for role in ('record', *map(nav_role, INS_KINDS))),
            *((topic, LOCATION_FIX_SCHEMA) for topic in tracks),
            *derived_channels(INS_KINDS),
            ('bus/malformed', MALFORMED_SCHEMA), ('bus/summary', SUMMARY_SCHEMA))


def ws_url(host, port):
    return f"ws://{host}:{port}"


class LiveServer:
    """A foxglove-sdk WebSocket server on (host, port), fed like a log: write(topic,
    schema, datas, times_ns) with the JSON of each message (bytes) and its log time (ns);
    a channel per topic, made from its schema (a JSON schema with a title): those of
    channels ((topic, schema) pairs) before it listens, any other on first use. close()
    stops it."""

    def __init__(self, host=DEFAULT_HOST, port=DEFAULT_PORT, name='gfbench', channels=()):
        import foxglove  # (its compiled core only where a run is served)
        self._foxglove = foxglove
        self._context = foxglove.Context()
        self._channels = {}
        for topic, schema in channels:
            self._channel(topic, schema)
        try:
            self._server = foxglove.start_server(name=name, host=host, port=port,
                                                 context=self._context,
                                                 message_backlog_size=MESSAGE_BACKLOG)
        except RuntimeError as e:       # foxglove-sdk's own: a port in use, say
            raise LiveError(f"--foxglove {host}:{port}: cannot serve there: {e}") from None
        self.host, self.port = host, self._server.port

    @property
    def url(self):
        return ws_url(self.host, self.port)

    def _channel(self, topic, schema):
        channel = self._channels[topic] = self._foxglove.Channel(
            topic, message_encoding='json', context=self._context,
            schema=self._foxglove.Schema(name=schema['title'], encoding='jsonschema',
                                         data=json.dumps(schema).encode()))
        return channel

    def write(self, topic, schema, datas, times_ns):
        channel = self._channels.get(topic)
        if channel is None:
            channel = self._channel(topic, schema)
        if not channel.has_sinks():         # no viewer subscribed to it: nothing to send
            return
        log = channel.base.log
        for data, t_ns in zip(datas, times_ns):
            log(data, t_ns)

    def close(self):
        """Stop serving; waits at most CLOSE_WAIT_S: foxglove-sdk's stop() waits for every
        viewer to take its close frame, for ever for one that has stalled (measured), and
        the run's end must not wait for it (a viewer still behind then loses the tail of
        its backlog; the connection drops when the process exits)."""
        stopping = threading.Thread(target=self._server.stop, daemon=True,
                                    name='foxglove-stop')
        stopping.start()
        stopping.join(CLOSE_WAIT_S)


def how_to_connect(url):
    return f"Foxglove: Open connection > Foxglove WebSocket > {url}"
