"""docker-compose.yml and the Dockerfile: the four roles as services of one image. Only the
compose file is checked (`docker compose config`): no docker engine runs in the tests."""
import json
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
ROLES = {'router': 'router', 'bench': 'bench', 'nav': 'nav', 'recorder': 'record'}


def compose_command():
    """`docker compose` or `docker-compose`, whichever client works here; None if neither."""
    candidates = [['docker', 'compose'], ['docker-compose']]
    for cmd in candidates:
        if shutil.which(cmd[0]) and subprocess.run(cmd + ['version'], capture_output=True,
                                                   timeout=30).returncode == 0:
            return cmd
    return None


def test_compose_file_has_four_roles_on_one_image():
    cmd = compose_command()
    if cmd is None:
        pytest.skip("no docker compose client here (neither `docker compose version` nor "
                    "`docker-compose version` works)")
    out = subprocess.run(cmd + ['-f', str(ROOT / 'docker-compose.yml'), 'config',
                                '--format', 'json'], capture_output=True, text=True,
                         timeout=60, cwd=ROOT, check=True).stdout
    services = json.loads(out)['services']
    # exactly the four processes of a run, each started as its gfbench subcommand
    assert set(services) == set(ROLES)
    assert {name: s['command'] for name, s in services.items()} == \
        {name: [cmd_] for name, cmd_ in ROLES.items()}
    # one image for all: built once from the Dockerfile, shared by the others
    assert len({s['image'] for s in services.values()}) == 1
    assert services['router']['build']['args']['BASE_IMAGE'] == 'python:3.11-slim'
    # every client reaches the router by the compose network name, on one run id
    for name in ('bench', 'nav', 'recorder'):
        env = services[name]['environment']
        assert env['GFBENCH_CONNECT'] == 'tcp/router:7447', name
        assert env['GFBENCH_RUN_ID'] == 'compose', name


def test_dockerfile_takes_the_base_image_as_an_argument():
    text = (ROOT / 'Dockerfile').read_text()
    # the base image can be swapped at build time, python:3.11-slim unless told otherwise
    assert 'ARG BASE_IMAGE=python:3.11-slim' in text and 'FROM ${BASE_IMAGE}' in text
    assert 'ENTRYPOINT ["gfbench"]' in text    # the compose commands are gfbench subcommands
