"""`gfbench fly` end to end: real processes, a real router, the MCAP they leave."""
import json
import os
import re
import resource
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from bench.profile import DEFAULT_PROFILE, load_profile
from gfbench.bus.flow import parse_ack
from gfbench.bus.session import BusError, RunKeys, free_local_endpoint
from gfbench.eval.score import score
from gfbench.log.runlog import LogError, read_run
from gfbench.mavlink.wire import Encoder, imu_records
from gfbench.offline.pipeline import nav_config, navigate
from gfbench.procs.benchproc import FLY_AHEAD_SAMPLES
from gfbench.procs.fly import CONSUMER_NICE, FlyOptions, fly
from gfbench.procs.launch import Forker
from helpers import (
    Fly,
    air_start,
    checkout_env,
    client,
    frame_with_id,
    nice_of,
    offline,
    unannounced,
    wait_until,
)

RNG = np.random.default_rng(99)


def watch_acks(session, run_id, role):
    """A list that fills with the IMU counts role acks (its progress)."""
    seen = []
    sub = session.declare_subscriber(RunKeys(run_id).ack(role),
                                     lambda s: seen.append(parse_ack(s.payload.to_bytes())['imu']))
    return seen, sub


def dead(pid):
    try:
        with open(f'/proc/{pid}/stat') as f:
            return f.read().rsplit(')', 1)[1].split()[0] in ('Z', 'X')
    except FileNotFoundError:
        return True


def test_fly_twice_is_identical_and_equal_to_offline(short_profile, tmp_path):
    logs, docs = [], []
    for i in (1, 2):
        code, stdout, stderr = Fly(short_profile, tmp_path / f'run{i}.mcap', '--json').wait(180)
        assert code == 0, stderr
        docs.append(json.loads(stdout))
        logs.append(read_run(tmp_path / f'run{i}.mcap'))
    run, res = offline(short_profile, 1)
    for log in logs:
        # the nav's output does not depend on timing: the same (profile, seed) gives the
        # same doubles, and the same as the offline pipeline
        assert log.states.tobytes() == res.states.tobytes()
        assert log.covariances.tobytes() == res.covariances.tobytes()
        assert log.innovations['nu'].tobytes() == res.innovations['nu'].tobytes()
        assert log.innovations['nis'].tobytes() == res.innovations['nis'].tobytes()
        assert log.nav_summary['fixes'] == res.summary['fixes']
    assert logs[0].states.tobytes() == logs[1].states.tobytes()
    log, doc = logs[0], docs[0]
    # what was published is in the MCAP: 100 Hz IMU over 90 s (+ the t = 0 sample), GPS at
    # 1 Hz (the last fix falls after the last sample), truth at 10 Hz, nav at 10 Hz
    s = log.messages['streams']
    assert log.imu_count == s['imu']['published'] == 9001
    assert len(log.gps) == s['gps']['published'] == 90
    assert len(log.truth) == s['truth']['published'] == 901
    assert len(log.states) == s['nav/state']['published'] == len(res.states)
    assert s['nav/covariance']['published'] == s['nav/covariance']['received'] == len(res.states)
    assert len(log.innovations) == s['nav/innovation']['published'] == len(res.innovations)
    assert log.messages['lost'] == 0 and log.messages['malformed'] == 0
    assert not log.truncated and log.problems == ()
    # --json prints the score document (gfbench.score) of that MCAP
    assert doc['path'] == str(tmp_path / 'run1.mcap') and doc['messages']['lost'] == 0


def test_both_inses_fly_one_run_each_as_offline_and_score_side_by_side(short_profile, tmp_path):
    out = tmp_path / 'both.mcap'
    code, stdout, stderr = Fly(short_profile, out, '--ins', 'gf,gyro', '--gyro-grade',
                               'tactical', '--json').wait(240)
    assert code == 0, stderr
    log = read_run(out)
    assert log.ins == ('gf', 'gyro') and not log.problems
    assert unannounced(out) == set()        # a live viewer is told of each channel at once
    cfg = nav_config(short_profile)
    run, res = offline(short_profile, 1)
    # the GF-INS is the same bits as in a run without the gyro INS (the reference IMU draws
    # on a seed stream of its own), and the gyro INS the same as offline: one flight, one GPS
    assert log.states.tobytes() == res.states.tobytes()
    gyro = navigate(run, cfg, 'gyro', 'tactical')
    assert log.for_ins('gyro').states.tobytes() == gyro.states.tobytes()
    assert log.for_ins('gyro').covariances.tobytes() == gyro.covariances.tobytes()
    assert log.for_ins('gyro').innovations['nis'].tobytes() == gyro.innovations['nis'].tobytes()
    s = log.messages['streams']
    assert s['gyro/imu']['published'] == s['imu']['published'] == 9001
    assert s['gyro/nav/state']['received'] == len(gyro.states) and log.messages['lost'] == 0
    # fly --json prints score --json's document: the first INS's, with every INS's by_ins
    doc = json.loads(stdout)
    assert doc == json.loads(json.dumps(score(log)))
    assert doc['ins'] == 'gf' and set(doc['by_ins']) == {'gf', 'gyro'}
    assert doc['by_ins']['gyro']['gyro_grade'] == 'tactical'
    # a tactical gyro holds the attitude far better than the paper-grade GF array's
    # integrated angular acceleration (README's table): 0.1 deg against ~2 deg tilt
    assert doc['by_ins']['gyro']['rms']['roll_deg'] < 0.5 * doc['rms']['roll_deg']
    with pytest.raises(LogError, match=r'no bogus INS in this log; it has gf, gyro'):
        score(log, ins='bogus')


@pytest.mark.parametrize('option, value, valid', [
    ('--ins', 'gf,foo', 'gf, gyro'), ('--ins', 'gf,gf', 'gf, gyro'),
    ('--gyro-grade', 'navigation', 'consumer')])
def test_a_bad_ins_or_gyro_grade_is_refused_at_parse_time(option, value, valid, tmp_path):
    code, _, stderr = Fly(load_profile(DEFAULT_PROFILE), tmp_path / 'x.mcap', option,
                          value).wait(60)
    assert code == 2 and valid in stderr and value in stderr, stderr
    assert not (tmp_path / 'x.mcap').exists()


def malformed_samples(n_each):
    """n_each of each kind: random bytes, bad CRC, unknown message id, truncated."""
    good = Encoder('imu').frames(imu_records(5, [0.05], np.ones((1, 6)), [0]))
    out = []
    for _ in range(n_each):
        bad = bytearray(good)
        bad[30] ^= 0xFF
        out += [b'\x00' + RNG.bytes(40), bytes(bad), frame_with_id(77777), good[:-7]]
    return out


def test_a_window_below_the_ack_interval_does_not_stall(short_profile, tmp_path):
    # the consumers ack every 250 samples unless the window asks for more often: with a
    # 100-sample window the bench would otherwise wait forever for its first credit
    code, _, stderr = Fly(short_profile, tmp_path / 'w.mcap', '--window', '100').wait(120)
    assert code == 0, stderr
    log = read_run(tmp_path / 'w.mcap')
    # the whole run, nothing lost: 90 s at 100 Hz
    assert log.imu_count == 9001 and log.messages['lost'] == 0


def test_a_flight_that_fails_mid_run_names_the_bench_and_keeps_the_log(tmp_path):
    # the flight streams: a stall is found while the run is already on the bus (the c310,
    # power off and told to climb, stalls some seconds later; tests/bench/test_truth.py). Late
    # enough in the flight: the bench flies up to FLY_AHEAD_SAMPLES ahead of the bus.
    t_stall = FLY_AHEAD_SAMPLES / 100 + 60
    profile = air_start(tmp_path, 'stall', [(0, 'heading_deg', 0), (0, 'altitude_m', 1500),
                                            (t_stall, 'throttle', 0),
                                            (t_stall, 'altitude_m', 2500)], aircraft='c310',
                        alt=1500.0, kt=120, duration=t_stall + 120)
    code, _, stderr = Fly(profile, tmp_path / 's.mcap').wait(120)
    # the run fails naming the bench and JSBSim's reason, not a consumer that lost it
    assert code == 1 and re.search(r'bench process \(pid \d+\) exited with status 1: .*stall',
                                   stderr), stderr
    # what was published before the stall is in the kept log, with the bench's error
    # document; read raw, not as a RunLog: the nav may have had no state out yet
    with open(tmp_path / 's.mcap', 'rb') as f:
        messages = [(channel.topic, message.data)
                    for _, channel, message in make_reader(f).iter_messages()]
    assert sum(topic == 'imu' for topic, _ in messages) > 0
    docs = [json.loads(data) for topic, data in messages if topic == 'control']
    assert any(d['type'] == 'error' and d['role'] == 'bench' and 'stall' in d['message']
               for d in docs), docs


def test_fly_refuses_an_out_it_would_write_over_or_could_not_create_before_it_starts(tmp_path):
    kept = tmp_path / 'kept.mcap'
    kept.write_bytes(b'a finished run')
    with pytest.raises(LogError, match='kept.mcap: a file is there already'):
        fly(FlyOptions(out=kept))
    assert kept.read_bytes() == b'a finished run'
    # nor one it could not create: found now, not by the recorder once the run is flying
    with pytest.raises(LogError, match=r'kept.mcap is a file, not a directory'):
        fly(FlyOptions(out=kept / 'x.mcap'))
    with pytest.raises(LogError, match=r'x.mcap: cannot create a file in /proc'):
        fly(FlyOptions(out=Path('/proc/x.mcap')))


def test_garbage_on_the_bus_is_counted_and_skipped(router, short_profile, tmp_path):
    run_id, n_each = 'garbage-test', 5
    keys = RunKeys(run_id)
    with client(router) as session:
        acks, sub = watch_acks(session, run_id, 'nav')
        fly = Fly(short_profile, tmp_path / 'g.mcap', '--connect', router, '--run-id', run_id,
                  '--verbose')
        wait_until(lambda: acks and acks[-1] >= 1000, 60, 'the nav did not start')
        for key in (keys.stream('imu'), keys.stream('gps')):
            for payload in malformed_samples(n_each):
                session.put(key, payload)
        code, _, stderr = fly.wait(120)
        sub.undeclare()
    # the run goes on and completes
    assert code == 0, stderr
    log = read_run(tmp_path / 'g.mcap')
    # every malformed sample is counted, by kind, and nothing else is lost
    assert log.messages['malformed'] == 2 * 4 * n_each
    assert log.messages['malformed_by_kind'] == {'garbage': 10, 'bad_crc': 10,
                                                 'unknown_id': 10, 'truncated': 10}
    assert log.messages['lost'] == 0
    # the nav skipped them too, said so, and its output is untouched by them
    nav = log.messages['nav']
    assert nav['malformed_total'] == 40 and nav['streams']['imu']['lost'] == 0
    # (each stream's first few are logged, whichever stream's garbage the nav took first)
    assert 'nav: skipped a malformed sample on imu' in stderr
    assert 'nav: skipped a malformed sample on gps' in stderr
    assert log.states.tobytes() == offline(short_profile, 1)[1].states.tobytes()


@pytest.mark.parametrize('sig, why', [
    (signal.SIGKILL, r'was killed by SIGKILL'),
    # (its exit status 130 came with the nav's last line, the run it had started on)
    (signal.SIGINT, r'was interrupted \(SIGINT; exit status 130\)')])
def test_killing_the_nav_ends_the_run_naming_it(router, short_profile, tmp_path, sig, why):
    run_id = f'kill-nav-test-{sig.name.lower()}'
    with client(router) as session:
        acks, sub = watch_acks(session, run_id, 'nav')
        fly = Fly(short_profile, tmp_path / 'k.mcap', '--connect', router, '--run-id', run_id)
        wait_until(lambda: acks and acks[-1] >= 2000, 60, 'the nav did not get going')
        # in lockstep the consumers yield the CPU to the bench (fly.CONSUMER_NICE)
        nices = {role: nice_of(pid) for role, pid in fly.pids.items()}
        os.kill(fly.pids['nav'], sig)
        t_kill = time.monotonic()
        code, _, stderr = fly.wait(30)
        elapsed = time.monotonic() - t_kill
        sub.undeclare()
    # fly notices at once (it polls its children) and stops the others in order
    assert code != 0 and elapsed < 5.0, (code, elapsed)
    assert re.search(r'nav process \(pid \d+\) ' + why, stderr), stderr
    base = os.nice(0)               # fly's, inherited from this process
    slower = min(base + CONSUMER_NICE, 19)
    assert nices == {'nav': slower, 'record': slower, 'bench': base}
    assert 'partial MCAP kept' in stderr
    # the recorder finished the file on SIGTERM: readable, with the run's first part
    log = read_run(tmp_path / 'k.mcap')
    assert not log.truncated
    assert 0 < len(log.states) < len(offline(short_profile, 1)[1].states)
    assert any('nav' in p for p in log.problems)
    assert all(dead(pid) for pid in fly.pids.values())


def test_a_second_nav_started_on_a_run_is_refused_and_the_run_goes_on(router, long_profile,
                                                                      tmp_path):
    """A nav started with the run id of a run in flight (a typo, a board's bridge left
    running) would put a second solution into its log: it is refused, names the nav that
    holds the role, publishes nothing on the run, and the run completes as if alone."""
    run_id = 'second-nav-test'
    with client(router) as session:
        acks, sub = watch_acks(session, run_id, 'nav')
        fly = Fly(long_profile, tmp_path / 'n.mcap', '--connect', router, '--run-id', run_id)
        # in flight for ~9 s more: the intruder starts (~0.5 s) while the nav holds the role
        wait_until(lambda: acks and acks[-1] >= 1000, 60, 'the nav did not get going')
        intruder = subprocess.run([sys.executable, '-m', 'gfbench', 'nav', '--connect',
                                   router, '--run-id', run_id], env=checkout_env(),
                                  capture_output=True,
                                  text=True, timeout=60)
        code, _, stderr = fly.wait(120)
        sub.undeclare()
    assert intruder.returncode == 1
    assert re.search(r'run second-nav-test already has a nav process \(zenoh id \w+\)',
                     intruder.stderr), intruder.stderr
    assert code == 0, stderr
    log = read_run(tmp_path / 'n.mcap')
    assert not log.problems             # no error document of the intruder's on the run
    # one solution, whole: a second nav's states would be duplicates (reordered) or extra
    state = log.messages['streams']['nav/state']
    assert state['received'] == state['published'] and state['reordered'] == 0
    assert log.states['t_s'][-1] > 899.0 and len(log.states) == state['received']


def test_a_router_that_dies_mid_run_is_named_and_the_log_is_kept(long_profile, tmp_path):
    """With --connect the router is a process of its own (another host, say). If it dies,
    every process finds all its peers gone at once; they tell that from a peer leaving
    (none of them reaches anyone any more), fly names the router, and the recorder
    finishes the file and says in it why it ended."""
    endpoint, run_id = free_local_endpoint(), 'router-dies-test'
    router = subprocess.Popen([sys.executable, '-m', 'gfbench', 'router', '--listen',
                               endpoint], env=checkout_env(), stderr=subprocess.DEVNULL)
    try:
        session = wait_for_router(endpoint)
        acks, sub = watch_acks(session, run_id, 'nav')
        fly = Fly(long_profile, tmp_path / 'r.mcap', '--connect', endpoint, '--run-id', run_id)
        wait_until(lambda: acks and acks[-1] >= 1000, 60, 'the nav did not get going')
        router.kill()
        t_kill = time.monotonic()
        code, _, stderr = fly.wait(30)
        elapsed = time.monotonic() - t_kill
        sub.undeclare()
        session.close()
    finally:
        router.kill()
        router.wait()
    # a dead TCP peer is seen at once (the kernel resets the connection)
    assert code != 0 and elapsed < 5.0, (code, elapsed)
    lost = f'lost the zenoh bus: no router or peer reachable any more ({endpoint})'
    assert stderr.count(lost) >= 2, stderr    # fly's verdict, and the processes' own
    assert 'partial MCAP kept' in stderr
    log = read_run(tmp_path / 'r.mcap')
    # finished, and cut short: the whole 900 s would hold 9000 nav states (10 Hz)
    assert not log.truncated and 0 < len(log.states) < 900 * 10
    assert 'the recorder lost the zenoh bus (no router or peer reachable)' in log.problems
    assert all(dead(pid) for pid in fly.pids.values())


def wait_for_router(endpoint, timeout=30):
    """A client session on a router that is starting up."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            return client(endpoint)
        except BusError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.1)


@pytest.mark.parametrize('sig', [signal.SIGKILL, signal.SIGTERM])
def test_a_recorder_ended_mid_run_ends_the_run_and_leaves_a_readable_log(router, long_profile,
                                                                         tmp_path, sig):
    run_id = f'end-record-test-{sig.name.lower()}'
    with client(router) as session:
        acks, sub = watch_acks(session, run_id, 'record')
        fly = Fly(long_profile, tmp_path / 'r.mcap', '--connect', router, '--run-id', run_id)
        wait_until(lambda: acks and acks[-1] >= 2000, 60, 'the recorder did not get going')
        t_first = time.monotonic()
        # past the recorder's 1 s chunk flush, well before the end of the run
        wait_until(lambda: time.monotonic() - t_first > 1.5 and acks[-1] >= 6000, 60,
                   'the run was too slow')
        os.kill(fly.pids['record'], sig)
        t_end = time.monotonic()
        code, _, stderr = fly.wait(30)
        elapsed = time.monotonic() - t_end
        sub.undeclare()
    log = read_run(tmp_path / 'r.mcap')
    assert log.imu_count > 1000 and len(log.truth) > 10
    if sig == signal.SIGKILL:
        assert code != 0 and re.search(r'record process \(pid \d+\) was killed by SIGKILL',
                                       stderr)
        # no footer, no summary: read up to the last whole chunk
        assert log.truncated
        return
    # a recorder asked to stop finishes its file and leaves; the bench, which can no longer
    # log what it flies, ends the run naming it: within its 1 s grace for a last ack, the
    # nav's notice of the bench leaving, and fly's stopping of the rest (seconds, not the
    # rest of a 10 min flight; it used to hang there for ever)
    assert code != 0 and 'the record process left the run' in stderr, stderr
    assert elapsed < 10
    assert not log.truncated
    assert "the recorder was stopped before the run was over" in log.problems


def test_ctrl_c_twice_still_says_why_and_where_the_log_is(long_profile, tmp_path):
    fly = Fly(long_profile, tmp_path / 'i.mcap')
    wait_until(lambda: any(re.match(r'progress: [1-9]\d%', ln) for ln in fly.lines), 60,
               'the run did not get going')
    # an impatient user: the second one came while fly was stopping its children, which it
    # cut short, and fly exited 130 saying nothing (5 in 5 at gaps of 50 ms or less)
    fly.popen.send_signal(signal.SIGINT)
    time.sleep(0.02)
    fly.popen.send_signal(signal.SIGINT)
    code, _, stderr = fly.wait(30)
    assert code == 130 and 'failed: interrupted' in stderr, stderr
    assert f"partial MCAP kept: {tmp_path / 'i.mcap'}" in stderr
    wait_until(lambda: all(dead(pid) for pid in fly.pids.values()), 10,
               f'children still running: {fly.pids}')
    assert read_run(tmp_path / 'i.mcap').imu_count > 0


def test_no_process_outlives_fly(long_profile, tmp_path):
    fly = Fly(long_profile, tmp_path / 'o.mcap')
    wait_until(lambda: any(re.match(r'progress: [2-9]\d%', ln) for ln in fly.lines), 60,
               'the run did not get going')
    fly.popen.kill()                    # no chance to clean up: the lifelines must do it
    fly.wait(10)
    # each child's stdin was a pipe from fly: at its end of file, the child ends
    wait_until(lambda: all(dead(pid) for pid in fly.pids.values()), 10,
               f'children still running: {fly.pids}')
    # the recorder's lifeline gave it a SIGTERM: it finished its file
    log = read_run(tmp_path / 'o.mcap')
    assert not log.truncated and log.imu_count > 0


def test_fly_runs_with_its_standard_streams_closed(short_profile, tmp_path):
    # as a daemon or a cron job may start it: the pipes fly makes for its children then
    # get the numbers 0-2 themselves, and the children must still get them as their own
    out = tmp_path / 'closed.mcap'
    command = (f"exec {sys.executable} -m gfbench fly {short_profile.path} --out {out} "
               "0<&- 1>&- 2>&-")
    code = subprocess.run(['sh', '-c', command], env=checkout_env(),
                          timeout=180).returncode
    assert code == 0
    log = read_run(out)
    assert not log.truncated and log.messages['lost'] == 0
    assert log.states.tobytes() == offline(short_profile, 1)[1].states.tobytes()


@pytest.mark.slow
def test_fly_the_default_profile(tmp_path):
    profile = load_profile(DEFAULT_PROFILE)
    code, stdout, stderr = Fly(profile, tmp_path / 'default.mcap', '--json').wait(900)
    assert code == 0, stderr
    log = read_run(tmp_path / 'default.mcap')
    run, res = offline(profile, 1)
    assert log.states.tobytes() == res.states.tobytes()
    s = log.messages['streams']
    # 100 Hz IMU, 1 Hz GPS, 10 Hz truth and nav over the whole profile, as published
    assert log.imu_count == s['imu']['published'] == len(run.imu)
    # every fix available by the last sample (1 Hz over 840 s, t = 0 .. 840)
    assert len(log.gps) == s['gps']['published'] == \
        np.sum(run.gps['t_avail_s'] <= run.truth['t_s'][-1] + 1e-9) == 841
    assert len(log.truth) == s['truth']['published'] == len(run.imu[::10])
    assert len(log.states) == s['nav/state']['published'] == len(res.states)
    assert len(log.innovations) == s['nav/innovation']['published'] == len(res.innovations)
    assert log.messages['lost'] == 0 and log.messages['malformed'] == 0


def test_spawned_children_fly_the_same_run_and_their_cpu_is_reported(short_profile, tmp_path,
                                                                     monkeypatch):
    # the launcher fly falls back to when its process has threads (gfbench.launch; the
    # forked children's run is the rest of this file's, through the CLI)
    monkeypatch.setattr(Forker, 'usable', staticmethod(lambda: False))

    def children_cpu_s():
        r = resource.getrusage(resource.RUSAGE_CHILDREN)
        return r.ru_utime + r.ru_stime
    before = children_cpu_s()
    result = fly(FlyOptions(short_profile.path, out=tmp_path / 'c.mcap', progress=False),
                 err=open(os.devnull, 'w'))
    assert result.ok, result.failure
    assert not result.forked
    # the same doubles as the offline pipeline, whichever way the processes were started
    assert result.runlog.states.tobytes() == offline(short_profile, 1)[1].states.tobytes()
    # every role's figure, and nothing else's: the kernel's own account of the children
    # this process reaped is their sum (to its microsecond resolution)
    assert set(result.cpu_s) == {'nav', 'record', 'bench'}
    assert all(s > 0.0 for s in result.cpu_s.values())
    assert sum(result.cpu_s.values()) == pytest.approx(children_cpu_s() - before, abs=1e-3)
