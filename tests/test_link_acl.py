"""deploy/zenoh over real mutual TLS: only the ground station's certificate may submit goals.

A router session loads ``router.json5``, the robot runs ``link serve --config robot.json5`` as a
child process, and two clients use ``ground.json5``: one with the ground-station certificate,
one (an intruder) with the robot's own certificate. Certs come from ``make_certs.sh``.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest
from link_support import PREFIX, ROBOT, goal, make_key

from ugv_stack.bridge.ground_link import GroundClient
from ugv_stack.bridge.keys import LinkKeys
from ugv_stack.bridge.link_process import OnboardProcess, free_port
from ugv_stack.bridge.zenoh_session import make_config, open_session
from ugv_stack.goals.signing import Signer, load_key

DEPLOY = Path(__file__).resolve().parent.parent / "deploy" / "zenoh"
pytestmark = [
    pytest.mark.network,
    pytest.mark.skipif(
        shutil.which("openssl") is None, reason="needs openssl to make certificates"
    ),
]


def _conf(tmp: Path, certs: Path, name: str, port: int, cert: str | None = None) -> Path:
    text = (DEPLOY / f"{name}.json5").read_text().replace("/etc/ugv-stack/zenoh/", f"{certs}/")
    text = text.replace("tls/router.farm.lan:7447", f"tls/localhost:{port}")
    text = text.replace("tls/0.0.0.0:7447", f"tls/127.0.0.1:{port}")
    if cert:
        text = text.replace("ground-cert.pem", f"{cert}-cert.pem").replace(
            "ground-key.pem", f"{cert}-key.pem"
        )
    path = tmp / f"{name}-{cert or 'own'}.json5"
    path.write_text(text)
    return path


def test_only_the_ground_station_may_submit_goals(tmp_path):
    certs = tmp_path / "certs"
    subprocess.run(
        [str(DEPLOY / "make_certs.sh"), str(certs), "localhost", ROBOT],
        check=True,
        capture_output=True,
        timeout=30,
    )
    port = free_port()
    key = make_key(tmp_path)
    router = open_session(make_config(config_file=_conf(tmp_path, certs, "router", port)))
    robot = OnboardProcess(robot=ROBOT, db=tmp_path / "q.db", key=key, port=free_port(),
                           extra_args=("--config", str(_conf(tmp_path, certs, "robot", port))))  # fmt: skip
    sessions = []
    try:
        robot.start()
        keys, signer = LinkKeys(ROBOT, PREFIX), Signer(load_key(key), ROBOT)
        clients = {}
        for who, cert in (("ground", None), ("intruder", ROBOT)):
            s = open_session(make_config(config_file=_conf(tmp_path, certs, "ground", port, cert)))
            sessions.append(s)
            clients[who] = GroundClient(s, keys, signer, timeout_s=1.0)
        ground, intruder = clients["ground"], clients["intruder"]
        assert ground.wait_alive(10.0)
        ack = ground.send([goal()])[0]
        assert ack.accepted and ack.state == "queued"
        assert len(ground.history(0)) == 1
        # Same valid signature, but the router refuses the query from a robot certificate.
        bad = intruder.send([goal()], retries=0)[0]
        assert not bad.accepted and bad.reason == "timeout"
        assert not intruder.robot_alive(0.5)
        assert robot.alive()
    finally:
        for s in sessions:
            s.close()
        rc = robot.stop()
        router.close()
    assert rc == 0
    import sqlite3

    with sqlite3.connect(tmp_path / "q.db") as con:
        assert con.execute("SELECT COUNT(*) FROM goals").fetchone()[0] == 1
