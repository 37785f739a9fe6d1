"""Live Foxglove: `fly --foxglove` and `gfbench watch` serve a run over the Foxglove
WebSocket protocol while it flies, to viewers early, late or stalled, with the log's own
channels and messages."""
import json
import os
import socket
import subprocess
import sys
import threading
from collections import defaultdict

import pytest
from mcap.reader import make_reader

from gfbench.log.runlog import read_run
from gfbench.perf.viewer import connect
from gfbench.procs.live import LiveServer, address, run_channels
from helpers import Fly, checkout_env, unannounced, wait_until

SHOWN = ('truth/fix', 'gps/fix', 'nav/fix', 'truth/pose', 'nav/pose', 'nav/error', 'events')


def _free_port():
    with socket.create_server(('127.0.0.1', 0)) as s:
        return s.getsockname()[1]


def _logged(path):
    out, schemas = defaultdict(list), {}
    with open(path, 'rb') as f:
        reader = make_reader(f)
        for schema, channel, m in reader.iter_messages(log_time_order=False):
            out[channel.topic].append((m.log_time, m.data))
            schemas[channel.topic] = (schema.name, schema.data.decode())
    return out, schemas


def test_a_run_is_served_live_to_viewers_early_late_and_stalled(router, short_profile,
                                                               tmp_path):
    run_id = f'live-{os.getpid()}'
    fly_port, watch_port = _free_port(), _free_port()
    watch = subprocess.Popen([sys.executable, '-m', 'gfbench', 'watch', '--run-id', run_id,
                              '--connect', router, '--foxglove', f'127.0.0.1:{watch_port}'],
                             env=checkout_env(), stderr=subprocess.PIPE, text=True)
    try:
        watcher = connect(watch_port)          # before the run: it waits for it
        fly = Fly(short_profile, tmp_path / 'live.mcap', '--connect', router, '--run-id',
                  run_id, '--foxglove', f'127.0.0.1:{fly_port}')
        early = connect(fly_port)
        stalled = connect(fly_port, stall=True)
        # a viewer that comes when the run is well under way
        wait_until(lambda: len(early.messages['nav/error']) > 200, 240, 'nav errors live')
        late = connect(fly_port)
        code, _, stderr = fly.wait(300)
        assert code == 0, stderr
        assert f"serving it live on ws://127.0.0.1:{fly_port}" in stderr
        assert watch.wait(60) == 0, watch.stderr.read()
    finally:
        watch.kill()
    for name, viewer in (('early', early), ('late', late), ('watcher', watcher)):
        assert viewer.closed.wait(30)           # the server closed with the run
        assert viewer.subprotocol == 'foxglove.sdk.v1'
        # every channel a run can have was there as it connected: none refused to it
        assert viewer.topics == {t for t, _ in run_channels()} and not viewer.statuses, \
            (name, viewer.statuses)
        assert all(viewer.messages[t] for t in SHOWN), \
            f"{name}: {dict((t, len(viewer.messages[t])) for t in SHOWN)}; {viewer.statuses}"
    # the stalled viewer (it subscribed to the IMU's and what came before, then read no
    # more) held nothing back: the run is whole
    assert 'imu' in stalled.topics
    log = read_run(tmp_path / 'live.mcap')
    assert not log.truncated and log.problems == () and log.messages['lost'] == 0
    assert unannounced(tmp_path / 'live.mcap') == set()
    logged, schemas = _logged(tmp_path / 'live.mcap')
    # the late one was told of every channel, and got the run from then on
    assert late.messages['nav/error'][0][0] > early.messages['nav/error'][200][0]
    for viewer in (early, late, watcher):
        advertised = {c['topic']: (c['schemaName'], c['schema']) for c in viewer.channels.values()}
        for topic in SHOWN:
            # one definition of each channel: the log's schema, the log's message bytes
            assert advertised[topic] == schemas[topic]
            in_log = dict(logged[topic])
            if viewer is not watcher:       # the recorder's own messages
                assert all(in_log[t] == data for t, data in viewer.messages[topic]), topic
                continue
            # the watcher derives the channels itself, in blocks its own timing makes;
            # test_foxglove holds the derivation to the same bits whatever the blocks,
            # this end-to-end check to the numbers (a JSON float's last digit aside)
            for t, data in viewer.messages[topic]:
                assert_close(json.loads(data), json.loads(in_log[t]), topic)


def assert_close(got, want, where):
    """JSON values equal but for floats, which agree to 1e-12 relative (1e-9 absolute)."""
    if isinstance(want, dict):
        assert set(got) == set(want), where
        for k in want:
            assert_close(got[k], want[k], f"{where}.{k}")
    elif isinstance(want, list):
        assert len(got) == len(want), where
        for i, (g, w) in enumerate(zip(got, want)):
            assert_close(g, w, f"{where}[{i}]")
    elif isinstance(want, float):
        assert got == pytest.approx(want, rel=1e-12, abs=1e-9), where
    else:
        assert got == want, where


def test_fly_refuses_a_foxglove_port_in_use_before_it_starts(short_profile, tmp_path):
    with socket.create_server(('127.0.0.1', 0)) as taken:
        port = taken.getsockname()[1]
        code, _, stderr = Fly(short_profile, tmp_path / 'x.mcap', '--foxglove',
                              f'127.0.0.1:{port}').wait(120)
    assert code == 2 and f'--foxglove 127.0.0.1:{port}: cannot listen there' in stderr
    assert 'started' not in stderr and not (tmp_path / 'x.mcap').exists()


@pytest.mark.parametrize('text, want', [('8765', ('127.0.0.1', 8765)),
                                        ('0.0.0.0:9000', ('0.0.0.0', 9000)),
                                        ('[::1]:0', ('::1', 0))])
def test_an_address_is_host_and_port(text, want):
    assert address(text) == want


@pytest.mark.parametrize('text', ['', 'host:', 'x:70000', 'a b:1', '-1'])
def test_a_bad_address_names_what_was_expected(text):
    with pytest.raises(ValueError, match=r'expected \[HOST:\]PORT'):
        address(text)


def test_a_stalled_viewer_neither_blocks_the_server_s_writer_nor_its_close():
    server = LiveServer('127.0.0.1', 0)
    schema = {'title': 'test.Blob', 'type': 'object'}
    server.write('imu', schema, [], [])
    viewer = connect(server.port, stall=True)
    wait_until(lambda: 'imu' in viewer.topics, 30, 'the viewer subscribed')
    blob = b'{"x": "' + b'.' * 1000 + b'"}'
    # 100 MB for a viewer whose socket holds a few kB: queued up to the backlog, then
    # dropped; never waited for
    writer = threading.Thread(target=lambda: [server.write('imu', schema, [blob] * 1000,
                                                           list(range(1000)))
                                              for _ in range(100)], daemon=True)
    writer.start()
    writer.join(120)
    assert not writer.is_alive(), "writing to a stalled viewer blocked"
    # foxglove-sdk's stop() waits for ever for a stalled viewer's close frame (measured);
    # close() waits CLOSE_WAIT_S at most
    closing = threading.Thread(target=server.close, daemon=True)
    closing.start()
    closing.join(60)
    assert not closing.is_alive(), "closing the server waited for a stalled viewer"
    viewer.sock.close()
