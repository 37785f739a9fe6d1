"""`gfbench mavlink-bridge`: a run's MAVLink frames to a UDP peer on loopback."""
import argparse
import socket
import time

import numpy as np
import pytest

from bus_fixtures import client, router  # noqa: F401
from gfbench import control
from gfbench.bus import RunKeys, declare_publisher
from gfbench.mavbridge import Bridge, udp_address
from gfbench.wire import FrameDecoder, Link, imu_message, message_id


@pytest.fixture
def udp_peer():
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(('127.0.0.1', 0))
    sock.settimeout(2.0)
    yield sock
    sock.close()


def test_bridge_relays_frames_of_its_run_only(router, udp_peer):
    keys, other = RunKeys('bridge-a'), RunKeys('bridge-b')
    with client(router) as bridge_session, client(router) as pub_session:
        bridge = Bridge(bridge_session, keys, udp_peer.getsockname(), streams=('imu',))
        time.sleep(0.3)         # the subscription reaches the router
        link = Link()
        frames = [link.frame(imu_message(k, 0.01 * k, np.full(6, 0.5 * k), 0)) for k in range(3)]
        imu = declare_publisher(pub_session, keys.stream('imu'))
        # not relayed: another run's frame, a stream not asked for, a JSON document
        declare_publisher(pub_session, other.stream('imu')).put(frames[0])
        declare_publisher(pub_session, keys.stream('gps')).put(frames[0])
        declare_publisher(pub_session, keys.control).put(control.encode(
            control.error_document('bench', keys.run_id, 'not MAVLink')))
        for f in frames:
            imu.put(f)
        got = [udp_peer.recv(1024) for _ in frames]
        udp_peer.settimeout(0.5)
        with pytest.raises(socket.timeout):    # nothing else came: only this run's imu frames
            udp_peer.recv(1024)
        bridge.close()
    # one datagram per frame, byte for byte, in publication order: any MAVLink parser reads it
    assert got == frames
    msg = FrameDecoder().decode(got[2], message_id('GF_IMU'))
    assert msg.seq == 2 and msg.accel[0] == pytest.approx(1.0)
    assert bridge.sent == {'imu': 3}


def test_udp_address_is_checked():
    assert udp_address('127.0.0.1:14550') == ('127.0.0.1', 14550)
    for bad in ('14550', '127.0.0.1:', 'host:0', 'host:port'):   # a usable HOST:PORT only
        with pytest.raises(argparse.ArgumentTypeError, match='HOST:PORT'):
            udp_address(bad)
