"""Runs that never touch the bus, as RunLogs: what regress and montecarlo score.

The offline pipeline (gfbench.offline.pipeline) gives bit-identical samples to a bus run of
the same (profile, seed, grade, filter), so a RunLog built from it scores exactly like the
MCAP of that run, except that no message crossed a bus (messages are all 0, source
'offline') and its truth is at the full IMU rate rather than the bus's truth rate.
"""
from dataclasses import replace

from gfbench.eval.tracks import ScoreError
from gfbench.log.runlog import InsLog, RunLog
from gfbench.offline.pipeline import DEFAULT_GYRO_GRADE, nav_config, navigate, simulate

OFFLINE_PATH = '<offline>'


def runlog_from_offline(run, res, mode, ins='gf', gyro_grade=DEFAULT_GYRO_GRADE):
    """The RunLog of a SensorRun and the NavResult of its INS ins (the gyro INS's: of
    gyro_grade gyros); mode is the filter mode it ran with."""
    profile = run.profile
    if res.states is None:
        raise ScoreError(f"{profile.name} seed {run.seed}: the {ins} INS's filter never "
                         f"started ({res.summary})")
    meta = {'source': 'offline', 'run_id': None, 'profile_name': profile.name,
            'profile_text': profile.text, 'seed': run.seed, 'grade': run.grade,
            'filter': mode, 'imu_rate_hz': profile.imu.rate_hz, 'n_sensors': run.array.size,
            'ins': [ins], 'gyro_grade': gyro_grade if ins == 'gyro' else None}
    no_bus = dict.fromkeys(('published', 'received', 'lost', 'malformed'), 0)
    return RunLog(OFFLINE_PATH, meta, run.truth, run.gps, len(run.imu), res.states,
                  res.innovations, res.summary, no_bus, None, False, (),
                  {ins: InsLog(res.states, res.innovations, res.summary, None, None,
                               res.covariances)}, res.covariances)


def run_offline(profile, seed, grade=None, mode=None, ins=('gf',),
                gyro_grade=DEFAULT_GYRO_GRADE):
    """Simulate one (profile, seed) with the given overrides and navigate it with each INS
    of ins, on the same flight and GPS; its RunLog (ins[0] the main INS)."""
    cfg = nav_config(profile, grade, mode)
    run = simulate(profile, seed, grade, cfg)
    logs = [runlog_from_offline(run, navigate(run, cfg, name, gyro_grade), cfg.mode, name,
                                gyro_grade) for name in ins]
    main = logs[0]
    return replace(main, meta={**main.meta, 'ins': list(ins),
                               'gyro_grade': gyro_grade if 'gyro' in ins else None},
                   navs={name: log.navs[name] for name, log in zip(ins, logs)})
