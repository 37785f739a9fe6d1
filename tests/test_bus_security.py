"""Router security from zenoh's own configuration file (--config): user/password
authentication and access control by key expression. Loopback only, free ports."""
import json
import threading
import time

import pytest

from gfbench import router as router_proc
from gfbench.bus import BusConfig, BusError, free_local_endpoint, open_session

USERS = {'alice': 'alice-pw', 'bob': 'bob-pw'}


def write_configs(tmp_path, access_control=None):
    """The router's config (a dictionary of users, optional access control) and one client
    config per user; their paths."""
    dictionary = tmp_path / 'users.txt'
    dictionary.write_text(''.join(f'{u}:{p}\n' for u, p in USERS.items()))
    router_doc = {'transport': {'auth': {'usrpwd': {'dictionary_file': str(dictionary)}}}}
    if access_control:
        router_doc['access_control'] = access_control
    (tmp_path / 'router.json5').write_text(json.dumps(router_doc))
    for user, password in USERS.items():
        doc = {'transport': {'auth': {'usrpwd': {'user': user, 'password': password}}}}
        (tmp_path / f'{user}.json5').write_text(json.dumps(doc))
    (tmp_path / 'mallory.json5').write_text(json.dumps(
        {'transport': {'auth': {'usrpwd': {'user': 'alice', 'password': 'guess'}}}}))
    return tmp_path / 'router.json5'


def client(endpoint, config):
    return open_session(BusConfig(connect=(endpoint,), config_file=str(config)))


@pytest.fixture
def secured_router(tmp_path):
    """`gfbench router --config` (router.serve) in a thread; its endpoint."""
    endpoint, stop = free_local_endpoint(), threading.Event()
    t = threading.Thread(target=router_proc.serve,
                         args=((endpoint,), stop, str(write_configs(tmp_path))), daemon=True)
    t.start()
    time.sleep(0.5)     # serve() has opened its session by then (it takes milliseconds)
    yield endpoint
    stop.set()
    t.join(5)


def test_router_admits_the_right_password_only(secured_router, tmp_path):
    with client(secured_router, tmp_path / 'alice.json5'):
        pass            # the dictionary's user and password: the session opens
    # a wrong password is refused at once: zenoh.open fails, and we say so as a BusError
    with pytest.raises(BusError, match='cannot join'):
        client(secured_router, tmp_path / 'mallory.json5')
    # no credentials at all: refused too (the router requires authentication)
    with pytest.raises(BusError, match='cannot join'):
        open_session(BusConfig(connect=(secured_router,)))


def test_a_missing_config_file_is_named():
    # a typo in --config is reported with the file, not as a failure to join the bus
    with pytest.raises(BusError, match='no-such.json5'):
        BusConfig(config_file='/nonexistent/no-such.json5').zenoh_config()


def run_rule(run_id):
    return {'id': run_id, 'messages': ['put', 'declare_subscriber'],
            'flows': ['ingress', 'egress'], 'permission': 'allow',
            'key_exprs': [f'gfbench/{run_id}/**']}


def test_access_control_keeps_a_client_out_of_another_runs_keys(tmp_path):
    # alice may write run-a only, bob run-b only; everything else is denied
    acl = {'enabled': True, 'default_permission': 'deny',
           'rules': [run_rule('run-a'), run_rule('run-b')],
           'subjects': [{'id': u, 'usernames': [u]} for u in USERS],
           'policies': [{'rules': ['run-a'], 'subjects': ['alice']},
                        {'rules': ['run-b'], 'subjects': ['bob']}]}
    config = write_configs(tmp_path, acl)
    endpoint = free_local_endpoint()
    seen = []
    with open_session(BusConfig(mode='router', connect=(), listen=(endpoint,),
                                config_file=str(config))) as router:
        sub = router.declare_subscriber(      # noqa: F841 (kept alive to the end)
            'gfbench/**', lambda s: seen.append((str(s.key_expr), s.payload.to_bytes())))
        with client(endpoint, tmp_path / 'alice.json5') as alice, \
                client(endpoint, tmp_path / 'bob.json5') as bob:
            time.sleep(0.3)
            alice.put('gfbench/run-a/imu', b'alice in run-a')
            bob.put('gfbench/run-a/imu', b'bob in run-a')
            bob.put('gfbench/run-b/imu', b'bob in run-b')
            time.sleep(1.0)     # round trips take ~100 us: anything let through is here by now
    # bob's put into run-a never reached the router's subscriber; both allowed puts did
    # (so the silence is the rule's doing, not a dead connection)
    assert sorted(seen) == [('gfbench/run-a/imu', b'alice in run-a'),
                            ('gfbench/run-b/imu', b'bob in run-b')]
