"""--realtime: the bench keeps to the wall clock, the nav reports latency and deadlines."""
import os
import re
import subprocess
import sys
import time

import pytest

from gfbench.bus.session import RunKeys
from gfbench.log.runlog import read_run
from gfbench.procs import realtime
from gfbench.procs.realtime import FIFO_PRIORITY, IDLE_SLACK_S, LEAD_S, Deadlines, Pacer
from helpers import Fly, checkout_env, client, nice_of, offline, wait_until, write_profile

# 20 s of the c310-racetrack air start (its first turn starts at 60 s: straight and level)
PROFILE_20S = '''\
name = "rt-c310-20s"
description = "test: 20 s of the c310 racetrack's air start"
aircraft = "c310"
duration_s = 20

[initial]
lat_deg = 44.0
lon_deg = 5.0
alt_m = 1500.0
on_ground = false
airspeed_kt = 120
heading_deg = 0

[imu]
lever_arm_m = [0.5, 0.0, 0.1]

[nav]
initial_bias_sigma_ug = 1000

[[timeline]]
t_s = 0
heading_deg = 0
[[timeline]]
t_s = 0
altitude_m = 1500
[[timeline]]
t_s = 0
airspeed_kt = 125
'''


def test_deadlines_count_latency_and_late_processing():
    now = [0.0]
    d = Deadlines({'epoch_unix_s': 100.0, 't0_s': 0.0}, period_s=0.01, clock=lambda: now[0])
    now[0] = 100.002
    d.received(0)
    now[0] = 100.005            # processed 5 ms after its due time: inside one period
    d.processed(0, 0.0)
    now[0] = 100.013
    d.received(1)
    now[0] = 100.030            # 20 ms after its due time 100.01: a missed deadline
    d.processed(1, 0.01)
    s = d.summary()
    # latency is arrival minus due time (2 ms and 3 ms), not processing time
    assert s['latency_ms']['max'] == pytest.approx(3.0)
    assert s['latency_ms']['mean'] == pytest.approx(2.5)
    assert (s['samples'], s['missed_deadlines']) == (2, 1)


def test_pacer_does_other_work_only_in_a_gap_with_room_for_it():
    now, slept, pieces = [10.0], [], []

    def sleep(s):
        slept.append(s)
        now[0] += s

    def piece(cost_s):          # one piece of the bench's flight, taking cost_s
        def fly():
            pieces.append(now[0])
            now[0] += cost_s
        return fly
    pacer = Pacer(0.0, lead_s=1.0, clock=lambda: now[0], sleep=sleep)    # t = 0 due at 11
    pacer.wait(0.0, idle=piece(0.003))
    # 1 s of room: the piece first, then asleep until the due time, not later
    assert pieces == [10.0] and now[0] == pytest.approx(11.0)
    now[0] = 11.01 - IDLE_SLACK_S / 2       # t = 0.01 due in less than IDLE_SLACK_S
    pacer.wait(0.01, idle=piece(0.003))
    assert len(pieces) == 1 and now[0] == pytest.approx(11.01)
    now[0] = 11.03                          # t = 0.02 overdue: sent at once, no piece
    n_slept = len(slept)
    pacer.wait(0.02, idle=piece(0.003))
    assert len(pieces) == 1 and len(slept) == n_slept
    # t = 0.04 due 10 ms from now: a piece that overruns the gap, then no sleep after it
    pacer.wait(0.04, idle=piece(0.02))
    assert len(pieces) == 2 and len(slept) == n_slept and now[0] == pytest.approx(11.05)


def test_prioritise_says_what_the_threads_run_under(monkeypatch):
    calls = []

    def granted(tid, policy, param):
        calls.append((tid, policy, param.sched_priority))
        if tid == 2:
            raise ProcessLookupError        # a thread that ended since it was listed
    monkeypatch.setattr(realtime.os, 'sched_setscheduler', granted)
    assert realtime.prioritise({3, 1, 2}) == f"SCHED_FIFO {FIFO_PRIORITY}"
    assert calls == [(t, realtime.os.SCHED_FIFO, FIFO_PRIORITY) for t in (1, 2, 3)]

    def refused(tid, policy, param):
        raise PermissionError(1, 'Operation not permitted')
    monkeypatch.setattr(realtime.os, 'sched_setscheduler', refused)
    # refused, the run stays on normal scheduling and says how to get SCHED_FIFO
    said = realtime.prioritise({1})
    assert said.startswith('normal scheduling') and 'CAP_SYS_NICE' in said, said


ON_THE_CLOCK = '''
import gc, os, threading
from gfbench.procs import realtime
worker = threading.Event()
threading.Thread(target=worker.wait).start()
said = realtime.on_the_clock()
during = sorted({os.sched_getscheduler(tid) for tid in realtime.thread_ids()})
print(said, gc.get_freeze_count() > 0, during, sep=' | ', end=' | ')
realtime.off_the_clock()
print(sorted({os.sched_getscheduler(tid) for tid in realtime.thread_ids()}))
worker.set()
'''


def test_on_the_clock_freezes_the_collector_and_schedules_every_thread():
    # in a child of its own: this process keeps its collector and its scheduling
    out = subprocess.run([sys.executable, '-c', ON_THE_CLOCK], capture_output=True, text=True,
                         env=checkout_env(), timeout=60)
    assert out.returncode == 0, out.stderr
    said, frozen, during, after = out.stdout.strip().split(' | ')
    assert frozen == 'True'         # what the process held is out of the collector's reach
    # both of its threads under what it says (SCHED_FIFO where permitted, else normal), and
    # back under normal scheduling after
    fifo = said == f"SCHED_FIFO {FIFO_PRIORITY}"
    assert fifo or said.startswith('normal scheduling'), said
    assert during == str([os.SCHED_FIFO if fifo else os.SCHED_OTHER])
    assert after == str([os.SCHED_OTHER])


def test_realtime_fly_keeps_to_the_wall_clock(router, tmp_path):
    profile = write_profile(tmp_path, PROFILE_20S)
    run_id = 'rt-test'
    arrivals = []
    with client(router) as session:
        # the test's own clock on the IMU stream: independent of the bench's pacing code
        sub = session.declare_subscriber(  # noqa: F841 (kept alive to the end)
            RunKeys(run_id).stream('imu'), lambda s: arrivals.append(time.monotonic()))
        fixes = []
        gps_sub = session.declare_subscriber(  # noqa: F841
            RunKeys(run_id).stream('gps'), lambda s: fixes.append(time.monotonic()))
        fly = Fly(profile, tmp_path / 'rt.mcap', '--realtime', '--verbose', '--connect', router,
                  '--run-id', run_id)
        wait_until(lambda: len(arrivals) > 100 and len(fly.pids) == 3, 60, 'no IMU samples')
        # the nav's latency counts: no process yields to another, unlike in lockstep
        nices = {role: nice_of(pid) for role, pid in fly.pids.items()}
        policies = {role: os.sched_getscheduler(pid) for role, pid in fly.pids.items()}
        code, out, err = fly.wait(120)
    assert code == 0, err
    assert set(nices.values()) == {os.nice(0)}       # fly's, inherited from this process
    # the whole flight made before the first sample was due: no piece of it mid-run
    assert 'real time: 2001 IMU samples made before the first is due' in err, err
    # the bench and the nav (the latency path) under what the nav says it had, SCHED_FIFO
    # where permitted; the recorder under normal scheduling whatever the permissions
    m = re.search(r'\(nav under (.+)\)$', out, re.M)
    assert m, out
    fifo = os.SCHED_FIFO if m.group(1) == f"SCHED_FIFO {FIFO_PRIORITY}" else os.SCHED_OTHER
    assert policies == {'nav': fifo, 'bench': fifo, 'record': os.SCHED_OTHER}, m.group(1)
    # the nav's output does not depend on the pacing: the same doubles as lockstep's (the
    # offline pipeline's, which lockstep runs equal: test_fly)
    assert read_run(tmp_path / 'rt.mcap').states.tobytes() == \
        offline(profile, 1)[1].states.tobytes()
    # 20 s at 100 Hz: 2001 samples, 20.00 s of sim time from the first to the last
    assert len(arrivals) == 2001
    span = arrivals[-1] - arrivals[0]
    assert span == pytest.approx(20.0, rel=0.05), span
    # the 1 Hz fixes are paced too, one bus sample each, as a receiver delivers them
    assert len(fixes) == 21
    assert fixes[-1] - fixes[0] == pytest.approx(20.0, rel=0.05)
    # fly's summary states the nav's latency figures and its missed deadlines
    m = re.search(r'^real time: latency ms mean ([\d.-]+), p50 ([\d.-]+), p99 ([\d.-]+), '
                  r'max ([\d.-]+); (\d+) of 2001 samples missed', out, re.M)
    assert m, out
    # counted from each sample's due time on the Unix clock: not negative (the bench never
    # sends a sample early), and the median below the start document's lead (LEAD_S), by
    # which a due time left without it, or on another clock, is off at least. Not how fast
    # the nav is: unloaded its mean is well inside one 10 ms IMU period, beside two CPU-bound
    # processes 20-75 ms (p50 2-11 ms, p99 up to 1.4 s), which is no fault of the code
    assert 0.0 <= float(m.group(2)) < 1e3 * LEAD_S, m.group(0)
