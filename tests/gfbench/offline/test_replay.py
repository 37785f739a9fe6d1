"""gfbench replay: the nav re-run on a log's recorded sensors, into a new log."""
import io
import json

import pytest
from mcap.reader import make_reader

from gfbench.cli.main import main
from gfbench.log.mcapreader import read_messages
from gfbench.log.runlog import LogError, read_run
from gfbench.offline.replay import copied, replay
from gfbench.procs.fly import FlyOptions, fly
from helpers import offline_run, write_log
from nav.config import DEFAULTS_FILE

# the replay's own: the nav's streams, what derives from them, the documents; the inputs,
# their tracks and the truth's poses are copied
NAV_TOPICS = ('nav/state', 'nav/sigma', 'nav/covariance', 'nav/innovation', 'nav/fix',
              'nav/error', 'nav/pose', 'events', 'control', 'bus/summary')
INPUT_TOPICS = ('imu', 'gps', 'truth', 'truth/hil', 'truth/fix', 'gps/fix', 'truth/pose')


@pytest.fixture(scope='module')
def bus_run(short_profile, tmp_path_factory):
    """The MCAP of a whole bus run of the short profile (fly: bench, nav, recorder)."""
    out = tmp_path_factory.mktemp('replay') / 'bus.mcap'
    assert fly(FlyOptions(short_profile.path, out=out, progress=False)).ok
    return out


def messages(path):
    """topic -> [(log time, publish time, sequence, data)] in log time order, and topic ->
    (schema name, schema, message encoding), as the mcap package reads them (CRCs
    checked)."""
    out, channels = {}, {}
    with open(path, 'rb') as f:
        for schema, channel, m in make_reader(f).iter_messages():
            out.setdefault(channel.topic, []).append((m.log_time, m.publish_time, m.sequence,
                                                      m.data))
            channels[channel.topic] = (schema.name, schema.data, channel.message_encoding)
    return out, channels


def test_a_replay_with_nothing_changed_is_the_recorded_run_bit_for_bit(bus_run, tmp_path):
    result = replay(bus_run, tmp_path / 'new.mcap')
    (old, old_channels), (new, new_channels) = messages(bus_run), messages(result.path)
    # the nav applies the bench's order (gps_before) whatever order its inputs come in,
    # and the same inputs make the same doubles: the same messages, times and sequence
    # numbers as the nav process published over the bus; the same derived from them (the
    # truth of every state there before it, as in the recorder); the inputs copied as
    # recorded; the same documents (the nav's end: what it consumed, published, its
    # summary) and bus counts. Only the bus's acks are not the replay's.
    assert set(new) == set(old) - {'ack/nav', 'ack/record'}
    assert set(NAV_TOPICS + INPUT_TOPICS) <= set(new)
    for topic in new:
        assert new[topic] == old[topic], topic
        assert new_channels[topic] == old_channels[topic], topic
    assert not any(map(copied, NAV_TOPICS)) and all(map(copied, INPUT_TOPICS))
    assert not result.truncated and not result.problems


def test_a_replay_with_another_filter_runs_that_filter(bus_run, tmp_path):
    result = replay(bus_run, tmp_path / 'paper.mcap', mode='paper')
    old, new = read_run(bus_run), read_run(result.path)
    # the same inputs through the other mode's filter: the truth is the same, the nav is
    # not (paper mode lacks the lateral-velocity aiding, so its states differ from the first
    # fused fix on), and the new log says which filter made it
    assert new.truth.tobytes() == old.truth.tobytes()
    assert new.meta['filter'] == 'paper' and old.meta['filter'] == 'fixed-wing'
    assert len(new.states) == len(old.states)
    assert new.states.tobytes() != old.states.tobytes()


def test_a_replay_takes_another_nav_config(bus_run, tmp_path):
    text = DEFAULTS_FILE.read_text()
    line = 'lateral_velocity_sigma_mps = 0.06'
    assert line in text
    same, slip = tmp_path / 'same.toml', tmp_path / 'slip.toml'
    same.write_text(text)
    slip.write_text(text.replace(line, 'lateral_velocity_sigma_mps = 0.30'))
    old = read_run(bus_run).states.tobytes()
    # a copy of the defaults is the defaults: the recorded output; a larger sideslip sigma
    # changes the lateral aiding's R from the alignment's end, and so the gains and the states
    assert read_run(replay(bus_run, tmp_path / 'a.mcap', config_file=same).path) \
        .states.tobytes() == old
    assert read_run(replay(bus_run, tmp_path / 'b.mcap', config_file=slip).path) \
        .states.tobytes() != old


def cut_after_every_stream(path, streams=('imu', 'gps', 'truth'), imu_ahead=False):
    """Where to cut a log so that every stream has a chunk before the cut, some IMU chunk
    comes after it, and the tail is corrupt (imu_ahead: and IMU samples before the cut
    need a fix that is after it): the recorder's chunks (one group of channels each, closed
    by size or by time) fall differently in every run, so a fixed fraction of the file may
    hold no GPS, or all of the IMU."""
    data = path.read_bytes()
    summary = make_reader(io.BytesIO(data)).get_summary()
    topic = {c.id: c.topic for c in summary.channels.values()}
    chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    holds = [{topic[cid] for cid in c.message_index_offsets} for c in chunks]
    for i, c in enumerate(chunks):
        # 10 bytes into the record after this chunk's message indexes
        cut = c.chunk_start_offset + c.chunk_length + c.message_index_length + 10
        if set(streams) <= set().union(*holds[:i + 1]) and \
                any('imu' in h for h in holds[i + 1:]) and not (imu_ahead and fixes_whole(
                    read_messages(data[:cut], ('imu', 'gps')))):
            return cut
    raise AssertionError(f"{path}: no chunk has all of {streams} before it and IMU after"
                         + (", with IMU samples ahead of the fixes" if imu_ahead else ""))


def fixes_whole(contents):
    """Whether every IMU sample read has the fixes it needs (its gps_before) read too."""
    return json.loads(contents.data['imu'][-1])['gps_before'] <= len(contents.data['gps'])


def test_a_truncated_log_is_replayed_as_far_as_it_goes(bus_run, tmp_path):
    cut = tmp_path / 'cut.mcap'
    cut.write_bytes(bus_run.read_bytes()[:cut_after_every_stream(bus_run, imu_ahead=True)])
    result = replay(cut, tmp_path / 'from-cut.mcap')
    assert result.truncated and any('read as far as it goes' in p for p in result.problems)
    old, new = read_run(bus_run), read_run(result.path)
    # the nav's output depends only on the samples before it: the replay of the first part
    # of the inputs is the first part of the recorded output, bit for bit
    assert 0 < len(new.states) < len(old.states)
    assert new.states.tobytes() == old.states[:len(new.states)].tobytes()
    # what the cut log holds of the copied channels is in the new log as it was: all of
    # it, IMU samples that need a fix beyond the last one included (the nav has none)
    readable = read_messages(cut.read_bytes(), copied, copied, copied)
    new_messages, _ = messages(result.path)
    for topic, datas in readable.data.items():
        assert [m[3] for m in new_messages.get(topic, [])] == \
            [d for _, d in sorted(zip(readable.log_times[topic], datas),
                                  key=lambda m: m[0])], topic
    assert not fixes_whole(readable)
    assert new.messages['nav']['streams']['imu']['received'] < len(readable.data['imu'])


def test_what_cannot_be_replayed_is_refused_naming_the_file(tmp_path):
    junk = tmp_path / 'junk.mcap'
    junk.write_bytes(b'not an mcap file at all')
    with pytest.raises(LogError, match=r'junk\.mcap: not an MCAP file'):
        replay(junk)
    # a log without its IMU frames (write_log leaves them out, as the scorer needs none)
    run, res, _ = offline_run()
    no_imu = tmp_path / 'no-imu.mcap'
    write_log(no_imu, run, res, 'fixed-wing')
    with pytest.raises(LogError, match=r'no-imu\.mcap: no IMU samples of the gf INS in the log'):
        replay(no_imu)


def test_the_command_scores_the_new_log(bus_run, tmp_path, capsys):
    assert main(['replay', str(bus_run), '-o', str(tmp_path) + '/', '--json']) == 0
    doc = json.loads(capsys.readouterr().out)
    # the new log is scored like any run: with nothing changed, the recorded run's score
    assert doc['rms'] == json.loads(_score_json(bus_run, capsys))['rms']
    assert doc['path'].startswith(str(tmp_path))
    assert main(['replay', str(tmp_path / 'absent.mcap')]) == 2      # an input error


def _score_json(path, capsys):
    assert main(['score', str(path), '--json']) == 0
    return capsys.readouterr().out
