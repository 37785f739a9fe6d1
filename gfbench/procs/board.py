"""A board in the nav role: NavBridge stands in for the nav process on the bus and
bridges its MAVLink frames to and from the board on an endpoint (mavlink-bridge --nav):
the nav of one INS of the run (--ins: the GF-INS's, or the gyro INS's on the reference
IMU's GF_IMU frames of six values), on that INS's streams and role (wire.ins_stream).

It declares the nav's liveliness token once ready (flow.Presence), forwards the run's imu
and gps frames in bus order, and publishes every GF_NAV_STATE, GF_NAV_SIGMA,
GF_NAV_COVARIANCE and GF_NAV_INNOVATION frame the board sends (wire.INS_STREAMS' nav
messages), one frame per bus sample, as received; other
messages are counted and ignored. It acks the IMU samples the board's outputs cover (an
output stamped t_s covers every sample up to t_s; flow.Acker), forwards at most
--board-window samples beyond them, and ends on a board silent for --timeout (BoardSilent).
After the bench's end and END_QUIET_S of quiet, it publishes the nav end document (summary
None: no MAVLink message carries the filter's) and acks done. With a key, only frames
signed with it are accepted; rejected frames are counted by kind (mavlink.endpoint).
Why the window, and when the board's output counts as complete: docs/mavlink.md.
"""
import threading
import time
from collections import Counter, deque

from gfbench.bus import rundocs
from gfbench.bus.flow import Acker, Presence, announce
from gfbench.bus.integrity import BusHealth
from gfbench.bus.session import declare_publisher
from gfbench.mavlink.endpoint import REJECT_KINDS, Deframer
from gfbench.mavlink.wire import INS_STREAMS, decode, ins_stream, nav_role, split_frames
from gfbench.procs.process import stderr_log
from gfbench.procs.relay import POLL_S, ROLE, Pump, Stopped, signer

NAV_INPUTS = ('imu', 'gps')         # what a nav consumes (the imu: its INS's, ins_stream)
DEFAULT_BOARD_WINDOW = 200          # IMU samples forwarded beyond what the board has output
DEFAULT_TIMEOUT_S = 5.0
END_QUIET_S = 1.0                   # after the bench's end: the board's output is complete
# a filter's time, summed from its sample intervals, drifts from the samples' own times by
# rounding (1e-12 s after a 90 s run): an output covers the samples up to its t_s + this
COVER_TOLERANCE_S = 1e-6


class BoardSilent(RuntimeError):
    """The board in the nav role stopped answering (or never started)."""


class NavBridge:
    """The nav role for a board on an endpoint (see the module docstring): run() bridges one
    run and returns the nav end document it published."""

    def __init__(self, session, keys, endpoint, key=None, board_window=DEFAULT_BOARD_WINDOW,
                 timeout_s=DEFAULT_TIMEOUT_S, log=stderr_log(ROLE), ins='gf'):
        if board_window < 1:
            raise ValueError(f"board window {board_window}: expected >= 1 IMU sample")
        if not timeout_s > 0:
            raise ValueError(f"board timeout {timeout_s} s: expected > 0")
        self.keys, self.endpoint, self.log = keys, endpoint, log
        self.board_window, self.timeout_s, self.signed = board_window, timeout_s, key is not None
        self._signer = signer(key)
        self.deframer = Deframer(key, log)
        self.health = BusHealth(log)        # the bench's imu and gps, as they came off the bus
        self.board = BusHealth(log)         # the board's streams, from their seq numbers
        self.role = nav_role(ins)           # whose token and acks the bench waits for
        self.inputs = {ins_stream(ins, 'imu'): 'imu', 'gps': 'gps'}     # bus topic -> input
        # the board's nav messages -> this INS's streams
        self.outputs = {message: ins_stream(ins, name) for name, message in INS_STREAMS.items()
                        if name.startswith('nav/')}
        self.forwarded = dict.fromkeys(NAV_INPUTS, 0)
        self.published = dict.fromkeys(self.outputs.values(), 0)
        self.ignored = Counter()            # the board's other messages, by name
        self.bench_end = None
        self.consumed, self.t_s = 0, None   # IMU samples the board's outputs cover; the last's t
        self._pending = deque()             # times of forwarded IMU samples not yet covered
        self._cond = threading.Condition()
        self._progress_at = time.monotonic()    # the board's last output, or since it has work
        self._output_at = 0.0                   # the board's last nav output
        self._step = 0                          # IMU samples its last advancing output covered
        self._pubs = {name: declare_publisher(session, keys.stream(name))
                      for name in self.published}
        self._control = declare_publisher(session, keys.control)
        self._acker = Acker(session, keys, self.role)
        self._presence = Presence(session, keys, claim=self.role)
        # one subscriber, so that the board gets the frames in publication order; the gyro
        # INS's imu is a level deeper (gyro/imu), and its subscriber gets everything
        self._pump = Pump(session, keys.streams_one_level if ins == 'gf' else keys.everything,
                          self._from_bus, 'bridge-nav')
        # last: a token seen means the subscriber above is in place (flow.Presence)
        self._token = announce(session, keys, self.role)

    # -- bus -> endpoint (the pump's thread) -------------------------------------------------
    def _from_bus(self, key, payload):
        topic = self.keys.topic(key)
        if topic == 'control':
            self._document(payload)
        elif topic in self.inputs:          # not truth: the board is the nav
            frames, error = split_frames(payload)
            name = self.inputs[topic]
            for frame in frames:
                self._forward(name, frame, topic)
            if error:
                self.health.bad(name, error)

    def _forward(self, topic, frame, stream):
        # checked as the nav and the recorder check theirs (wire), one frame at a time: the
        # frame itself goes on
        records, header_seqs, errors = decode(frame, stream)
        if errors:
            self.health.bad(topic, errors[0])
            return
        if topic == 'gps':
            self.health.observe('gps', header_seqs[0], bits=8)
        else:
            seq = int(records['seq'][0])
            if self.health.observe('imu', seq)[1]:
                self.log(f"IMU sample {seq} arrived after later ones: dropped, as a nav does")
                return
            self._wait_for_room()
        self.endpoint.send(self._signer.sign(frame) if self._signer else frame)
        self.forwarded[topic] += 1
        if topic == 'imu':
            with self._cond:
                if not self._pending:       # the board has work from now on
                    self._progress_at = time.monotonic()
                self._pending.append(float(records['t_s'][0]))

    def _wait_for_room(self):
        with self._cond:
            while len(self._pending) >= self.board_window:
                if self._pump.stopping.is_set():
                    raise Stopped
                self._cond.wait(POLL_S)

    def _document(self, payload):
        doc = self.health.document(payload)
        if doc is None:
            return
        if doc['type'] == 'end' and doc['role'] == 'bench':
            with self._cond:
                self.bench_end = doc

    # -- endpoint -> bus (the caller's thread) -----------------------------------------------
    def run(self, stop=None):
        """Bridge the run until the board's output is complete after the bench's end (the nav
        end document) or stop is set (None). BoardSilent, PeerLost (the bench left) or an
        endpoint failure end it early."""
        stop = stop or threading.Event()
        try:
            while not stop.is_set():
                self._pump.check()
                data = self.endpoint.recv(POLL_S)
                final = self.endpoint.datagrams or data is None   # nothing follows for now
                for frame, msg in self.deframer.feed(data or b'', final):
                    self._from_board(frame, msg)
                if self._over():
                    break
                self._presence.check(('bench',))
            else:
                return None
        finally:
            self._pump.close()
        doc = self._end_document()
        self._control.put(rundocs.encode(doc))
        self._acker.send(self.consumed, self.t_s, done=True)
        return doc

    def _from_board(self, frame, msg):
        stream = self.outputs.get(msg.get_type())
        if stream is None:
            self.ignored[msg.get_type()] += 1
            return
        self.board.observe(stream, msg.seq)
        self._pubs[stream].put(frame)
        self.published[stream] += 1
        with self._cond:
            covered = 0
            while self._pending and self._pending[0] <= msg.t_s + COVER_TOLERANCE_S:
                self.t_s = self._pending.popleft()
                covered += 1
            if covered:
                self.consumed += covered
                self._step = covered
            self._progress_at = self._output_at = time.monotonic()
            self._cond.notify_all()
        self._acker.progress(self.consumed, self.t_s)

    def _over(self):
        """After the bench's end: True once bus and board are quiet. Before it: BoardSilent
        if samples have waited too long for any output."""
        now = time.monotonic()
        with self._cond:
            waiting, since = len(self._pending), now - self._progress_at
            if self.bench_end is not None:
                quiet = now - max(self._output_at, self._pump.last_at)
                # no more than what follows an output within one output interval: the board
                # has output all it will; more, and it may still be at work (or gone)
                return quiet >= (END_QUIET_S if waiting <= self._step else self.timeout_s)
        if waiting and since >= self.timeout_s:
            raise BoardSilent(
                f"the board ({self.endpoint}) has sent no nav output for {since:.1f} s while "
                f"{waiting} forwarded IMU samples wait for it: it is silent, or needs more than "
                f"--board-window {self.board_window} samples before its first output")
        return False

    def _end_document(self):
        if self.forwarded['imu'] and not any(self.published.values()):
            raise BoardSilent(f"the board ({self.endpoint}) sent no nav output for the whole "
                              f"run ({self.forwarded['imu']} IMU samples forwarded)")
        uncovered = len(self._pending)
        if uncovered > self._step:
            self.log(f"the board went quiet {self.timeout_s:g} s before covering the last "
                     f"{uncovered} IMU samples forwarded (its outputs cover {self.consumed}, "
                     f"up to t = {self.t_s} s): its last outputs may be missing")
        board = self.board.summary()
        for name, row in board['streams'].items():
            if row['lost']:
                self.log(f"{name}: {row['lost']} of the board's frames never arrived")
        published = self.bench_end.get('published', {})
        return rundocs.end_document(
            self.role, self.keys.run_id, self.t_s, dict(self.published), summary=None,
            consumed=self.consumed,
            bus=self.health.summary({name: published[topic] for topic, name in self.inputs.items()
                                     if topic in published}),
            realtime=None,
            bridge={'endpoint': str(self.endpoint), 'signed': self.signed,
                    'forwarded': dict(self.forwarded), 'uncovered_imu': uncovered,
                    'board': board,
                    'rejected': {k: self.deframer.rejected[k] for k in REJECT_KINDS},
                    'skipped_bytes': self.deframer.skipped_bytes, 'ignored': dict(self.ignored)})


# -- the command -------------------------------------------------------------------------
