"""`gfbench benchmark`'s live serving rows: what `fly --foxglove` costs beside a plain fly,
with no viewer and with a stalled one connected (target from issue 16: at most 10 % of
fly's wall time in lockstep); and the two MCAP writers that could write the log, ours
(gfbench.log.mcapwriter) and foxglove-sdk's, on a run's messages.

Each fly runs as a command of its own (`python -m gfbench.perf.liveserve PROFILE OUT
[HOST:PORT]`, like gfbench.perf.flytime's), its children forked as the command does; the
stalled viewer lives in this process (gfbench.perf.viewer). The three kinds of fly take
turns, ROUNDS times, and the medians are compared: this machine's speed drifts by tens of
percent within a minute. See docs/performance.md and docs/mcap.md.
"""
import io
import json
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from mcap.reader import make_reader

from gfbench.log.mcapwriter import ZSTD_LEVEL, McapWriter
from gfbench.perf.viewer import connect
from gfbench.procs.fly import FlyOptions, fly
from gfbench.procs.live import address, check_free

ROUNDS = 3
TARGET = 0.10                   # the issue's: live serving at most 10 % of fly's wall time


def _fly(profile, out, port=None, stall=False):
    """(wall s, the recorder's CPU s) of one fly command."""
    args = [sys.executable, '-m', 'gfbench.perf.liveserve', profile.path, str(out)]
    args += [f'127.0.0.1:{port}'] if port else []
    t0 = time.perf_counter()
    child = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    viewer = connect(port, stall=True) if stall else None
    stdout, stderr = child.communicate()
    wall = time.perf_counter() - t0
    if child.returncode != 0:
        raise RuntimeError(f"fly {profile.name} failed: {stderr[-2000:]}")
    if viewer is not None:
        viewer.sock.close()
    return wall, json.loads(stdout)['cpu_s']['record']


def measure(profile, rounds=ROUNDS):
    """{kind: {'wall_s': [...], 'record_cpu_s': [...]}} for 'plain', 'foxglove' (no
    viewer) and 'stalled' (a viewer subscribed to everything, reading nothing), and the
    path of a plain run's log (kept for the writers' row; the others are removed: 20 MB
    each)."""
    out = {kind: {'wall_s': [], 'record_cpu_s': []} for kind in ('plain', 'foxglove', 'stalled')}
    tmp = Path(tempfile.mkdtemp(prefix='gfbench-live-'))
    for r in range(rounds):
        for kind in out:
            port = None if kind == 'plain' else check_free('127.0.0.1', 0)
            log = tmp / f'{kind}{r}.mcap'
            wall, cpu = _fly(profile, log, port, kind == 'stalled')
            out[kind]['wall_s'].append(wall)
            out[kind]['record_cpu_s'].append(cpu)
            if log.name != 'plain0.mcap':
                log.unlink()
    return out, tmp / 'plain0.mcap'


def writers_cpu(path):
    """CPU s (of this process, every thread) to write the messages of the log at path again
    with our McapWriter (batches of consecutive messages of one channel, as the recorder
    adds them; zstd level 1) and with foxglove-sdk's writer (a log call a message, zstd
    level 1 in this thread): {'messages', 'gfbench_s', 'foxglove_s', sizes}."""
    import foxglove  # (not in the fly commands this module runs: a plain fly has none)
    with open(path, 'rb') as f:
        messages = [(channel.topic, schema.name, schema.data, m.log_time, m.data)
                    for schema, channel, m in make_reader(f).iter_messages(log_time_order=False)]
    tmp = Path(tempfile.mkdtemp(prefix='gfbench-writers-'))
    t0 = time.process_time()
    ours = McapWriter(tmp / 'ours.mcap', 'gfbench')
    ids, run = {}, []
    for topic, name, schema, t, data in messages + [(None,) * 5]:
        if run and topic != run[0][0]:
            ours.add(ids[run[0][0]], [m[3] for m in run], [0] * len(run), [m[4] for m in run])
            run = []
        if topic is None:
            break
        if topic not in ids:
            ids[topic] = ours.channel(topic, name, schema)
        run.append((topic, name, schema, t, data))
    ours.close()
    gfbench_s = time.process_time() - t0
    t0 = time.process_time()
    context = foxglove.Context()
    options = foxglove.mcap.MCAPWriteOptions(compression_level=ZSTD_LEVEL, compression_threads=0)
    theirs = foxglove.open_mcap(tmp / 'foxglove.mcap', context=context, writer_options=options)
    channels = {}
    for topic, name, schema, t, data in messages:
        channel = channels.get(topic)
        if channel is None:
            channel = channels[topic] = foxglove.Channel(
                topic, message_encoding='json', context=context,
                schema=foxglove.Schema(name=name, encoding='jsonschema', data=schema)).base
        channel.log(data, t)
    theirs.close()
    foxglove_s = time.process_time() - t0
    sizes = {f'{name}_bytes': (tmp / f'{file}.mcap').stat().st_size
             for name, file in (('gfbench', 'ours'), ('foxglove', 'foxglove'))}
    shutil.rmtree(tmp)
    return {'messages': len(messages), 'gfbench_s': gfbench_s, 'foxglove_s': foxglove_s,
            **sizes}


def live_serving(profile):
    """Rows for gfbench.perf.benchmarks."""
    m, log = measure(profile)
    med = {kind: {k: statistics.median(v) for k, v in figures.items()}
           for kind, figures in m.items()}
    plain = med['plain']['wall_s']

    def row(kind, label):
        extra = med[kind]['wall_s'] / plain - 1
        return (f"fly --foxglove, {label}",
                f"{med[kind]['wall_s']:.1f} s wall ({100 * extra:+.0f} %), recorder CPU "
                f"{med[kind]['record_cpu_s']:.2f} s",
                f"plain fly {plain:.1f} s, recorder CPU {med['plain']['record_cpu_s']:.2f} s "
                f"(medians of {ROUNDS}: " + ', '.join(f'{w:.1f}' for w in m[kind]['wall_s']) +
                " s)", f"target <= +{100 * TARGET:.0f} %")
    w = writers_cpu(log)
    shutil.rmtree(log.parent)
    return [row('foxglove', 'no viewer'), row('stalled', 'a stalled viewer'),
            ("MCAP writer, a run's messages",
             f"ours {w['gfbench_s']:.2f} s CPU ({w['gfbench_bytes'] / 1e6:.1f} MB) for "
             f"{w['messages']:,} messages",
             f"foxglove-sdk's {w['foxglove_s']:.2f} s CPU ({w['foxglove_bytes'] / 1e6:.1f} MB)",
             "ours kept unless foxglove-sdk's is faster beyond the noise")]


def main(argv=None):
    """One fly of measure()'s: PROFILE OUT.mcap [HOST:PORT]; its figures as JSON."""
    profile, out, *serve = sys.argv[1:] if argv is None else argv
    result = fly(FlyOptions(profile, 1, out=Path(out), progress=False,
                            foxglove=address(serve[0]) if serve else None), err=io.StringIO())
    if not result.ok:
        print(f"fly failed: {result.failure}", file=sys.stderr)
        return 1
    print(json.dumps({'run_s': result.wall_s, 'cpu_s': result.cpu_s}))
    return 0


if __name__ == '__main__':
    sys.exit(main())
