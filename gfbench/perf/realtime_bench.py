"""`gfbench benchmark`'s real-time row: 60 s of `gfbench fly --realtime` (the nav's filter and
the recorder running) beside a bare loop pacing itself at the same rate with time.sleep, in
the same minute, on the same machine (targets from issue 17: no sample processed after its
deadline; the nav's p99 latency within TARGET_P99_RATIO of the bare loop's p99 lateness).

The bare loop is what the machine gives any process that sleeps until a due time: on a
shared or loaded machine its tail is the scheduler's (and the hypervisor's), which is why
the two are measured at once and compared, never against a figure from another day. Each
runs as a command of its own in its own session (as fly's children do): `python -m
gfbench.perf.realtime_bench fly PROFILE OUT` (fly in a fresh interpreter, so that it forks
its children as the command does; prints the nav's real-time figures) and `python -m
gfbench.perf.realtime_bench bare SECONDS RATE_HZ` (prints the loop's lateness). The profile
is aircraft/realtime/c310-air-start-60s.toml, whatever profile `make bench` measures
otherwise: 60 s airborne from its first sample. See docs/realtime.md.
"""
import io
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from aircraft import ROOT

MODULE = 'gfbench.perf.realtime_bench'
PROFILE = ROOT / 'realtime' / 'c310-air-start-60s.toml'
TARGET_P99_RATIO = 1.5          # the issue's: the nav's p99 latency / the bare loop's
START_S = 5.0                   # fly's start before its first sample (imports, the flight
                                # made ahead, the start document's lead): the bare loop
                                # paces through it too, so that it spans the whole run


def pace(seconds, rate_hz):
    """A bare loop sleeping until each of its due times, rate_hz of them a second for
    seconds: how late each wake-up was (s)."""
    period, n = 1.0 / rate_hz, int(round(seconds * rate_hz))
    t0 = time.monotonic() + period
    late = np.empty(n)
    for k in range(n):
        due = t0 + k * period
        delay = due - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        late[k] = time.monotonic() - due
    return late


def steal_s():
    """CPU seconds the hypervisor has taken from this machine's CPUs since boot (steal in
    /proc/stat, summed over them), None where there is no such count. A CPU taken away
    stalls whatever runs on it, bare loop or nav, whatever its priority."""
    try:
        with open('/proc/stat') as f:
            fields = f.readline().split()
        return int(fields[8]) / os.sysconf('SC_CLK_TCK')
    except (OSError, IndexError, ValueError):
        return None


def measure(profile_path=PROFILE):
    """{'realtime': the nav's Deadlines summary, 'bare_ms': {...}, 'bare_late': ticks late by
    more than a period, 'period_ms', 'steal_s'} of one --realtime fly of the profile beside
    the bare loop."""
    from bench.profile import load_profile
    profile = load_profile(str(profile_path))
    rate = profile.imu.rate_hz
    steal0 = steal_s()
    with tempfile.TemporaryDirectory(prefix='gfbench-rtbench-') as tmp:
        bare = subprocess.Popen([sys.executable, '-m', MODULE, 'bare',
                                 repr(profile.duration_s + START_S), repr(rate)],
                                stdout=subprocess.PIPE, text=True, start_new_session=True)
        flown = subprocess.run([sys.executable, '-m', MODULE, 'fly', profile.path,
                                str(Path(tmp) / 'rt.mcap')], capture_output=True, text=True,
                               start_new_session=True)
        bare_out, _ = bare.communicate()
    steal = None if steal0 is None else steal_s() - steal0
    if flown.returncode != 0:
        raise RuntimeError(f"fly --realtime {profile.name} failed: {flown.stderr[-2000:]}")
    late_ms = np.asarray(json.loads(bare_out)) * 1e3
    period_ms = 1e3 / rate
    return {'profile': profile.name, 'realtime': json.loads(flown.stdout), 'period_ms': period_ms,
            'bare_ms': {'mean': float(late_ms.mean()), 'p99': float(np.percentile(late_ms, 99)),
                        'max': float(late_ms.max())},
            'bare_late': int(np.sum(late_ms > period_ms)), 'bare_ticks': len(late_ms),
            'steal_s': steal, 'seconds': profile.duration_s + START_S}


def realtime_latency(profile=None):
    """The row of `make bench` (profile: unused; the run is PROFILE's, see above)."""
    m = measure()
    rt, bare = m['realtime'], m['bare_ms']
    lat = rt['latency_ms']
    ratio = lat['p99'] / bare['p99']
    missed = rt['missed_deadlines']
    met = {True: 'met', False: 'not met'}
    return [(f"real time: fly --realtime {m['profile']}",
             f"latency mean {lat['mean']:.2f} / p99 {lat['p99']:.2f} / max {lat['max']:.1f} ms, "
             f"{missed} of {rt['samples']} samples missed their deadline (nav under "
             f"{rt['scheduling']})",
             f"bare {1e3 / m['period_ms']:g} Hz time.sleep loop, same minute: lateness mean "
             f"{bare['mean']:.2f} / p99 {bare['p99']:.2f} / max {bare['max']:.1f} ms, "
             f"{m['bare_late']} of {m['bare_ticks']} ticks late by more than "
             f"{m['period_ms']:g} ms; " + ("no steal count here" if m['steal_s'] is None else
                                         f"host steal {m['steal_s']:.1f} CPU s in those "
                                         f"{m['seconds']:.0f} s"),
             f"targets: 0 missed: {met[missed == 0]}; p99 ratio {ratio:.2f} <= "
             f"{TARGET_P99_RATIO:g}: {met[ratio <= TARGET_P99_RATIO]}")]


def _fly(profile_path, out):
    from gfbench.procs.fly import FlyOptions, fly
    result = fly(FlyOptions(profile_path, 1, out=out, realtime=True, progress=False),
                 err=io.StringIO())
    if not result.ok:
        sys.exit(f"fly --realtime {profile_path}: {result.failure}")
    print(json.dumps(result.runlog.realtime))


def main(argv):
    if argv[:1] == ['bare'] and len(argv) == 3:
        print(json.dumps(pace(float(argv[1]), float(argv[2])).tolist()))
    elif argv[:1] == ['fly'] and len(argv) == 3:
        _fly(argv[1], argv[2])
    else:
        sys.exit("usage: python -m gfbench.perf.realtime_bench bare SECONDS RATE_HZ | "
                 "fly PROFILE OUT.mcap")


if __name__ == '__main__':
    main(sys.argv[1:])
