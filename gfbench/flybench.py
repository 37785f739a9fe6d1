"""The bus's cost: `gfbench fly` wall time beside bare JSBSim stepping of the same profile at
the same rate, each fly right after its bare stepping (target from the issue: fly <= 2x
bare JSBSim).

measure() returns the figures; fly_wall_time(profile) gives them as rows in the form
gfbench.benchmarks' BENCHMARKS use.
"""
import io
import os
import resource
import tempfile
import time
from pathlib import Path

from bench.truth import bare_stepping_s

from . import score
from .fly import FlyOptions, fly

TARGET_RATIO = 2.0


def measure(profile, seed=1, rounds=3):
    """{'fly_s', 'bare_jsbsim_s', 'ratio', 'messages', 'messages_per_s', ...} of the profile
    (a bench.profile.Profile): `rounds` times bare stepping then one fly, the figures of the
    round with the median ratio, and every round's ratio (this machine's speed drifts by tens
    of percent within a minute, so one pair is a poor estimate)."""
    results = sorted((_round(profile, seed) for _ in range(rounds)), key=lambda m: m['ratio'])
    return {**results[len(results) // 2], 'ratios': [m['ratio'] for m in results]}


def _round(profile, seed):
    bare = bare_stepping_s(profile)
    with tempfile.TemporaryDirectory(prefix='gfbench-flybench-') as tmp:
        cpu0 = _cpu_s()
        t0 = time.perf_counter()
        result = fly(FlyOptions(profile.path, seed, out=Path(tmp) / 'run.mcap', progress=False),
                     err=io.StringIO())
        if not result.ok:
            raise RuntimeError(f"fly {profile.name} seed {seed} failed: {result.failure}")
        score.score(result.runlog)
        total = time.perf_counter() - t0
        cpu = [b - a for a, b in zip(cpu0, _cpu_s())]
    n = result.runlog.messages['published']
    # the whole command's work: the run, reading its MCAP back and scoring it; and the CPU
    # it took (a run is CPU-bound when that nears wall time x cores)
    return {'profile': profile.name, 'seed': seed, 'fly_s': total, 'run_s': result.wall_s,
            'bare_jsbsim_s': bare, 'ratio': total / bare, 'target_ratio': TARGET_RATIO,
            'messages': n, 'messages_per_s': n / result.wall_s,
            'imu_samples': result.runlog.imu_count, 'cpu_children_s': cpu[0],
            'cpu_fly_s': cpu[1], 'cpu_s': result.cpu_s, 'cores': os.cpu_count()}


def _cpu_s():
    """(CPU seconds of the waited-for child processes, of this one: its router included)."""
    kids, me = (resource.getrusage(who) for who in (resource.RUSAGE_CHILDREN,
                                                     resource.RUSAGE_SELF))
    return kids.ru_utime + kids.ru_stime, me.ru_utime + me.ru_stime


def fly_wall_time(profile):
    m = measure(profile)
    return [("gfbench fly (bus, 4 processes)",
             f"{m['fly_s']:.1f} s (run {m['run_s']:.1f} s + log read and score), "
             f"{m['messages_per_s']:,.0f} msg/s, CPU "
             + ', '.join(f"{role} {s:.1f} s" for role, s in m['cpu_s'].items())
             + f" + {m['cpu_fly_s']:.1f} s in fly (router, read-back) on {m['cores']} cores",
             f"bare JSBSim {m['bare_jsbsim_s']:.1f} s",
             f"ratio {m['ratio']:.2f} (median of {', '.join(f'{r:.2f}' for r in m['ratios'])}), "
             f"target <= {TARGET_RATIO:g}")]
