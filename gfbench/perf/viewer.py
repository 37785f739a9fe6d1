"""A minimal Foxglove WebSocket viewer (RFC 6455 framing, no dependency): it subscribes
to every channel it is told of and keeps what comes, or stalls (subscribes, then reads
no more, so its socket's buffers fill). The live tests' viewer, and the stalled one of
`gfbench benchmark`'s live serving rows (gfbench.perf.liveserve)."""
import base64
import json
import os
import socket
import struct
import threading
import time
from collections import defaultdict

# what Foxglove asks for: foxglove-sdk speaks foxglove.sdk.v1, the successor of
# foxglove.websocket.v1 (the same messages)
SUBPROTOCOLS = 'foxglove.websocket.v1, foxglove.sdk.v1'
STALL_AFTER = 'imu'


class Viewer:
    """A viewer of the server on (host, port), reading in a thread of its own: channels
    (id -> as advertised), messages (topic -> [(log time ns, payload)]), statuses (the
    server's status messages), closed (set when the server closed the connection). A
    stalled one reads until it has subscribed to STALL_AFTER (the run's busiest channel,
    advertised first thing), then no more."""

    def __init__(self, port, stall=False, host='127.0.0.1'):
        self.sock = socket.socket(socket.AF_INET6 if ':' in host else socket.AF_INET)
        self.sock.settimeout(60)
        if stall:       # a small window: the server's side fills at once
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        self.sock.connect((host, port))
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall((f"GET / HTTP/1.1\r\nHost: {host}:{port}\r\nUpgrade: websocket\r\n"
                           f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
                           f"Sec-WebSocket-Version: 13\r\nSec-WebSocket-Protocol: "
                           f"{SUBPROTOCOLS}\r\n\r\n").encode())
        self._buf = b''
        head = self._read_until(b'\r\n\r\n').decode()
        if not head.startswith('HTTP/1.1 101'):
            raise ConnectionError(f"the server refused the WebSocket: {head}")
        self.subprotocol = next(line.split(':', 1)[1].strip() for line in head.splitlines()
                                if line.lower().startswith('sec-websocket-protocol'))
        self.channels = {}          # id -> the advertised channel
        self.messages = defaultdict(list)   # topic -> [(log time ns, payload)]
        self._subscriptions = {}
        self.statuses = []          # the server's status messages (its complaints)
        self.closed = threading.Event()
        self._stall = stall
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _read_until(self, end):
        while end not in self._buf:
            self._fill()
        head, _, self._buf = self._buf.partition(end)
        return head

    def _fill(self):
        chunk = self.sock.recv(1 << 16)
        if not chunk:
            raise ConnectionError('closed')
        self._buf += chunk

    def _read(self, n):
        while len(self._buf) < n:
            self._fill()
        out, self._buf = self._buf[:n], self._buf[n:]
        return out

    def _frame(self):
        b0, b1 = self._read(2)
        n = b1 & 0x7f
        n = struct.unpack('>H', self._read(2))[0] if n == 126 else \
            struct.unpack('>Q', self._read(8))[0] if n == 127 else n
        return b0 & 0x0f, self._read(n)

    def _send(self, doc):
        data, mask = json.dumps(doc).encode(), os.urandom(4)
        n = len(data)
        size = bytes([0x80 | n]) if n < 126 else bytes([0x80 | 126]) + struct.pack('>H', n) \
            if n < 1 << 16 else bytes([0x80 | 127]) + struct.pack('>Q', n)
        self.sock.sendall(bytes([0x81]) + size + mask +
                          bytes(b ^ mask[i % 4] for i, b in enumerate(data)))

    def _run(self):
        try:
            while True:
                op, data = self._frame()
                if op == 8:                                 # close
                    return
                if op == 1:
                    doc = json.loads(data)
                    if doc['op'] == 'advertise':
                        new = []
                        for channel in doc['channels']:
                            self.channels[channel['id']] = channel
                            sid = len(self._subscriptions) + 1
                            self._subscriptions[sid] = channel['topic']
                            new.append({'id': sid, 'channelId': channel['id']})
                        self._send({'op': 'subscribe', 'subscriptions': new})
                        if self._stall and STALL_AFTER in self.topics:
                            return
                    elif doc['op'] == 'status':
                        self.statuses.append(doc.get('message'))
                elif op == 2 and data[0] == 1:              # message data
                    sid, t_ns = struct.unpack_from('<IQ', data, 1)
                    self.messages[self._subscriptions[sid]].append((t_ns, data[13:]))
        except (ConnectionError, OSError):
            return
        finally:
            if not self._stall:
                self.closed.set()

    @property
    def topics(self):
        return {c['topic'] for c in self.channels.values()}


def connect(port, stall=False, timeout=120, host='127.0.0.1'):
    """A Viewer, once the server on (host, port) is up (it is tried for timeout s)."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            return Viewer(port, stall, host)
        except OSError:                 # (ConnectionError too)
            if time.monotonic() > deadline:
                raise
            time.sleep(0.05)
