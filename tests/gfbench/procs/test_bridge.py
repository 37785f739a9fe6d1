"""`gfbench mavlink-bridge`: a run's frames to a UDP peer on loopback (watching), and a board
in the nav role over UDP or a serial line (a pseudo-terminal), signed or not; ground-station
telemetry to pymavlink's mavutil as the ground station, fed a run's samples or from `fly
--mavlink`."""
import argparse
import hashlib
import os
import queue
import re
import select
import socket
import threading
import time
from collections import Counter

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.quaternion import Quaternion

from gfbench.bus import rundocs
from gfbench.bus.flow import Presence, announce, parse_ack
from gfbench.bus.session import RunKeys, declare_publisher
from gfbench.eval.score import score
from gfbench.log.runlog import read_run
from gfbench.mavlink.dialect import dialect
from gfbench.mavlink.endpoint import (
    SerialEndpoint,
    UdpEndpoint,
    serial_device,
    signing_key,
    signing_time,
    udp_address,
    udp_url,
)
from gfbench.mavlink.telemetry import SYSTEMS, Vehicle
from gfbench.mavlink.wire import Encoder, ins_stream, message_id, nav_records
from gfbench.offline.pipeline import nav_config, navigate
from gfbench.offline.replay import replay
from gfbench.procs.benchproc import BenchOptions, publish_run
from gfbench.procs.board import COVER_TOLERANCE_S, END_QUIET_S, BoardSilent, NavBridge
from gfbench.procs.bridge import main
from gfbench.procs.navproc import NavFeed
from gfbench.procs.recorder import Recorder
from gfbench.procs.relay import Bridge, TelemetryFeed
from helpers import Fly, Worker, bench_payloads, client, offline, published
from nav.states import INS_KINDS, nav_dtype

QUIET = lambda text: None   # noqa: E731 (the processes' logs are not under test here)
KEY = hashlib.sha256(b'gfbench bridge test key').digest()
NAV_STREAMS = ('nav/state', 'nav/sigma', 'nav/covariance', 'nav/innovation')
ZEROS = [0.0] * 12


class Packer:
    """One sending link, as a MAVLink sender makes frames (header seq counting), signed with
    key as link_id if a key is given."""

    def __init__(self, key=None, link_id=1):
        self.mav = dialect().MAVLink(None, srcSystem=1, srcComponent=1)
        if key is not None:
            s = self.mav.signing
            s.secret_key, s.sign_outgoing, s.link_id, s.timestamp = key, True, link_id, \
                signing_time()

    def frame(self, msg):
        buf = bytes(msg.pack(self.mav))
        self.mav.seq = (self.mav.seq + 1) % 256      # pack() leaves counting to send()
        return buf


def imu_frames(n, packer=None):
    packer = packer or Packer()
    d = dialect()
    return [packer.frame(d.MAVLink_gf_imu_message(0.01 * k, k, 1, 6, [0.5 * k] * 6 + [0.0] * 6))
            for k in range(n)]


def gps_frame(packer=None):
    return (packer or Packer()).frame(dialect().MAVLink_hil_gps_message(
        0, 3, 450000000, 75000000, 300000, 65535, 65535, 0, 0, 0, 0, 65535, 255))


def state_msg(seq, t_s):
    return dialect().MAVLink_gf_nav_state_message(t_s, seq, 0.785, 0.131, 300.0, [1.0, 2.0, 3.0],
                                                  [1.0, 0.0, 0.0, 0.0], [0.0] * 3, 6, ZEROS, 0)


def sigma_msg(seq, t_s):
    return dialect().MAVLink_gf_nav_sigma_message(t_s, seq, [1e-6, 1e-6, 3.0], [0.1] * 3,
                                                  [0.01] * 3, [0.001] * 3, 6, ZEROS)


def verifier(key):
    mav = dialect().MAVLink(None)
    mav.signing.secret_key, mav.signing.timestamp = key, signing_time()
    return mav


class BusCollector:
    """What the bridge publishes on the run's nav streams: (topic, frame) in publication
    order (one subscriber keeps it), and the nav's acks."""

    def __init__(self, session, keys):
        self.frames, self.acks = [], []
        self._subs = [
            session.declare_subscriber(f'{keys.prefix}/nav/**', lambda s: self.frames.append(
                (keys.topic(s.key_expr), s.payload.to_bytes()))),
            session.declare_subscriber(keys.ack('nav'), lambda s: self.acks.append(
                parse_ack(s.payload.to_bytes())))]

    def wait_for_ack(self, timeout=5.0):
        """The acks, once the final one (done) has come."""
        deadline = time.monotonic() + timeout
        while not (self.acks and self.acks[-1]['done']) and time.monotonic() < deadline:
            time.sleep(0.01)
        return list(self.acks)

    def wait_for(self, n, timeout=5.0):
        deadline = time.monotonic() + timeout
        while len(self.frames) < n and time.monotonic() < deadline:
            time.sleep(0.01)
        return list(self.frames)


class FakeBench:
    """The bench's side of a short exchange: the bridge's token awaited, frames published
    on imu and gps as samples (a batch of frames each), the end document."""

    def __init__(self, session, keys):
        self.keys = keys
        Presence(session, keys).wait_for(('nav',))   # the bridge is ready (its token)
        self.pubs = {name: declare_publisher(session, keys.stream(name)) for name in ('imu', 'gps')}
        self.control = declare_publisher(session, keys.control)
        self.token = announce(session, keys, 'bench')

    def put(self, stream, *frames):
        self.pubs[stream].put(b''.join(frames))

    def end(self, published):
        self.control.put(rundocs.encode(rundocs.end_document('bench', self.keys.run_id, 1.0,
                                                             published)))


def udp_socket():
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(('127.0.0.1', 0))
    sock.settimeout(5.0)
    return sock


def free_udp_port():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()


@pytest.fixture
def udp_peer():
    sock = udp_socket()
    yield sock
    sock.close()


# -- watching ------------------------------------------------------------------------------
def test_bridge_relays_frames_of_its_run_only(router, udp_peer):
    keys, other = RunKeys('bridge-a'), RunKeys('bridge-b')
    endpoint = UdpEndpoint(udp_peer.getsockname())
    with client(router) as bridge_session, client(router) as pub_session:
        bridge = Bridge(bridge_session, keys, endpoint, streams=('imu',), log=QUIET)
        time.sleep(0.3)         # the subscription reaches the router
        frames = imu_frames(3)
        imu = declare_publisher(pub_session, keys.stream('imu'))
        # not relayed: another run's frame, a stream not asked for, a JSON document
        declare_publisher(pub_session, other.stream('imu')).put(frames[0])
        declare_publisher(pub_session, keys.stream('gps')).put(frames[0])
        declare_publisher(pub_session, keys.control).put(rundocs.encode(
            rundocs.error_document('bench', keys.run_id, 'not MAVLink')))
        imu.put(frames[0])
        imu.put(frames[1] + frames[2])              # a batch: two frames in one sample
        imu.put(frames[1] + b'\xfdnot a frame')     # a good frame, then garbage
        got = [udp_peer.recv(1024) for _ in range(4)]
        udp_peer.settimeout(0.5)
        with pytest.raises(socket.timeout):    # nothing else came: only this run's imu frames
            udp_peer.recv(1024)
        bridge.close()
    endpoint.close()
    # one datagram per frame, byte for byte, in publication order, batches split: any
    # MAVLink parser reads them
    assert got == [frames[0], frames[1], frames[2], frames[1]]
    msg = dialect().MAVLink(None).decode(bytearray(got[2]))
    assert msg.seq == 2 and msg.accel[0] == pytest.approx(1.0)
    # counted in frames; the garbage after the last good frame is one malformed part
    assert bridge.sent == {'imu': 4}
    assert dict(bridge.health.malformed) == {'garbage': 1}


# -- the nav role: a whole run -------------------------------------------------------------
class Board(threading.Thread):
    """A board playing the nav: our NavFeed behind a UDP socket. It reads GF_IMU and HIL_GPS
    frames from datagrams and sends its outputs back to where the frames came from, each
    batch NavFeed makes as one datagram (several frames in one: the bridge must split
    them). Its configuration (the start document) comes out of band."""

    def __init__(self, sock, start_docs, ins='gf'):
        super().__init__(daemon=True)
        self.sock, self.start_docs = sock, start_docs
        self.feed = NavFeed(self._publish, lambda n, t_s: None, QUIET, ins=ins)
        self.names = {message_id('GF_IMU'): 'imu', message_id('HIL_GPS'): 'gps'}
        self.encoders = {name: Encoder(name) for name in self.feed.streams.values()}
        self.received, self.sent = Counter(), Counter()
        self.reply_to, self.error = None, None
        self.stopping = threading.Event()

    def _publish(self, name, records):
        self.sock.sendto(self.encoders[name].frames(records), self.reply_to)
        self.sent[name] += len(records)

    def run(self):
        try:
            while not self.stopping.is_set():
                while not self.start_docs.empty():
                    self.feed.handle('control', self.start_docs.get())
                if select.select([self.sock], [], [], 0.05)[0]:
                    data, self.reply_to = self.sock.recvfrom(65536)
                    name = self.names[data[7] | data[8] << 8 | data[9] << 16]
                    self.received[name] += 1
                    self.feed.handle(name, data)
        except BaseException as e:      # handed to the test by stop()
            self.error = e

    def stop(self):
        self.stopping.set()
        self.join(5)
        if self.error:
            raise self.error


@pytest.mark.parametrize('ins', ['gf', 'gyro'])
def test_a_board_in_the_nav_role_round_trips_a_run(router, short_profile, tmp_path, ins):
    # the offline reference first: it also leaves the JSBSim truth in the pipeline's cache
    # (JSBSim must not fly in two threads at once)
    run, res = offline(short_profile, 1)
    if ins == 'gyro':   # a board running the gyro INS, on the reference IMU's samples
        res = navigate(run, nav_config(short_profile), 'gyro')
    streams = [ins_stream(ins, name) for name in NAV_STREAMS]
    keys, path = RunKeys('bridge-nav'), tmp_path / 'bridge.mcap'
    sessions = [client(router) for _ in range(4)]
    starts = queue.Queue()

    def start_doc(sample):      # the board's out-of-band configuration: the start document
        if rundocs.decode(sample.payload.to_bytes())['type'] == 'start':
            starts.put(sample.payload.to_bytes())
    sub = sessions[3].declare_subscriber(keys.control, start_doc)
    board_sock = udp_socket()
    # the bridge's window (200 samples) is a whole socket buffer of datagrams at the default
    # 208 kB (~800 B of kernel accounting each); this board thread shares the GIL with the
    # bench, bridge and recorder, and when starved the kernel dropped a few
    board_sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
    endpoint = UdpEndpoint(board_sock.getsockname(), ('127.0.0.1', 0))
    board = Board(board_sock, starts, ins)
    board.start()
    # a generous board timeout: two cores shared with other work may starve the board
    # thread for a while, which is not what this test is about
    nav = NavBridge(sessions[0], keys, endpoint, timeout_s=20.0,
                    log=lambda text: print('bridge:', text), ins=ins)

    def bridge_run():           # as the process does: its token goes with it, however it ends
        try:
            return nav.run()
        finally:
            sessions[0].close()
    bridge = Worker(bridge_run)
    rec = Worker(Recorder(sessions[1], keys, path, QUIET).run)
    bench = Worker(publish_run, sessions[2], keys, short_profile, BenchOptions(1, ins=(ins,)),
                   QUIET)
    for w in (bridge, rec, bench):
        w.start()
    try:
        nav_end = bridge.join_result(60)    # first: a failing bridge is the cause, not its bench
    finally:
        board.stop()            # raises what stopped the board, if anything did
    counts = bench.join_result(30)
    rec.join_result(30)
    sub.undeclare()
    for s in sessions[1:]:
        s.close()
    endpoint.close()
    board_sock.close()
    log = read_run(path)

    # the board's nav, through the bridge and the recorder, is the offline nav bit for bit:
    # every sample reached it in order, and every output came back
    assert log.states.tobytes() == res.states.tobytes()
    assert log.covariances.tobytes() == res.covariances.tobytes()
    for name in ('t_s', 'nu', 'nis', 'accepted'):
        assert log.innovations[name].tobytes() == res.innovations[name].tobytes(), name
    # bench -> bridge -> board: every imu and gps frame the bench published was forwarded,
    # one datagram each, and reached the board intact
    b = nav_end['bridge']
    assert b['forwarded'] == {'imu': counts['imu'], 'gps': counts['gps']}
    assert dict(board.received) == b['forwarded']
    board_bus = board.feed.health.summary({'imu': counts['imu'], 'gps': counts['gps']})
    assert board_bus['malformed_total'] == 0
    assert all(board_bus['streams'][s]['lost'] == board_bus['streams'][s]['reordered'] == 0
               for s in ('imu', 'gps'))
    for s in ('imu', 'gps'):    # and the bridge saw nothing missing on the bus
        assert nav_end['bus']['streams'][s]['lost'] == 0, s
    # board -> bridge -> bus -> recorder: every frame the board sent was published (one
    # per sample) and recorded; nothing rejected, nothing else came from the board
    assert nav_end['published'] == {name: board.sent[name] for name in streams}
    assert nav_end['published'][streams[0]] == len(res.states)
    for name in streams:
        assert log.messages['streams'][name] == {
            'received': board.sent[name], 'published': board.sent[name], 'lost': 0,
            'reordered': 0, 'duplicates': 0}, name
    assert not any(b['rejected'].values()) and b['skipped_bytes'] == 0 and b['ignored'] == {}
    assert log.messages['lost'] == 0 and log.messages['malformed'] == 0 and not log.problems
    # acks: what the board's outputs cover, i.e. every sample up to its last output's time
    last_t = max(res.states['t_s'][-1], res.innovations['t_s'][-1])
    assert nav_end['consumed'] == int(np.sum(run.truth['t_s'] <= last_t + COVER_TOLERANCE_S))
    assert b['uncovered_imu'] == counts['imu'] - nav_end['consumed']
    # the filter's summary is the board's own: absent, and the scorer copes with that
    assert log.nav_summary is None
    # replayed, the board's log gives its nav again, bit for bit: the recorded inputs are
    # what the board saw, in the order it applied them
    again = read_run(replay(path, tmp_path / 'replayed.mcap').path)
    assert again.ins == (ins,) and again.states.tobytes() == log.states.tobytes()
    assert again.covariances.tobytes() == log.covariances.tobytes()
    assert again.innovations['nis'].tobytes() == log.innovations['nis'].tobytes()
    assert score(log)['divergence']['filter']['diverged'] is None


# -- the nav role: signing -----------------------------------------------------------------
def tampered(frame):
    """A signed frame with one payload byte changed and its CRC made good again: only the
    signature can tell."""
    f = bytearray(frame)
    f[12] ^= 0x01
    end = 10 + f[1]
    cls = dialect().mavlink_map[f[7] | f[8] << 8 | f[9] << 16]
    crc = dialect().x25crc(bytes(f[1:end]) + bytes([cls.crc_extra])).crc
    f[end:end + 2] = crc.to_bytes(2, 'little')
    return bytes(f)


def test_signed_frames_are_verified_and_the_bridge_signs_its_own(router):
    keys = RunKeys('bridge-signed')
    board, bind = udp_socket(), free_udp_port()
    endpoint = UdpEndpoint(board.getsockname(), bind)
    with client(router) as bridge_session, client(router) as bench_session:
        collector = BusCollector(bench_session, keys)
        bridge = Worker(NavBridge(bridge_session, keys, endpoint, key=KEY, log=QUIET).run)
        bridge.start()
        bench = FakeBench(bench_session, keys)
        imu = imu_frames(3)
        gps = gps_frame()
        bench.put('gps', gps)
        bench.put('imu', *imu)
        out = [board.recv(1024) for _ in range(4)]
        signed = Packer(KEY)
        good_state = signed.frame(state_msg(0, 0.01))          # covers IMU samples 0 and 1
        unsigned = Packer().frame(state_msg(1, 0.02))
        bad = tampered(signed.frame(state_msg(2, 0.02)))
        # a far-future timestamp under a wrong signature: pymavlink alone would record the
        # timestamp and refuse every genuine frame after it as old
        forged = bytearray(signed.frame(state_msg(3, 0.02)))
        forged[-12:-6] = (2 ** 48 - 1).to_bytes(6, 'little')
        good_sigma = signed.frame(sigma_msg(0, 0.01))
        for f in (good_state, unsigned, bad, bytes(forged), good_state, good_sigma):
            board.sendto(f, bind)       # the bridge listens on its bound address
        published = collector.wait_for(2)
        bench.end({'imu': 3, 'gps': 1})
        doc = bridge.join_result(10)
        acks = collector.wait_for_ack()
    endpoint.close()
    board.close()

    # the bridge's frames verify with the key, are the bench's frames otherwise (payload,
    # seq), and are refused without it
    check = verifier(KEY)
    for f, original in zip(out, [gps] + imu):
        m, o = check.decode(bytearray(f)), dialect().MAVLink(None).decode(bytearray(original))
        assert f[2] & 0x01 and m.get_seq() == o.get_seq() and m.to_dict() == o.to_dict()
    assert check.signing.goodsig_count == 4     # every one of them carried a good signature
    with pytest.raises(dialect().MAVError, match='signature'):   # a key of its own matters
        verifier(bytes(32)).decode(bytearray(out[0]))
    # only the two genuine frames got through, unchanged, signature included
    assert published == [('nav/state', good_state), ('nav/sigma', good_sigma)]
    # the others were counted by why: unsigned, tampered + forged, and the replay
    rejected = doc['bridge']['rejected']
    assert {k: v for k, v in rejected.items() if v} == {'unsigned': 1, 'bad_signature': 2,
                                                        'old_timestamp': 1}
    assert doc['published'] == {'nav/state': 1, 'nav/sigma': 1, 'nav/covariance': 0,
                                'nav/innovation': 0}
    # the ack counts what the genuine output covers: samples 0 and 1 (t <= 0.01 s)
    assert doc['consumed'] == 2 and acks[-1] == {'imu': 2, 't_s': 0.01, 'done': True}
    assert doc['bridge']['uncovered_imu'] == 1 and doc['summary'] is None


# -- the nav role: a serial line -----------------------------------------------------------
def read_frames(fd, n, timeout=5.0):
    """The first n MAVLink frames a peer reads from fd, with pymavlink's own parser."""
    mav, frames = dialect().MAVLink(None), []
    deadline = time.monotonic() + timeout
    while len(frames) < n and time.monotonic() < deadline:
        if select.select([fd], [], [], 0.1)[0]:
            frames += [bytes(m.get_msgbuf()) for m in mav.parse_buffer(os.read(fd, 4096)) or ()]
    return frames


def test_a_board_on_a_serial_line_with_garbage_between_frames(router):
    keys = RunKeys('bridge-serial')
    master, slave = os.openpty()        # the master end is the board's side of the line
    endpoint = SerialEndpoint(os.ttyname(slave), 57600)
    rng = np.random.default_rng(6)
    noise = [rng.integers(0, 256, 40, dtype=np.uint8).tobytes() for _ in range(2)]
    packer = Packer()
    state0, sigma0 = packer.frame(state_msg(0, 0.02)), packer.frame(sigma_msg(0, 0.02))
    state1, sigma1 = packer.frame(state_msg(1, 0.05)), packer.frame(sigma_msg(1, 0.05))
    timeout_s = END_QUIET_S + 2.0
    with client(router) as bridge_session, client(router) as bench_session:
        collector = BusCollector(bench_session, keys)
        bridge = Worker(NavBridge(bridge_session, keys, endpoint, timeout_s=timeout_s,
                                  log=QUIET).run)
        bridge.start()
        bench = FakeBench(bench_session, keys)
        imu, gps = imu_frames(8), gps_frame()
        bench.put('gps', gps)
        for k in range(0, 8, 4):
            bench.put('imu', *imu[k:k + 4])       # batches of four frames
        at_board = read_frames(master, 9)
        # line noise, then a false header announcing a 255-byte payload right before a
        # genuine frame (pymavlink's parser would swallow the genuine frames with it)
        os.write(master, noise[0] + b'\xfd\xff\x00' + state0 + sigma0)
        collector.wait_for(2)
        bench.end({'imu': 8, 'gps': 1})
        # a slow board: its last outputs come after END_QUIET_S, a frame split across writes
        time.sleep(END_QUIET_S + 0.5)
        os.write(master, noise[1] + state1[:7])
        time.sleep(0.05)
        os.write(master, state1[7:] + sigma1)
        doc = bridge.join_result(10)
        published = collector.wait_for(4)
    endpoint.close()
    os.close(master)
    os.close(slave)

    # the line carried the bench's frames byte for byte, in bus order, batches split
    assert at_board == [gps] + imu
    # every genuine frame from the board was found and published, in order, the late ones
    # too: state0 covered 3 samples (t <= 0.02 s), so 5 uncovered meant "still at work"
    assert published == [('nav/state', state0), ('nav/sigma', sigma0), ('nav/state', state1),
                         ('nav/sigma', sigma1)]
    # and every other byte was accounted for as skipped: the noise and the false header
    b = doc['bridge']
    assert b['skipped_bytes'] == len(noise[0]) + 3 + len(noise[1])
    assert b['rejected']['garbage'] >= 2 and b['rejected']['unsigned'] == 0
    # state1 at t = 0.05 s covers samples 0-5 (t = 0.00 ... 0.05)
    assert doc['consumed'] == 6 and b['uncovered_imu'] == 2
    assert b['endpoint'].startswith('serial') and b['forwarded'] == {'imu': 8, 'gps': 1}


# -- the nav role: faults ------------------------------------------------------------------
def test_a_silent_board_is_reported_and_never_flooded(router, udp_peer):
    keys = RunKeys('bridge-silent')
    endpoint = UdpEndpoint(udp_peer.getsockname())
    timeout_s = 0.5
    with client(router) as bridge_session, client(router) as bench_session:
        bridge = Worker(NavBridge(bridge_session, keys, endpoint, board_window=3,
                                  timeout_s=timeout_s, log=QUIET).run)
        bridge.start()
        bench = FakeBench(bench_session, keys)
        bench.put('imu', *imu_frames(6))
        t0 = time.monotonic()
        with pytest.raises(BoardSilent, match='no nav output'):
            bridge.join_result(10)
        elapsed = time.monotonic() - t0
        got = []
        udp_peer.settimeout(0.2)
        try:
            while True:
                got.append(udp_peer.recv(1024))
        except socket.timeout:
            pass
    endpoint.close()
    # a board that never answers gets the window's worth and no more (what UDP would drop)
    assert len(got) == 3
    # and is reported once its silence exceeds the timeout (polling adds up to 0.1 s, the
    # bus and thread start-up well under a second)
    assert timeout_s <= elapsed < timeout_s + 1.5


# -- the command line ----------------------------------------------------------------------
def test_endpoint_and_key_options_are_checked(tmp_path, capsys):
    assert udp_address('127.0.0.1:14550') == ('127.0.0.1', 14550)
    for bad in ('14550', '127.0.0.1:', 'host:0', 'host:port'):   # a usable HOST:PORT only
        with pytest.raises(argparse.ArgumentTypeError, match='HOST:PORT'):
            udp_address(bad)
    # a baud rate only if termios has it; 115200 if none is given
    assert serial_device('/dev/ttyUSB0:57600') == ('/dev/ttyUSB0', 57600)
    assert serial_device('/dev/ttyS0') == ('/dev/ttyS0', 115200)
    with pytest.raises(argparse.ArgumentTypeError, match='baud rate 12345: expected one of'):
        serial_device('/dev/ttyUSB0:12345')
    # the key as 64 hex digits, or a file holding them; anything else names what was wrong
    assert signing_key(KEY.hex()) == KEY
    (tmp_path / 'key').write_text(KEY.hex().upper() + '\n')
    assert signing_key(str(tmp_path / 'key')) == KEY
    (tmp_path / 'short').write_text(KEY.hex()[:62])
    with pytest.raises(argparse.ArgumentTypeError, match='64 hex digits'):
        signing_key(str(tmp_path / 'short'))
    with pytest.raises(argparse.ArgumentTypeError, match='neither 64 hex digits nor'):
        signing_key(str(tmp_path / 'missing'))
    # options that do not go together, and an endpoint that cannot be opened, are input
    # errors (exit 2) before the bus is joined
    assert main(['--nav', '--streams', 'imu', '--run-id', 'r']) == 2
    assert '--streams selects what a watcher gets' in capsys.readouterr().err
    assert main(['--serial', str(tmp_path / 'no-tty'), '--run-id', 'r']) == 2
    assert 'cannot open' in capsys.readouterr().err
    (tmp_path / 'plain').write_text('')
    assert main(['--serial', str(tmp_path / 'plain'), '--run-id', 'r']) == 2
    assert 'is not a terminal device' in capsys.readouterr().err


# -- ground-station telemetry ----------------------------------------------------------------
# pymavlink's mavutil is the ground station. Its frames are MAVLink 2 from the start
# (MAVLINK20; otherwise it switches on the first frame and drops its signing setup then)
def listening_gcs(monkeypatch, key=None):
    """A mavutil connection listening on a free loopback port, as a ground station does;
    (connection, its address)."""
    monkeypatch.setenv('MAVLINK20', '1')    # mavutil sets it itself; undone after the test
    address = free_udp_port()
    gcs = mavutil.mavlink_connection(f'udpin:{address[0]}:{address[1]}', dialect='common')
    # a burst of a few hundred datagrams must not overflow the kernel's queue while the
    # test thread is elsewhere (the limit is net.core.rmem_max)
    gcs.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    if key is not None:
        gcs.setup_signing(key, sign_outgoing=False)
    return gcs, address


def drain(gcs, into, timeout=0.0):
    """Every message that has arrived (blocking up to timeout for the first): into[]."""
    m = gcs.recv_match(blocking=timeout > 0, timeout=timeout)
    while m is not None:
        into.append(m)
        m = gcs.recv_match(blocking=False)


def body_yaw(q, angle):
    """q_nb (N, 4) turned by angle (rad) about the body z axis: q (x) (cos a/2, 0, 0, sin a/2)."""
    w, x, y, z = q.T
    c, s = np.cos(angle / 2), np.sin(angle / 2)
    return np.stack([w * c - z * s, x * c + y * s, y * c - x * s, z * c + w * s], -1)


def within_float32(got, want):
    # a float32 field holds the double rounded to float32; the oracle's double may differ
    # from the sender's by an ulp of double, so one float32 step apart at most
    return abs(got - want) <= np.spacing(np.float32(abs(want))) + 1e-12


def check_position(m, rec, home_h_m):
    """A GLOBAL_POSITION_INT against its solution or truth record: each integer is the value
    rounded to its resolution (1e-7 deg, 1 mm, 1 cm/s, 0.01 deg), so within half a step
    (and a rounding of the test's double arithmetic)."""
    half = 0.5 + 1e-6
    assert abs(m.lat - np.degrees(rec['lat_rad']) * 1e7) <= half
    assert abs(m.lon - np.degrees(rec['lon_rad']) * 1e7) <= half
    assert abs(m.alt - rec['h_m'] * 1e3) <= half
    assert abs(m.relative_alt - (rec['h_m'] - home_h_m) * 1e3) <= half + 1e-6
    for got, v in zip((m.vx, m.vy, m.vz), rec['v_n']):
        assert abs(got - 100 * v) <= half
    yaw = Quaternion(list(rec['q_nb'])).euler[2]
    assert abs((m.hdg - np.degrees(yaw) * 100 + 18000) % 36000 - 18000) <= half + 1e-3


def check_attitude(att, quat, rec):
    """ATTITUDE: the Euler angles of q_nb (pymavlink's own conversion, the aerospace ZYX
    sequence, as an independent reference), ATTITUDE_QUATERNION: q_nb itself; and the
    rates omega_ib_b; each the double rounded to float32."""
    roll, pitch, yaw = Quaternion(list(rec['q_nb'])).euler
    assert within_float32(att.roll, roll) and within_float32(att.pitch, pitch)
    wrapped = (att.yaw - yaw + np.pi) % (2 * np.pi) - np.pi + yaw     # +-pi are one heading
    assert within_float32(wrapped, yaw)
    for m in (att, quat):
        for got, w in zip((m.rollspeed, m.pitchspeed, m.yawspeed), rec['omega_ib_b']):
            assert within_float32(got, w)
    for got, q in zip((quat.q1, quat.q2, quat.q3, quat.q4), rec['q_nb']):
        assert within_float32(got, q)


def by_system(messages, kind):
    out = {}
    for m in messages:
        if m.get_type() == kind:
            out.setdefault(m.get_srcSystem(), []).append(m)
    return out


def every_second(records):
    """The records of even tenths of a second: at 5 Hz, every second one of a 10 Hz stream."""
    return np.round(records['t_s'] * 10) % 2 == 0


def at_time(records):
    """time_boot_ms -> record: the sim time in ms (records of distinct milliseconds)."""
    return {int(round(t * 1e3)): r for t, r in zip(records['t_s'].tolist(), records)}


def test_a_ground_station_sees_each_ins_and_the_truth_as_a_vehicle(short_profile, monkeypatch):
    run, res = offline(short_profile, 1)
    # the second INS's solution: the GF-INS's moved 1e-5 rad north, 7 m up and turned 0.3
    # rad, so that a vehicle showing the other's would fail
    gyro = res.states.copy()
    gyro['lat_rad'] += 1e-5
    gyro['h_m'] += 7.0
    gyro['q_nb'] = body_yaw(gyro['q_nb'], 0.3)
    solutions = {'gf': res.states, 'gyro': gyro}
    start = rundocs.start_document('t', run, 'fixed-wing', 10, 2000, ('nav',))
    start['ins'] = ['gf', 'gyro']
    # the run's samples in time order, as the bus delivers them: the bench's gps and truth,
    # each INS's solution 5 states a sample
    samples = [(s.due_s, s.stream, s.payload) for s in bench_payloads(run)
               if s.stream in ('gps', 'truth')]
    for ins, states in solutions.items():
        enc = Encoder(ins_stream(ins, 'nav/state'))
        samples += [(states['t_s'][k:k + 5][-1], ins_stream(ins, 'nav/state'),
                     enc.frames(nav_records(k, states[k:k + 5])[0]))
                    for k in range(0, len(states), 5)]
    samples.sort(key=lambda s: s[0])
    ends = [rundocs.end_document(role, 't', 90.0, {}) for role in ('bench', 'nav', 'nav-gyro')]

    gcs, address = listening_gcs(monkeypatch, KEY)
    endpoint = UdpEndpoint(address)
    feed = TelemetryFeed(endpoint, key=KEY, log=QUIET)
    got = []
    feed.handle('control', rundocs.encode(start))
    first = gcs.wait_heartbeat(timeout=10)      # the vehicles exist once the run starts
    # a clock of our own for the feed's wall-time schedule: a heartbeat every 20 samples
    clock = 0.0
    for _, topic, payload in samples:
        feed.handle(topic, payload)
        feed.tick(clock)
        clock += 0.05
        drain(gcs, got)
    for doc in ends:
        feed.handle('control', rundocs.encode(doc))
    feed.flush()
    # everything is sent; what has not arrived yet is in the kernel's hands on loopback
    truth = run.truth[::10]     # what the bench publishes: every 10th sample, 10 Hz
    sources = {1: res.states, 2: gyro, 10: truth}
    expected = {sysid: int(np.sum(every_second(records))) for sysid, records in sources.items()}
    d = dialect()

    def arrived():
        # every position, and each vehicle's last HEARTBEAT (the end documents': sent after
        # the positions, so on loopback they may still be in flight when those are in)
        positions = by_system(got, 'GLOBAL_POSITION_INT')
        beats = by_system(got, 'HEARTBEAT')
        return (all(len(positions.get(s, ())) >= n for s, n in expected.items())
                and all(beats.get(s) and beats[s][-1].system_status == d.MAV_STATE_POWEROFF
                        for s in SYSTEMS.values()))

    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and not arrived():
        drain(gcs, got, timeout=0.5)
    endpoint.close()
    gcs.close()

    # every INS kind and the truth are vehicles of distinct system ids; the HEARTBEATs say
    # fixed wing, from the autopilot component (what QGroundControl makes vehicles of)
    assert set(SYSTEMS) == {*INS_KINDS, 'truth'} and len(set(SYSTEMS.values())) == len(SYSTEMS)
    assert first.type == d.MAV_TYPE_FIXED_WING and first.get_srcComponent() == 1
    beats = by_system([first] + got, 'HEARTBEAT')
    assert set(beats) == {SYSTEMS['gf'], SYSTEMS['gyro'], SYSTEMS['truth']}
    for sysid, hb in beats.items():
        assert all(h.type == d.MAV_TYPE_FIXED_WING and h.autopilot == d.MAV_AUTOPILOT_GENERIC
                   and h.get_srcComponent() == d.MAV_COMP_ID_AUTOPILOT1 for h in hb), sysid
        # each ended with its process's end document
        assert hb[-1].system_status == d.MAV_STATE_POWEROFF, sysid
    status = {s: {h.system_status for h in hb} for s, hb in beats.items()}
    # the GF-INS aligned (parked, the first 30 s) then navigated; the truth stood, then flew
    assert res.states['aligning'][0] and not res.states['aligning'][-1]
    assert {d.MAV_STATE_CALIBRATING, d.MAV_STATE_ACTIVE} <= status[1]
    assert run.truth['on_ground'][0] and not run.truth['on_ground'][-1]
    assert {d.MAV_STATE_STANDBY, d.MAV_STATE_ACTIVE} <= status[10]

    # every frame carried a good signature (pymavlink drops the others), and each vehicle
    # is one link: its header seqs run on without a gap, whatever the message
    assert gcs.mav.signing.goodsig_count == len(got) + 1 and gcs.mav.signing.badsig_count == 0
    assert gcs.mav_loss == 0

    positions = by_system(got, 'GLOBAL_POSITION_INT')
    attitudes, quats = by_system(got, 'ATTITUDE'), by_system(got, 'ATTITUDE_QUATERNION')
    huds = by_system(got, 'VFR_HUD')
    for sysid, records in sources.items():
        # the solutions and the truth come at 10 Hz: at 5 Hz, every second one, once
        assert np.allclose(np.diff(records['t_s']), 0.1)
        times = [int(round(t * 1e3)) for t in records['t_s'][every_second(records)]]
        for kind in (positions, attitudes, quats):
            assert sorted(m.time_boot_ms for m in kind[sysid]) == times, sysid
        assert len(huds[sysid]) == len(times)
        lookup, home = at_time(records), records['h_m'][0]
        for m in positions[sysid]:
            check_position(m, lookup[m.time_boot_ms], home)
        quat_at = {m.time_boot_ms: m for m in quats[sysid]}
        for m in attitudes[sysid]:
            check_attitude(m, quat_at[m.time_boot_ms], lookup[m.time_boot_ms])
        # VFR_HUD has no time: the n-th is the n-th position's state
        for m, p in zip(huds[sysid], positions[sysid]):
            r = lookup[p.time_boot_ms]
            v = r['v_n']
            assert within_float32(m.groundspeed, np.hypot(v[0], v[1]))
            assert within_float32(m.airspeed, np.linalg.norm(v))   # still air: |v|
            assert within_float32(m.climb, -v[2]) and within_float32(m.alt, r['h_m'])
            assert abs((m.heading - np.degrees(Quaternion(list(r['q_nb'])).euler[2]) + 180)
                       % 360 - 180) <= 0.5 + 1e-6

    # GPS_RAW_INT: each INS vehicle shows the run's fixes (1 Hz, below the rate: all of
    # them), which are at the message's resolution already; the accuracies are the
    # receiver's 1-sigma: v_acc its height's, h_acc its horizontal drms (a sphere of
    # 6371 km is within 0.7 % of the ellipsoid's radii)
    fixes = by_system(got, 'GPS_RAW_INT')
    assert set(fixes) == {1, 2}
    sig = start['gps']
    sent = run.gps[:published(bench_payloads(run), ('gps',))['gps']]    # what the bench sent
    for sysid, ms in fixes.items():
        assert [m.time_usec for m in ms] == [round(t * 1e6) for t in sent['t_s']], sysid
        for m, fix in zip(ms, sent):
            assert m.lat == round(np.degrees(fix['lat_rad']) * 1e7)
            assert m.lon == round(np.degrees(fix['lon_rad']) * 1e7)
            assert m.alt == m.alt_ellipsoid == round(fix['h_m'] * 1e3) and m.fix_type == 3
            drms = 6371e3 * np.hypot(sig['sigma_lat_rad'],
                                     sig['sigma_lon_rad'] * np.cos(fix['lat_rad']))
            assert abs(m.h_acc - 1e3 * drms) <= 0.007 * 1e3 * drms
            assert m.v_acc == round(1e3 * sig['sigma_h_m'])


def test_a_watcher_that_missed_the_start_sees_the_vehicles_all_the_same(short_profile,
                                                                      monkeypatch):
    _, res = offline(short_profile, 1)
    gcs, address = listening_gcs(monkeypatch)
    endpoint = UdpEndpoint(address)
    feed = TelemetryFeed(endpoint, log=QUIET)
    # no start document: the gyro INS's solution alone, from mid-run (unsigned, as without
    # --signing-key)
    k = len(res.states) // 2
    feed.handle('gyro/nav/state', Encoder('gyro/nav/state').frames(
        nav_records(k, res.states[k:k + 10])[0]))
    feed.tick(0.0)
    got = []
    beat = gcs.wait_heartbeat(timeout=10)
    drain(gcs, got, timeout=2.0)
    endpoint.close()
    gcs.close()
    # its vehicle: system 2, navigating; its position from where the watcher joined on
    assert beat.get_srcSystem() == SYSTEMS['gyro'] and beat.type == dialect().MAV_TYPE_FIXED_WING
    assert beat.system_status == dialect().MAV_STATE_ACTIVE
    positions = by_system(got, 'GLOBAL_POSITION_INT')[SYSTEMS['gyro']]
    lookup = at_time(res.states)
    assert positions and all(lookup[m.time_boot_ms]['t_s'] >= res.states['t_s'][k]
                             for m in positions)
    for m in positions:
        check_position(m, lookup[m.time_boot_ms], res.states['h_m'][k])


def test_fly_mavlink_shows_the_run_to_a_ground_station(short_profile, tmp_path, monkeypatch):
    gcs, address = listening_gcs(monkeypatch)
    got, stop = [], threading.Event()

    def listen():               # the ground station, reading as the run flies
        while not stop.is_set():
            drain(gcs, got, timeout=0.2)
    reader = threading.Thread(target=listen, daemon=True)
    reader.start()
    try:
        code, _, stderr = Fly(short_profile, tmp_path / 'm.mcap', '--mavlink',
                              f'udp:{address[0]}:{address[1]}').wait(300)
        # the last frames are on loopback already; let the reader take them
        n = -1
        while n != len(got):
            n = len(got)
            time.sleep(1.0)
    finally:
        stop.set()
        reader.join(5)
        gcs.close()
    assert code == 0, stderr
    log = read_run(tmp_path / 'm.mcap')
    # fly says where its router listens and how to watch it from another terminal
    m = re.search(r'run (\S+) on (tcp/127\.0\.0\.1:\d+) \(watch it: gfbench mavlink-bridge '
                  r'--connect (\S+) --run-id (\S+)\)', stderr)
    assert m and m.group(1) == m.group(4) == log.meta['run_id'] and m.group(2) == m.group(3), \
        stderr
    # a vehicle per INS of the run and one for the truth, fixed wing
    beats = by_system(got, 'HEARTBEAT')
    assert set(beats) == {SYSTEMS[ins] for ins in log.ins} | {SYSTEMS['truth']}
    assert all(h.type == dialect().MAV_TYPE_FIXED_WING for hb in beats.values() for h in hb)
    # every position a ground station got is the logged nav's (or truth's) at its time, to
    # the message's resolution. UDP may drop frames on a loaded machine, so not all need
    # have come (the test above counts them), but some of each did
    positions = by_system(got, 'GLOBAL_POSITION_INT')
    sources = {SYSTEMS[ins]: log.for_ins(ins).states for ins in log.ins}
    sources[SYSTEMS['truth']] = log.truth
    for sysid, records in sources.items():
        lookup = at_time(records)
        assert positions.get(sysid), sysid
        for p in positions[sysid]:
            check_position(p, lookup[p.time_boot_ms], records['h_m'][0])


def test_telemetry_options_are_checked(capsys):
    assert udp_url('udp:127.0.0.1:14550') == ('127.0.0.1', 14550)
    for bad in ('127.0.0.1:14550', 'tcp:127.0.0.1:14550', 'udp:host', 'udp:'):
        with pytest.raises(argparse.ArgumentTypeError, match='expected udp:HOST:PORT'):
            udp_url(bad)
    # the rate is the telemetry's: a positive number, and not where no telemetry goes out
    with pytest.raises(SystemExit) as exit_:
        main(['--rate', '0', '--run-id', 'r'])
    assert exit_.value.code == 2 and "expected a positive number" in capsys.readouterr().err
    assert main(['--nav', '--rate', '2', '--run-id', 'r']) == 2
    assert '--rate is the ground-station telemetry' in capsys.readouterr().err
    assert main(['--streams', 'imu', '--rate', '2', '--run-id', 'r']) == 2
    assert 'not with --streams' in capsys.readouterr().err
    with pytest.raises(ValueError, match='expected a finite rate > 0'):
        TelemetryFeed(None, rate_hz=float('inf'))


def test_a_diverged_solution_is_counted_and_not_sent():
    states = np.zeros(4, nav_dtype(6))
    states['t_s'] = [0.0, 0.2, 0.4, 0.6]
    states['q_nb'] = [1.0, 0.0, 0.0, 0.0]
    states['h_m'] = [100.0, np.nan, 3e6, 100.0]     # NaN, and beyond GLOBAL_POSITION_INT's int32 mm
    v = Vehicle('gf', rate_hz=10.0)
    v.take(states)
    # the two records no message can carry are counted; the others go out, one each
    assert v.unsendable == 2
    assert sum(name == 'GLOBAL_POSITION_INT' for name, _ in v.flush()) == 2
