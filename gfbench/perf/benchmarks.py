"""`gfbench benchmark` (`make bench`): speed figures side by side with their baselines.

Figures, not assertions: wall time depends on the machine. Each row prints what was
measured, what it is compared with, and the target the issues set. The figures measured
so far: docs/performance.md.
"""
import time

from bench.profile import DEFAULT_PROFILE, load_profile
from bench.truth import bare_flight
from gfbench.perf.flytime import fly_wall_time
from gfbench.perf.liveserve import live_serving
from gfbench.perf.realtime_bench import realtime_latency

# Baselines measured on this kind of machine (2 cores), from /work/shared/FACTS.md.
FILTER_BASELINES = ("plain per-step numpy 18-state GF-INS ~5,800 steps/s; "
                    "python-ins 15-state ~150 (covariance at IMU rate) / ~5,000 (at 1 s)")


def truth_and_sensors(profile, rounds=3):
    """Truth + sensor generation against bare JSBSim flying the same profile: this process's
    CPU time (not wall: the machine is shared), the two taken in turns `rounds` times,
    medians; 'above bare' (the median of each round's difference) is what recording the
    truth and making the sensors add to JSBSim's own flight (issue 17)."""
    import statistics

    from gfbench.offline.pipeline import clear_truth_cache, simulate
    bare, gen = [], []
    for _ in range(rounds):
        clear_truth_cache()
        t = time.process_time()
        bare_flight(profile)
        bare.append(time.process_time() - t)
        t = time.process_time()
        simulate(profile, seed=1)
        gen.append(time.process_time() - t)
    minutes = profile.duration_s / 60
    b, g = statistics.median(bare), statistics.median(gen)
    above = [x - y for x, y in zip(gen, bare)]
    return [("truth + sensors", f"{g / minutes:.3f} s CPU per sim-min ({g:.2f} s)",
             f"bare JSBSim {b / minutes:.3f} s per sim-min ({b:.2f} s)",
             f"ratio {g / b:.2f}; above bare {statistics.median(above):.2f} s (rounds "
             + ', '.join(f'{d:.2f}' for d in above) + ")")]


def filter_speed(profile):
    """IMU steps per second of each INS on one flight (truth and sensors made beforehand):
    the GF-INS, and the gyro reference INS beside it (issue 13: at least as fast)."""
    from gfbench.offline.pipeline import nav_config, navigate, simulate
    cfg = nav_config(profile)
    run = simulate(profile, seed=1, cfg=cfg)
    rates = {}
    for ins in ('gf', 'gyro'):
        navigate(run, cfg, ins)         # warm-up: numba kernels are compiled on first use
        t = time.perf_counter()
        navigate(run, cfg, ins)
        rates[ins] = len(run.truth) / (time.perf_counter() - t)
    return [("GF-INS filter", f"{rates['gf']:,.0f} IMU steps/s", FILTER_BASELINES,
             "target >= 30,000"),
            ("gyro INS filter", f"{rates['gyro']:,.0f} IMU steps/s",
             f"the GF-INS above: {rates['gf']:,.0f}", "target: at least the GF-INS's")]


def montecarlo_runs(profile, runs=20):
    """gfbench montecarlo's ensemble (truth flown once, runs over the cores), cold cache."""
    from gfbench.eval.montecarlo import run_ensemble
    from gfbench.offline.parallel import default_workers
    from gfbench.offline.pipeline import clear_truth_cache
    clear_truth_cache()
    t = time.perf_counter()
    run_ensemble(profile, range(1, runs + 1))
    el = time.perf_counter() - t
    steps = runs * profile.duration_s * profile.imu.rate_hz
    cores = default_workers()
    return [(f"montecarlo {runs} runs",
             f"{el:.1f} s wall for {runs} x {profile.duration_s / 60:.0f} min "
             f"({el * 600 / profile.duration_s:.1f} s per {runs} x 10 min)",
             f"a plain numpy GF-INS (5,800 steps/s) on {cores} cores: "
             f"{steps / 5800 / cores:.0f} s", f"target <= 60 s for {runs} x 10 min")]


def sweep_throughput(profile, runs=12):
    """gfbench sweep's runs (simulate, navigate, score: a row each) on embedded Dask clusters
    of 1 and 2 worker processes, warm (kernels loaded, truth flown in every worker, as in a
    long sweep), beside one run's cost in this process; the scaling from 1 to 2 workers."""
    import io

    from gfbench.offline.parallel import Engine
    from gfbench.study.runs import PointRun, run_point
    from gfbench.study.spec import Point
    jobs = [PointRun(Point(0, (), profile), seed, ('gf',)) for seed in range(1, runs + 1)]
    run_point(jobs[0])              # warm-up: the truth flown, the kernels loaded
    t = time.perf_counter()
    run_point(jobs[1])
    single = time.perf_counter() - t
    rate = {}
    for workers in (1, 2):
        with Engine(workers, local=False) as engine:
            engine.client.run(run_point, jobs[0])       # every worker warm
            t = time.perf_counter()
            for _ in engine.each(run_point, jobs, 'sweep', flight=lambda job: job.profile,
                                 stream=io.StringIO()):
                pass
            rate[workers] = runs / (time.perf_counter() - t)
    return [("offline run (a sweep row)", f"{single:.2f} s per run", "in this process", ''),
            ("sweep, 1 worker", f"{rate[1]:.3f} runs/s", f"one run after the other: "
             f"{1 / single:.3f} runs/s", ''),
            ("sweep, 2 workers", f"{rate[2]:.3f} runs/s ({rate[2] / 2:.3f} per core)",
             f"2 x 1 worker: {2 * rate[1]:.3f} runs/s", ''),
            ("sweep scaling 1 -> 2 workers", f"{rate[2] / (2 * rate[1]):.0%} efficiency",
             "ideal 100 %", "target >= 90 %")]


def replay_speed(profile, rounds=3):
    """gfbench replay of a run log against the bare filter on the same samples plus reading
    the log's streams (issue 16: a replay takes less than those two), taking turns, rounds
    times: medians (the machine's speed drifts within a minute)."""
    import io
    import statistics
    import tempfile
    from pathlib import Path

    from gfbench.log.runlog import read_streams
    from gfbench.offline.pipeline import nav_config, navigate, simulate
    from gfbench.offline.replay import replay
    from gfbench.procs.fly import FlyOptions, fly
    with tempfile.TemporaryDirectory(prefix='gfbench-bench-') as tmp:
        log = Path(tmp) / 'run.mcap'
        result = fly(FlyOptions(profile.path, 1, out=log, progress=False), err=io.StringIO())
        if not result.ok:
            return [("replay", f"not measured: fly failed ({result.failure})", "", "")]
        cfg = nav_config(profile)
        run = simulate(profile, seed=1, cfg=cfg)
        navigate(run, cfg)          # warm-up: numba kernels are loaded on first use
        times = {'read': [], 'bare': [], 'replay': []}
        for r in range(rounds):
            for kind, step in (('read', lambda: read_streams(log)),
                               ('bare', lambda: navigate(run, cfg)),
                               ('replay', lambda: replay(log, Path(tmp) / f'replayed{r}.mcap'))):
                t = time.perf_counter()
                step()
                times[kind].append(time.perf_counter() - t)
    med = {kind: statistics.median(v) for kind, v in times.items()}
    both = med['bare'] + med['read']
    return [("replay of the run's log",
             f"{med['replay']:.2f} s (new log written; rounds "
             + ', '.join(f'{t:.2f}' for t in times['replay']) + ")",
             f"bare filter {med['bare']:.2f} s + reading the log {med['read']:.2f} s = "
             f"{both:.2f} s (medians of {rounds})",
             f"target: below that sum: {'met' if med['replay'] < both else 'not met'} "
             f"({med['replay'] / both:.2f} x)")]


BENCHMARKS = [truth_and_sensors, filter_speed, fly_wall_time, montecarlo_runs, sweep_throughput,
              live_serving, replay_speed, realtime_latency]


def run_all(profile_name=DEFAULT_PROFILE, out=print):
    profile = load_profile(profile_name or DEFAULT_PROFILE)
    rows = []
    for bench in BENCHMARKS:
        rows.extend(bench(profile))
    width = max(len(r[0]) for r in rows)
    out(f"benchmarks on profile {profile.name} ({profile.duration_s:.0f} s of flight)")
    for name, measured, baseline, target in rows:
        out(f"  {name:<{width}}  {measured:<28} | baseline: {baseline} | {target}")
    return rows
