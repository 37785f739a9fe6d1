"""Test helpers shared by the score, review, regress and montecarlo tests.

offline_run(seed, mode) runs the default profile through the offline pipeline once per
test session (the truth is flown once per process anyway), so the test modules share it.

write_log() writes the MCAP run log that run would leave, the recorder's way (mcaplog's
LogWriter, wire's messages, control's documents) but without the bus or its processes, in
a few seconds instead of a `gfbench fly`'s half minute: the MCAP-reading commands are
tested on it through mcaplog.read_run. IMU frames are left out (the scorer does not use
them; the start document still states their number); truth goes out every `truth_every`
IMU samples as on the bus; messages are in time order as a recording's are, so a file cut
short holds the first part of every stream.
"""
from functools import cache

from bench.profile import DEFAULT_PROFILE, load_profile
from gfbench import control
from gfbench.mcaplog import LogWriter
from gfbench.offline import runlog_from_offline
from gfbench.pipeline import nav_config, navigate, simulate
from gfbench.wire import gps_message, innovation_message, nav_messages, truth_messages

RUN_ID = 'test-run'


@cache
def offline_run(seed=1, mode=None):
    """(SensorRun, NavResult, RunLog) of the default profile."""
    profile = load_profile(DEFAULT_PROFILE)
    cfg = nav_config(profile, mode=mode)
    run = simulate(profile, seed, cfg=cfg)
    res = navigate(run, cfg)
    return run, res, runlog_from_offline(run, res, cfg.mode)


def _messages(run, res, truth_every):
    """(t_s, topic, seq, message) of every recorded stream."""
    for seq, k in enumerate(range(0, len(run.truth), truth_every)):
        yield run.truth['t_s'][k], 'truth', seq, truth_messages(seq, run.truth[k])[0]
    for seq, fix in enumerate(run.gps):
        yield fix['t_s'], 'gps', seq, gps_message(fix)
    for seq, rec in enumerate(res.states):
        state, sigma = nav_messages(seq, rec)
        yield rec['t_s'], 'nav/state', seq, state
        yield rec['t_s'], 'nav/sigma', seq, sigma
    for seq, rec in enumerate(res.innovations):
        yield rec['t_s'], 'nav/innovation', seq, innovation_message(seq, rec)


def write_log(path, run, res, mode, truth_every=10):
    out = LogWriter(path)
    start = control.start_document(RUN_ID, run, mode, truth_every, 64, ('nav', 'record'))
    out.document('control', start, start['t_s'])
    out.metadata('gfbench.run', start)
    published = {}
    for t_s, topic, seq, msg in sorted(_messages(run, res, truth_every), key=lambda m: m[0]):
        out.frame(topic, msg, t_s, seq)
        published[topic] = published.get(topic, 0) + 1
    t_end = float(run.truth['t_s'][-1])
    for role in ('bench', 'nav'):
        counts = {k: n for k, n in published.items() if k.startswith('nav/') == (role == 'nav')}
        extra = {'summary': res.summary} if role == 'nav' else {}
        out.document('control', control.end_document(role, RUN_ID, t_end, counts, **extra),
                     t_end)
    out.close()
    return path
