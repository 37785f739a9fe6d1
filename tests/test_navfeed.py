"""The nav's ordering logic without a bus: whatever order the streams arrive in, the nav
applies the sequence gfbench.pipeline.stream() defines, so its output is the offline one."""
import numpy as np

from bus_fixtures import air_profile, offline, short_profile  # noqa: F401 (fixtures)
from gfbench import control
from gfbench.navproc import NavFeed
from gfbench.pipeline import stream
from gfbench.wire import Link, gps_message, imu_message, innovation_record, nav_record

RNG = np.random.default_rng(7)


def bench_payloads(run):
    """(stream, payload) in the bench's publication order, and the published counts."""
    imu_link, gps_link = Link(), Link()
    out = [('control', control.encode(control.start_document('t', run, 'fixed-wing', 10, 2000,
                                                             ('nav',))))]
    k = n_gps = 0
    for item in stream(run):
        if item[0] == 'gps':
            out.append(('gps', gps_link.frame(gps_message(item[1]))))
            n_gps += 1
        else:
            out.append(('imu', imu_link.frame(imu_message(k, item[1], item[2], n_gps))))
            k += 1
    end = control.end_document('bench', 't', 0.0, {'imu': k, 'gps': n_gps})
    return out, ('control', control.encode(end))


def feed(payloads, end, stall_after=None):
    """Run a NavFeed over payloads; (states, innovations, end document)."""
    out = {}
    f = NavFeed(lambda name, msg: out.setdefault(name, []).append(msg), lambda n, t: None,
                lambda text: None)
    for i, (name, payload) in enumerate(payloads):
        f.handle(name, payload)
        if stall_after is not None and i == stall_after:
            f.give_up()             # what NavNode does when nothing arrives for STALL_S
    f.handle(*end)
    doc = f.finish()
    states = np.array([nav_record(a, b) for a, b in zip(out['nav/state'], out['nav/sigma'])])
    return states, np.array([innovation_record(m) for m in out['nav/innovation']]), doc


def symmetric(S):
    return np.triu(S) + np.transpose(np.triu(S, 1), (0, 2, 1))


def assert_same_as_offline(states, innovations, res):
    # bit for bit: the same sequence of inputs makes the same doubles
    assert states.tobytes() == res.states.tobytes()
    assert innovations['nu'].tobytes() == res.innovations['nu'].tobytes()
    assert innovations['nis'].tobytes() == res.innovations['nis'].tobytes()
    assert innovations['S'].tobytes() == symmetric(res.innovations['S']).tobytes()


def test_delayed_and_early_fixes_give_the_offline_result(short_profile):
    run, res = offline(short_profile, 1)
    payloads, end = bench_payloads(run)
    # every GPS fix moves up to 300 samples later, some move up to 50 earlier: the kinds
    # of cross-key reordering zenoh shows between subscribers
    keyed = [(i + (RNG.integers(-50, 300) if name == 'gps' else 0), i, (name, p))
             for i, (name, p) in enumerate(payloads[1:], 1)]
    shuffled = [payloads[0]] + [item for _, _, item in sorted(keyed)]
    assert shuffled != payloads
    states, innovations, doc = feed(shuffled, end)
    assert_same_as_offline(states, innovations, res)
    assert doc['bus']['streams']['gps']['lost'] == 0


def test_data_ahead_of_the_start_document_is_kept(air_profile):
    run, res = offline(air_profile, 2)
    payloads, end = bench_payloads(run)
    # the first 200 samples overtake the start document: they wait for it
    reordered = payloads[1:201] + payloads[:1] + payloads[201:]
    assert_same_as_offline(*feed(reordered, end)[:2], res)


def test_a_lost_fix_does_not_stall_the_nav(short_profile):
    run, res = offline(short_profile, 1)
    payloads, end = bench_payloads(run)
    lost = [i for i, (name, _) in enumerate(payloads) if name == 'gps'][50]
    kept = payloads[:lost] + payloads[lost + 1:]
    states, _, doc = feed(kept, end, stall_after=lost + 500)
    # the nav carries on to the end and reports the fix as lost
    assert len(states) == len(res.states)
    assert doc['consumed'] == len(run.imu)
    assert doc['bus']['streams']['gps']['lost'] == 1
    # up to the fix that was lost the output is the offline one
    t_lost = float(run.gps['t_avail_s'][50])
    before = states['t_s'] < t_lost
    assert states[before].tobytes() == res.states[res.states['t_s'] < t_lost].tobytes()
