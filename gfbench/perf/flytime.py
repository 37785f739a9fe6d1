"""The bus's cost: `gfbench fly` wall time beside bare JSBSim stepping of the same profile at
the same rate, each fly right after its bare stepping (target from the issue: fly <= 2x
bare JSBSim).

Each fly runs as a command of its own (`python -m gfbench.perf.flytime PROFILE SEED OUT`:
what `gfbench fly --json` does, in a fresh interpreter, printing its figures instead of
the score), timed from outside: the interpreter's start and fly's imports count, as they
do for a user, and fly starts its children as the command does (forked:
gfbench.procs.launch; in this process, with the zenoh threads of an earlier round, it could
only spawn them).

measure() returns the figures; fly_wall_time(profile) gives them as rows in the form
gfbench.perf.benchmarks' BENCHMARKS use. See docs/performance.md.
"""
import io
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench.truth import bare_stepping_s
from gfbench.eval import score
from gfbench.perf import budget
from gfbench.perf.budget import BUDGET
from gfbench.procs.fly import FlyOptions, fly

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
        cpu0 = _cpu_s(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        out = subprocess.run([sys.executable, '-m', 'gfbench.perf.flytime', profile.path,
                              str(seed), str(Path(tmp) / 'run.mcap')],
                             capture_output=True, text=True,
                             env={**os.environ, budget.ENV: str(Path(tmp) / 'budget')})
        total = time.perf_counter() - t0
        cpu = _cpu_s(resource.RUSAGE_CHILDREN) - cpu0
        budgets = budget.read_all(Path(tmp) / 'budget') if out.returncode == 0 else {}
    if out.returncode != 0:
        raise RuntimeError(f"fly {profile.name} seed {seed} failed: {out.stderr[-2000:]}")
    m = json.loads(out.stdout)
    # the whole command's work: the run, reading its MCAP back and scoring it; and the CPU
    # it took (a run is CPU-bound when that nears wall time x cores)
    return {**m, 'profile': profile.name, 'seed': seed, 'fly_s': total, 'bare_jsbsim_s': bare,
            'ratio': total / bare, 'target_ratio': TARGET_RATIO, 'cpu_total_s': cpu,
            'cores': os.cpu_count(), 'budgets': budgets}


def _cpu_s(who):
    r = resource.getrusage(who)
    return r.ru_utime + r.ru_stime


def fly_wall_time(profile):
    m = measure(profile)
    started = "forked from fly" if m['forked'] else "spawned (fly had threads: gfbench.launch)"
    return [(f"gfbench fly (bus, 4 processes, children {started})",
             f"{m['fly_s']:.1f} s (run {m['run_s']:.1f} s + start, log read and score), "
             f"{m['messages_per_s']:,.0f} msg/s, CPU "
             + ', '.join(f"{role} {s:.1f} s" for role, s in m['cpu_s'].items())
             + f" + {m['cpu_fly_s']:.1f} s in fly (imports, router, read-back) = "
               f"{m['cpu_total_s']:.1f} s on {m['cores']} cores",
             f"bare JSBSim {m['bare_jsbsim_s']:.1f} s",
             f"ratio {m['ratio']:.2f} (median of {', '.join(f'{r:.2f}' for r in m['ratios'])}), "
             f"target <= {TARGET_RATIO:g}")] + budget_rows(m['budgets'])


def budget_rows(budgets):
    """Each process's CPU split and waits (gfbench.perf.budget), and the critical path."""
    if not budgets:
        return []
    role, idle = budget.critical_path(budgets)
    rows = [(f"  {name}", budget.summary_line(doc), f"wall {doc['wall_s']:.1f} s", '')
            for name, doc in budgets.items()]
    return rows + [("  critical path", f"{role} (waits least on the others)",
                    'waiting: ' + ', '.join(f"{r} {f:.0%}" for r, f in idle.items()), '')]


def main(argv=None):
    """One fly of measure()'s: PROFILE SEED OUT.mcap; its figures as JSON on stdout."""
    profile, seed, out = sys.argv[1:] if argv is None else argv
    # what came before: the interpreter's start and the imports (fly's children fork after)
    start_cpu_s = time.process_time()
    BUDGET.started()
    result = fly(FlyOptions(profile, int(seed), out=Path(out), progress=False),
                 err=io.StringIO())
    if not result.ok:
        print(f"fly failed: {result.failure}", file=sys.stderr)
        return 1
    with BUDGET.section('score'):
        score.score(result.runlog)
    BUDGET.write(budget.FLY, start_cpu_s)
    n = result.runlog.messages['published']
    print(json.dumps({'run_s': result.wall_s, 'messages': n,
                      'messages_per_s': n / result.wall_s, 'imu_samples': result.runlog.imu_count,
                      'cpu_s': result.cpu_s, 'cpu_fly_s': _cpu_s(resource.RUSAGE_SELF),
                      'forked': result.forked}))
    return 0


if __name__ == '__main__':
    sys.exit(main())
