"""What the tests share: profiles and runs made once per session, the bench's bus samples
of an offline run, logs written the recorder's way without a bus, children started from
this checkout, and small assertions. Fixtures are in conftest.py.

Zenoh runs on loopback only, on a free port, with multicast scouting off (gfbench.bus).
write_log() writes the MCAP run log a run would leave, the recorder's way (runlog's
LogWriter, one message per frame of wire's records, rundocs' documents) but without the bus
or its processes, in a few seconds instead of a `gfbench fly`'s half minute. IMU frames are
left out (the scorer does not use them; the start document still states their number);
truth goes out every `truth_every` IMU samples as on the bus; messages are in time order as
a recording's are, so a file cut short holds the first part of every stream.
"""
import functools
import json
import os
import re
import subprocess
import sys
import threading
import time
from functools import cache
from pathlib import Path
from typing import NamedTuple

import numpy as np
from mcap.reader import make_reader

from bench.profile import DEFAULT_PROFILE, PROFILE_DIR, load_profile
from gfbench.bus import rundocs
from gfbench.bus.session import BusConfig, open_session
from gfbench.log.runlog import LogWriter
from gfbench.mavlink.wire import (
    Encoder,
    codec,
    covariance_records,
    gps_records,
    innovation_records,
    innovations_from,
    nav_from,
    nav_records,
    truth_records,
)
from gfbench.offline import pipeline
from gfbench.offline.pipeline import nav_config, navigate, simulate
from gfbench.offline.runs import runlog_from_offline
from gfbench.procs.benchproc import BENCH_STREAMS, bus_batches
from gfbench.procs.live import run_channels
from gfbench.procs.navproc import NavFeed
from nav import earth
from nav.rotation import attitude_error, euler_from_quat, mat_from_quat
from nav.states import NavState

ROOT = Path(__file__).resolve().parent.parent   # the checkout

# Parked 30 s for the alignment, then the take-off roll and climb-out: 90 s at 100 Hz,
# 9001 IMU samples, GPS at 1 Hz with a 0.1 s latency (so fixes go out between samples'
# times of validity and their use, which is what gps_before orders).
SHORT_PROFILE = '''\
name = "bus-short"
description = "test: parked 30 s for alignment, then the take-off roll and climb-out"
aircraft = "c172x"
duration_s = 90
sim_rate_hz = 200

[initial]
lat_deg = 45.0
lon_deg = 7.5
alt_m = 300.0
on_ground = true
heading_deg = 90.0

[imu]
half_size_m = 0.1
lever_arm_m = [0.3, 0.0, 0.1]
grade = "paper"
rate_hz = 100

[gps]
rate_hz = 1
latency_s = 0.1

[nav]
alignment_s = 30

[[timeline]]
t_s = 30
brakes = 0
[[timeline]]
t_s = 30
throttle = 1.0
[[timeline]]
t_s = 30
flaps_deg = 10
[[timeline]]
t_s = 30
heading_deg = 90
[[timeline]]
t_s = 30
altitude_m = 600
'''

def air_profile(name, description, duration_s, turns):
    """The text of a c172x air start at 1000 m, 100 kt, 45 N 7.5 E flying north with 1 mg
    of bias knowledge, then turning to each (t_s, heading_deg) of turns."""
    timeline = ''.join(f"[[timeline]]\nt_s = {t}\nheading_deg = {h}\n" for t, h in turns)
    return f'''\
name = "{name}"
description = "test: {description}"
aircraft = "c172x"
duration_s = {duration_s}

[initial]
lat_deg = 45.0
lon_deg = 7.5
alt_m = 1000.0
on_ground = false
airspeed_kt = 100
heading_deg = 0.0

[nav]
initial_bias_sigma_ug = 1000

''' + timeline


# An air start (the AirStart state and P0 travel in the start document).
AIR_PROFILE = air_profile('bus-air', 'air start at 1000 m, one turn', 40, ((10, 90),))


def write_profile(directory, text):
    name = text.split('"')[1]
    path = directory / f'{name}.toml'
    path.write_text(text)
    return load_profile(path)


def checkout_env(*paths):
    """This environment with the checkout (then paths) on PYTHONPATH: for the `python -m`
    and `python -c` children a test starts."""
    return dict(os.environ, PYTHONPATH=os.pathsep.join(map(str, (ROOT, *paths))))


@functools.cache
def offline(profile, seed):
    """(SensorRun, NavResult) of the offline pipeline, computed once per test session."""
    cfg = pipeline.nav_config(profile)
    run = pipeline.simulate(profile, seed, cfg=cfg)
    return run, pipeline.navigate(run, cfg)


class BusSample(NamedTuple):
    """One bus sample the bench publishes: its stream, its payload (a batch of frames),
    the sim time it may go out at (bus_batches' due_s) and how many frames it holds."""
    stream: str
    payload: bytes
    due_s: float
    frames: int


def bench_payloads(run, every=10, batch=10):
    """The bench's bus samples of an offline SensorRun, in exactly its publication order:
    bench.publisher.bus_batches over the run as one piece, each stream framed by its own
    Encoder (its own MAVLink link), as publish_run sends them; a list of BusSample."""
    encoders = {name: Encoder(name) for name in BENCH_STREAMS}
    return [BusSample(name, encoders[name].frames(records), due_s, len(records))
            for name, records, due_s in bus_batches([run.whole()], every, batch)]


def published(samples, streams=BENCH_STREAMS):
    """Frames (= records) per stream of bus samples: the counts of the bench's end document."""
    counts = dict.fromkeys(streams, 0)
    for s in samples:
        if s.stream in counts:
            counts[s.stream] += s.frames
    return counts


def client(endpoint):
    return open_session(BusConfig(connect=(endpoint,)))


class Worker(threading.Thread):
    """A thread whose result or exception join_result() hands back."""

    def __init__(self, target, *args):
        super().__init__(daemon=True)
        self._target_fn, self._args = target, args
        self.result = self.error = None

    def run(self):
        try:
            self.result = self._target_fn(*self._args)
        except BaseException as e:      # handed to the test thread by join_result
            self.error = e

    def join_result(self, timeout):
        self.join(timeout)
        if self.is_alive():
            raise TimeoutError(f"{self._target_fn.__name__} still running after {timeout} s")
        if self.error is not None:
            raise self.error
        return self.result


RUN_ID = 'test-run'


@cache
def offline_run(seed=1, mode=None):
    """(SensorRun, NavResult, RunLog) of the default profile."""
    profile = load_profile(DEFAULT_PROFILE)
    cfg = nav_config(profile, mode=mode)
    run = simulate(profile, seed, cfg=cfg)
    res = navigate(run, cfg)
    return run, res, runlog_from_offline(run, res, cfg.mode)


def _streams(run, res, truth_every, covariance):
    """(topic, wire records, t_s) of every recorded stream; seqs count from 0 in each."""
    truth = run.truth[::truth_every]
    yield 'truth', truth_records(0, truth), truth['t_s']
    yield 'gps', gps_records(run.gps), run.gps['t_s']
    state, sigma = nav_records(0, res.states)
    yield 'nav/state', state, res.states['t_s']
    yield 'nav/sigma', sigma, res.states['t_s']
    if covariance:
        yield 'nav/covariance', covariance_records(0, res.covariances), res.states['t_s']
    yield 'nav/innovation', innovation_records(0, res.innovations), res.innovations['t_s']


def _messages(run, res, truth_every, covariance):
    """(t_s, topic, seq, records) of every recorded frame, records a one-record batch."""
    for topic, records, t_s in _streams(run, res, truth_every, covariance):
        for seq, t in enumerate(t_s.tolist()):
            yield t, topic, seq, records[seq:seq + 1]


def write_log(path, run, res, mode, truth_every=10, covariance=True):
    """covariance=False: without the nav's covariance records, as logs older than them."""
    out = LogWriter(path)
    start = rundocs.start_document(RUN_ID, run, mode, truth_every, 64, ('nav', 'record'))
    out.document('control', start, start['t_s'])
    out.metadata('gfbench.run', start)
    published = {}
    for t_s, topic, seq, records in sorted(_messages(run, res, truth_every, covariance),
                                           key=lambda m: m[0]):
        out.frames(topic, codec(topic), records, [t_s], [seq])
        published[topic] = published.get(topic, 0) + 1
    t_end = float(run.truth['t_s'][-1])
    for role in ('bench', 'nav'):
        counts = {k: n for k, n in published.items() if k.startswith('nav/') == (role == 'nav')}
        extra = {'summary': res.summary} if role == 'nav' else {}
        out.document('control', rundocs.end_document(role, RUN_ID, t_end, counts, **extra),
                     t_end)
    out.close()
    return path


AIR_START = '''\
name = "{name}"
description = "test"
aircraft = "{aircraft}"
duration_s = {duration}
[initial]
lat_deg = 45.0
lon_deg = 7.0
alt_m = {alt}
on_ground = false
airspeed_kt = {kt}
heading_deg = 0
[imu]
lever_arm_m = {arm}
[nav]
initial_bias_sigma_ug = 1000
'''


# a c172x air start at 800 m, 100 kt, flying north with 0.1 mg of bias knowledge (the
# filter's tests of a turn, an outage, S-turns); tables and timeline entries follow
C172X_AIR_START = '''\
name = "{name}"
description = "test: {description}"
aircraft = "c172x"
duration_s = {duration}

[initial]
lat_deg = 43.5
lon_deg = 1.5
alt_m = 800.0
on_ground = false
airspeed_kt = 100
heading_deg = 0

[nav]
initial_bias_sigma_ug = 100

[[timeline]]
t_s = 0
altitude_m = 800
[[timeline]]
t_s = 0
throttle = 0.8
'''

BATCH = 10                          # IMU samples per bus sample (the bench's default)


class Fly:
    """`gfbench fly` as a child process; its stderr collected as it comes."""

    def __init__(self, profile, out, *args, seed=1):
        self.popen = subprocess.Popen(
            [sys.executable, '-m', 'gfbench', 'fly', profile.path, '--seed', str(seed),
             '--out', str(out), *args], cwd=out.parent, env=checkout_env(), stdout=subprocess.PIPE,
            stderr=subprocess.PIPE, text=True)
        self.lines, self.pids, self._stdout = [], {}, []
        self._readers = [threading.Thread(target=self._read_stderr, daemon=True),
                         threading.Thread(target=lambda: self._stdout.append(
                             self.popen.stdout.read()), daemon=True)]
        for r in self._readers:
            r.start()

    def _read_stderr(self):
        for line in self.popen.stderr:
            self.lines.append(line)
            m = re.match(r'(\w+) started \(pid (\d+)\)', line)
            if m:
                self.pids[m.group(1)] = int(m.group(2))

    def wait(self, timeout):
        self.popen.wait(timeout)
        for r in self._readers:
            r.join(5)
        return self.popen.returncode, ''.join(self._stdout), ''.join(self.lines)


def wait_until(condition, timeout, what):
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise TimeoutError(what)
        time.sleep(0.01)


def nice_of(pid):
    """The nice value of a running process (field 19 of /proc/PID/stat)."""
    with open(f'/proc/{pid}/stat') as f:
        return int(f.read().rsplit(')', 1)[1].split()[16])


def air_start(tmp_path, name, commands, aircraft='c172x', duration=30, alt=1000.0, kt=100,
              arm=(0.0, 0.0, 0.0)):
    path = tmp_path / f'{name}.toml'
    timeline = ''.join(f'[[timeline]]\nt_s = {t}\n{key} = {value}\n' for t, key, value in commands)
    path.write_text(AIR_START.format(name=name, aircraft=aircraft, duration=duration, alt=alt,
                                     kt=kt, arm=list(arm)) + timeline)
    return load_profile(str(path))


def frame_with_id(msg_id, payload=b'\x01' * 8, seq=0):
    """A well-formed MAVLink 2 frame of any message id (CRC with a made-up CRC_EXTRA)."""
    from pymavlink.generator.mavcrc import x25crc
    header = bytes([0xFD, len(payload), 0, 0, seq, 1, 1, msg_id & 0xFF, (msg_id >> 8) & 0xFF,
                    msg_id >> 16])
    crc = x25crc(header[1:] + payload + bytes([42])).crc
    return header + payload + crc.to_bytes(2, 'little')


def assert_same_fixes(got, expected):
    """Bit for bit, except that HIL_GPS's integers carry no sign of zero: a velocity the
    receiver rounded to -0.0 comes back +0.0 (the same number, the same fix)."""
    assert np.array_equal(got, expected)
    positive_zero = got.copy()
    for name in expected.dtype.names:
        positive_zero[name] = expected[name] + 0.0
    assert got.tobytes() == positive_zero.tobytes()


def bundled_copy(tmp_path, name, old, new, duration_s=None):
    """Bundled profile `name` written to tmp_path with `old` (which must be in it) replaced by
    `new`; cut to duration_s if given, the timeline entries after it dropped."""
    text = (PROFILE_DIR / f'{name}.toml').read_text()
    assert old in text, (name, old)
    text = text.replace(old, new, 1)
    if duration_s is not None:
        text = re.sub(r'(?m)^duration_s = .*$', f'duration_s = {duration_s}', text, count=1)
        head, *entries = text.split('[[timeline]]')
        kept = [e for e in entries
                if float(re.search(r't_s = ([0-9.]+)', e).group(1)) <= duration_s]
        text = '[[timeline]]'.join([head, *kept])
    path = tmp_path / f'{name}.toml'
    path.write_text(text)
    return path


def nav_payloads(run):
    """(stream, payload) the nav receives, in the bench's publication order, the start
    document first; and the bench's end document. The nav subscribes to imu and gps only
    (NavNode): the truth streams are not its."""
    samples = [s for s in bench_payloads(run, every=10, batch=BATCH) if s.stream in ('imu', 'gps')]
    start = rundocs.start_document('t', run, 'fixed-wing', 10, 2000, ('nav',))
    end = rundocs.end_document('bench', 't', 0.0, published(samples, ('imu', 'gps')))
    return ([('control', rundocs.encode(start))] + [(s.stream, s.payload) for s in samples],
            ('control', rundocs.encode(end)))


def feed(payloads, end, stall_after=None, end_at=None):
    """Run a NavFeed over payloads, the bench's end document after them (or before
    payloads[end_at]); (states, innovations, end document)."""
    out = {}
    f = NavFeed(lambda name, records: out.setdefault(name, []).append(records),
                lambda n, t: None, lambda text: None)
    for i, (name, payload) in enumerate(payloads):
        if i == end_at:
            f.handle(*end)
        f.handle(name, payload)
        if stall_after is not None and i == stall_after:
            f.give_up()             # what NavNode does when nothing arrives for STALL_S
    if end_at is None:
        f.handle(*end)
    doc = f.finish()
    states = nav_from(np.concatenate(out['nav/state']), np.concatenate(out['nav/sigma']))
    return states, innovations_from(np.concatenate(out['nav/innovation'])), doc


def symmetric(S):
    return np.triu(S) + np.transpose(np.triu(S, 1), (0, 2, 1))


def assert_same_as_offline(states, innovations, res):
    # bit for bit: the same sequence of inputs makes the same doubles
    assert states.tobytes() == res.states.tobytes()
    assert innovations['nu'].tobytes() == res.innovations['nu'].tobytes()
    assert innovations['nis'].tobytes() == res.innovations['nis'].tobytes()
    assert innovations['S'].tobytes() == symmetric(res.innovations['S']).tobytes()


def free_inertial_over_a_turn(truth, A, rate_hz, strapdown):
    """Position (NED, m), velocity (m/s) and attitude (rad) errors of a strapdown INS
    (strapdown(NavState) -> an INS with run(A, dt)) started from the truth at the start of
    the flight's 60 s window of largest heading change and fed the IMU outputs A for it."""
    heading = np.unwrap(euler_from_quat(truth['q_nb'])[2])
    w = int(60 * rate_hz)
    k0 = int(np.argmax(np.abs(heading[w:] - heading[:-w])))
    assert abs(heading[k0 + w] - heading[k0]) > np.radians(60)     # it is a real turn
    r = truth[k0]
    ins = strapdown(NavState(r['t_s'], r['lat_rad'], r['lon_rad'], r['h_m'], r['v_n'],
                             r['q_nb'], r['omega_ib_b'], np.zeros(A.shape[1])))
    for k in range(k0 + 1, k0 + w + 1, 10):
        ins.run(A[k:k + 10], 1 / rate_hz)
    t = truth[k0 + w]
    e = earth.position_error_ned(ins.lat, ins.lon, ins.h, t['lat_rad'], t['lon_rad'], t['h_m'])
    att = attitude_error(mat_from_quat(ins.q_nb), mat_from_quat(t['q_nb']))
    return e, ins.v_n - t['v_n'], att


def unannounced(path):
    """The topics of the log at path that a live server does not announce before it
    listens (gfbench.procs.live.run_channels), or announces under another schema."""
    announced = {topic: json.dumps(schema).encode() for topic, schema in run_channels()}
    with open(path, 'rb') as f:
        summary = make_reader(f).get_summary()
    return {c.topic for c in summary.channels.values()
            if announced.get(c.topic) != summary.schemas[c.schema_id].data}
