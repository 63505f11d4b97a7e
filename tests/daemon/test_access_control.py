"""zenoh's authentication and access control in front of contourd: the shipped example, with its
dictionary and port swapped for the test's, allows operators to command, viewers only to read, and
nobody else in."""

from __future__ import annotations

import json
import re
from pathlib import Path

from tests.daemonproc import contourctl, contourd, free_port

DEPLOY = Path(__file__).parents[2] / "deploy"


def _json5_with(text: str, **replace: str) -> str:
    for old, new in replace.items():
        assert old in text, old
        text = text.replace(old, new)
    return text


def _client(tmp_path: Path, label: str, user: str, password: str, port: int) -> Path:
    text = _json5_with((DEPLOY / "contourctl-operator.json5").read_text(), **{
        '"operator"': json.dumps(user), '"change-me-too"': json.dumps(password),
        "tcp/127.0.0.1:7447": f"tcp/127.0.0.1:{port}"})
    path = tmp_path / f"{label}.json5"
    path.write_text(text)
    return path


def test_only_operators_may_command_viewers_may_read_strangers_get_nothing(tmp_path: Path) -> None:
    port = free_port()
    credentials = tmp_path / "credentials.txt"
    credentials.write_text("operator:op-secret\nviewer:view-secret\n")
    daemon_config = tmp_path / "zenoh.json5"
    daemon_config.write_text(_json5_with((DEPLOY / "zenoh-acl.json5").read_text(), **{
        "/etc/contourservo/credentials.txt": str(credentials), "tcp/127.0.0.1:7447": f"tcp/127.0.0.1:{port}"}))
    operator = _client(tmp_path, "operator", "operator", "op-secret", port)
    viewer = _client(tmp_path, "viewer", "viewer", "view-secret", port)
    impostor = _client(tmp_path, "impostor", "operator", "guessed", port)
    with contourd(tmp_path, "--zenoh-config", str(daemon_config), port=port, speed=1) as daemon:
        def ctl(config: Path | None, *args: str):
            flags = ["--zenoh-config", str(config)] if config else ["--connect", daemon.endpoint]
            return contourctl(*flags, "--robot", daemon.robot, "--timeout", "2", *args, timeout=60)

        assert ctl(operator, "status").returncode == 0
        denied = ctl(viewer, "teach", "stolen")
        assert denied.returncode == 3, denied.stderr  # the ACL drops the query: no reply, no error
        watched = ctl(viewer, "--json", "watch", "--count", "3")
        assert watched.returncode == 0 and len(watched.stdout.splitlines()) == 3  # but the state flows
        assert ctl(viewer, "robots").stdout.split() == [daemon.robot]
        for stranger in (impostor, None):
            refused = ctl(stranger, "status")
            assert refused.returncode == 3 and "contourctl:" in refused.stderr
        status = json.loads(ctl(operator, "--json", "status").stdout)["data"]
        assert status["templates"] == [] and status["state"]["phase"] == "idle"  # the viewer changed nothing
        assert ctl(operator, "teach", "mine", "--wait").returncode == 0
        assert ctl(operator, "templates").stdout.split() == ["mine"]
    log = (tmp_path / f"contourd-{daemon.robot}.log").read_text()
    assert re.search(r"zenoh configured by .*zenoh\.json5", log)
