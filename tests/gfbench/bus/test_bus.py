"""The bus in one process: bench, nav and recorder on their own zenoh sessions through a
loopback router, as the processes run them."""
import json
import threading
import time
from types import SimpleNamespace

import pytest

from gfbench.bus import rundocs
from gfbench.bus.flow import CrowdedRun, PeerLost, announce
from gfbench.bus.router import main as router_main
from gfbench.bus.session import RunKeys, declare_publisher
from gfbench.log.runlog import read_run
from gfbench.mavlink.wire import decode
from gfbench.procs import benchproc
from gfbench.procs.benchproc import BenchOptions, _Flight, publish_run
from gfbench.procs.navproc import NavNode
from gfbench.procs.process import EXIT_FAILED
from gfbench.procs.recorder import Recorder
from helpers import Worker, client, offline, wait_until

QUIET = lambda text: None   # noqa: E731 (the processes' logs are not under test here)


def start_run(endpoint, profile, seed, run_id, path):
    """Nav and recorder threads on their own sessions, then the bench in a third thread."""
    sessions = [client(endpoint) for _ in range(3)]
    keys = RunKeys(run_id)
    nav = Worker(NavNode(sessions[0], keys, QUIET).run)
    rec = Worker(Recorder(sessions[1], keys, path, QUIET).run)
    bench = Worker(publish_run, sessions[2], keys, profile, BenchOptions(seed), QUIET)
    for w in (nav, rec, bench):
        w.start()
    return sessions, nav, rec, bench


def test_two_runs_share_a_router_without_crosstalk(router, short_profile, tmp_path):
    # the offline references first: they also leave the JSBSim truth in the pipeline's
    # cache, since JSBSim must not fly in two threads at once (its Python callbacks crash)
    references = {seed: offline(short_profile, seed) for seed in (1, 2)}
    runs = {seed: start_run(router, short_profile, seed, f'bus-test-{seed}',
                            tmp_path / f'{seed}.mcap') for seed in (1, 2)}
    for seed, (sessions, nav, rec, bench) in runs.items():
        counts = bench.join_result(120)
        nav_end = nav.join_result(30)
        rec.join_result(30)
        for s in sessions:
            s.close()
        _, res = references[seed]
        log = read_run(tmp_path / f'{seed}.mcap')
        # each run's nav saw its own bench only: its output is its own offline result,
        # bit for bit (two runs at once, one router)
        assert log.states.tobytes() == res.states.tobytes(), seed
        assert log.covariances.tobytes() == res.covariances.tobytes(), seed
        assert log.innovations['nu'].tobytes() == res.innovations['nu'].tobytes()
        assert nav_end['summary'] == json.loads(rundocs.encode(res.summary))
        # nothing lost, nothing malformed, every count as published
        assert log.messages['lost'] == 0 and log.messages['malformed'] == 0
        assert log.messages['streams']['imu'] == {'received': counts['imu'],
                                                  'published': counts['imu'], 'lost': 0,
                                                  'reordered': 0, 'duplicates': 0}
        assert nav_end['bus']['malformed_total'] == 0


def test_the_bench_never_runs_more_than_a_window_ahead(router, short_profile):
    """A consumer much slower than the bench: the credits hold the bench back. A fast
    observer on its own session sees each bus sample as the bench publishes it (a batch of
    IMU samples), and compares the number of its last IMU sample, the one the bench waits
    for credits for, with what the slow consumer has acknowledged by then."""
    window, keys = 300, RunKeys('bus-window')
    slow, observer = client(router), client(router)
    received, acked, lead = [], [0], []
    ack = declare_publisher(slow, keys.ack('slow'))
    ended = threading.Event()

    def imu_seqs(sample):
        return decode(sample.payload.to_bytes(), 'imu')[0]['seq'].tolist()

    def consume(sample):
        seqs = imu_seqs(sample)
        received.extend(seqs)
        time.sleep(2e-4 * len(seqs))        # the slow part, per IMU sample as before
        if len(received) // 50 > acked[0] // 50:
            # every 50 samples (a batch of 10 crosses each multiple of 50 exactly)
            acked[0] = len(received)        # before the bench can know it: a safe bound
            ack.put(json.dumps({'imu': acked[0], 't_s': None, 'done': False}).encode())

    def observe(sample):
        lead.append(imu_seqs(sample)[-1] - acked[0])

    def on_control(sample):
        if rundocs.decode(sample.payload.to_bytes())['type'] == 'end':
            ended.set()

    subs = [slow.declare_subscriber(keys.stream('imu'), consume),
            slow.declare_subscriber(keys.control, on_control),
            observer.declare_subscriber(keys.stream('imu'), observe)]
    token = announce(slow, keys, 'slow')
    with client(router) as bench_session:
        bench = Worker(publish_run, bench_session, keys, short_profile,
                       BenchOptions(1, window=window, consumers=('slow',)), QUIET)
        bench.start()
        assert ended.wait(120)
        while len(received) < 9001:         # the end document may overtake the last samples
            time.sleep(0.01)
        ack.put(json.dumps({'imu': len(received), 't_s': None, 'done': True}).encode())
        counts = bench.join_result(30)
    token.undeclare()
    for s in subs:
        s.undeclare()
    slow.close()
    observer.close()
    # zero loss, in order
    assert received == list(range(counts['imu']))
    # sample k goes out only while k - acked < window (acks only grow after that); a batch
    # goes out once its last sample k may, so this holds for every sample in it
    assert max(lead) < window
    # and the bench does run ahead up to the window (acks come every 50 samples, and
    # batches of 10 end on every 10th sample, so a lead within 50 of it is reached)
    assert max(lead) >= window - 50


def test_the_flight_flies_ahead_of_the_bus_on_request_up_to_its_bound(monkeypatch):
    # publish_run asks for more flight while its consumers start up or a window is full:
    # JSBSim works instead of waiting, but never more than FLY_AHEAD_SAMPLES ahead
    monkeypatch.setattr(benchproc, 'FLY_AHEAD_SAMPLES', 25)
    flown = []

    def pieces():
        for k0 in range(0, 60, 10):
            flown.append(k0)
            yield SimpleNamespace(k0=k0, truth=range(10))
    flight = _Flight(pieces())
    # three pieces of 10 flown ahead: 30 >= 25 waiting, so no fourth
    assert [flight.fly() for _ in range(4)] == [True, True, True, False]
    taken = iter(flight)
    # the bus takes the first piece from those flown, without flying; then there is room
    assert next(taken).k0 == 0 and flown == [0, 10, 20]
    assert flight.fly() and flown == [0, 10, 20, 30]
    # the rest in order, each once, flown when needed; then the flight is over
    assert [c.k0 for c in taken] == [10, 20, 30, 40, 50] and flown == [0, 10, 20, 30, 40, 50]
    assert not flight.fly()


def test_the_bench_stops_when_a_consumer_leaves(router, short_profile):
    keys = RunKeys('bus-leave')
    consumer = client(router)
    token = announce(consumer, keys, 'nav')
    with client(router) as bench_session:
        bench = Worker(publish_run, bench_session, keys, short_profile,
                       BenchOptions(1, window=100, consumers=('nav',)), QUIET)
        bench.start()
        time.sleep(3.0)                     # simulated, published 100 samples, blocked
        t0 = time.monotonic()
        token.undeclare()
        consumer.close()
        with pytest.raises(PeerLost, match='nav'):
            bench.join_result(10)
        # the token's removal reaches the bench at once; it allows 1 s for a last ack
        assert time.monotonic() - t0 < 3.0


@pytest.mark.parametrize('second_joins', ['before the start', 'while the bench waits'])
def test_the_bench_ends_a_run_two_navs_joined(router, short_profile, second_joins):
    """Two navs that started at the same moment both found the role free (flow.Presence's
    claim) and both declared tokens: the bench stops publishing and names both, whether the
    second token comes before the run starts or while the bench waits for acks (here
    forever: nobody acks, so it stops at its window of 100 samples)."""
    keys = RunKeys('bus-crowded')
    with client(router) as a, client(router) as b, client(router) as bench_session:
        imu = []
        sub = a.declare_subscriber(keys.stream('imu'), lambda s: imu.append(len(decode(
            s.payload.to_bytes(), 'imu')[0])))
        tokens = [announce(a, keys, 'nav')]

        def second():
            tokens.append(b.liveliness().declare_token(keys.alive('nav', str(b.info.zid()))))
        if second_joins == 'before the start':
            second()
        bench = Worker(publish_run, bench_session, keys, short_profile,
                       BenchOptions(1, window=100, consumers=('nav',)), QUIET)
        bench.start()
        if second_joins == 'while the bench waits':
            wait_until(lambda: sum(imu) >= 100, 30, 'the bench did not fill its window')
            time.sleep(3.0)     # the rest flown ahead (~1 s), the bench blocked in its wait
            second()
        with pytest.raises(CrowdedRun, match='2 nav processes joined run bus-crowded') as e:
            bench.join_result(30)
        assert str(a.info.zid()) in str(e.value) and str(b.info.zid()) in str(e.value)
        for t in tokens:
            t.undeclare()
        sub.undeclare()


def test_a_router_that_cannot_listen_says_why_and_exits_1(capsys):
    # an endpoint zenoh cannot parse was a BusError traceback
    assert router_main(['--listen', 'garbage']) == EXIT_FAILED
    err = capsys.readouterr().err
    assert err.startswith('router: error: cannot join the zenoh bus as a router (garbage')
