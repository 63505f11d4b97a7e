"""``python -m drivers.conformance`` as a third party runs it: a subprocess that finds backends by
registry name, prints one line per check and exits 0, 1 (a check failed) or 2 (no backends).

The third party is a real distribution under ``tmp_path`` (a module and a ``.dist-info`` with its
entry points, on ``PYTHONPATH``): a one-joint arm whose ``sign`` option can make it move the wrong
way, and a hook factory registered in ``contourservo.conformance`` that explains its missing hooks.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from tests.videos import write_disc_video

PLUGIN_SOURCE = '''
"""A third party's arm: one joint integrating its commanded velocity (times ``sign``) on the clock."""
from drivers.base import Arm, ArmCapabilities, JointState
from drivers.conformance.checks import Hooks

class AcmeArm(Arm):
    def __init__(self, *, clock, sign=1.0, timeout=1.0):
        super().__init__(clock=clock, timeout=timeout)
        self.sign = float(sign)
        self.q, self.qdot, self.t = 0.0, 0.0, clock.now()

    @property
    def capabilities(self):
        return ArmCapabilities(1, [1.0], [-3.0], [3.0], feedback_rate=100.0, command_timeout=None)

    async def _on_configure(self):
        self._catch_up()

    def _on_close(self):
        self.qdot = 0.0

    def _catch_up(self):
        now = self.clock.now()
        self.q += self.qdot * (now - self.t)
        self.t = now

    async def _read_state(self):
        self._catch_up()
        return JointState([self.q], [self.qdot], self.t)

    async def _command_velocities(self, qdot):
        self._catch_up()
        self.qdot = self.sign * float(qdot[0])

def hooks(subject):
    return Hooks(absent={"cut_link": "acme arms are simulated in memory"})
'''

ENTRY_POINTS = """
[contourservo.drivers]
acme.arm = acme_arm:AcmeArm

[contourservo.conformance]
acme = acme_arm:hooks
"""


@pytest.fixture
def env(tmp_path: Path) -> dict[str, str]:
    (tmp_path / "acme_arm.py").write_text(PLUGIN_SOURCE)
    info = tmp_path / "acme_arm-1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: acme-arm\nVersion: 1.0\n")
    (info / "entry_points.txt").write_text(textwrap.dedent(ENTRY_POINTS))
    root = Path(__file__).resolve().parents[2]
    return {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), str(root)])}


def conformance(env: dict[str, str], *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "drivers.conformance", *args], env=env, capture_output=True,
                          text=True, timeout=120, check=False)


def lines(out: str) -> dict[str, str]:
    """Check name -> its line, of the lines that name a check."""
    return {line.split()[1]: line for line in out.splitlines() if line.split()[:1] in (["PASS"], ["FAIL"], ["SKIP"])}


def test_a_third_party_arm_passes_and_its_hooks_explain_the_skip(env: dict[str, str]) -> None:
    run = conformance(env, "--arm", "acme")
    assert run.returncode == 0, run.stdout + run.stderr
    got = lines(run.stdout)
    assert len(got) == 19
    assert got["arm.motion"].startswith("PASS")
    assert got["arm.stuck_link"].endswith("no cut_link hook: acme arms are simulated in memory")
    assert got["arm.watchdog"].endswith("the arm declares no command watchdog (command_timeout None)")
    assert got["frame_grabber.frames"].endswith("no frame_grabber under test")
    assert run.stdout.splitlines()[-1] == "8 passed, 0 failed, 11 skipped"


def test_a_wrong_sign_given_as_an_option_fails_the_motion_check_and_the_run(env: dict[str, str]) -> None:
    run = conformance(env, "--arm", "acme", "--option", "sign=-1", "--only", "arm.motion", "--only", "arm.hold")
    assert run.returncode == 1, run.stdout + run.stderr
    got = lines(run.stdout)
    assert set(got) == {"arm.motion", "arm.hold"}
    assert got["arm.motion"].startswith("FAIL arm.motion")
    assert "commanded +0.200 rad/s moved -0.1" in got["arm.motion"] and "(wrong sign)" in got["arm.motion"]
    assert got["arm.hold"].startswith("PASS")


def test_pybullet_and_opencv_by_name(env: dict[str, str], tmp_path: Path) -> None:
    run = conformance(env, "--frame-grabber", "pybullet", "--arm", "pybullet", "--option", "object=panel")
    assert run.returncode == 0, run.stdout + run.stderr
    assert run.stdout.splitlines()[-1] == "17 passed, 0 failed, 2 skipped"
    assert lines(run.stdout)["frame_grabber.no_object"].startswith("PASS")  # the registered hook hides the object
    video = tmp_path / "disc.avi"
    write_disc_video(video)
    run = conformance(env, "--frame-grabber", "opencv", "--option", f"source={video}", "--option", "loop=true")
    assert run.returncode == 0, run.stdout + run.stderr
    assert run.stdout.splitlines()[-1] == "7 passed, 0 failed, 12 skipped"


def test_an_unknown_backend_or_option_exits_2(env: dict[str, str]) -> None:
    run = conformance(env, "--arm", "acmee")
    assert run.returncode == 2 and "no arm backend named 'acmee'" in run.stderr
    run = conformance(env, "--arm", "acme", "--option", "speed=3")
    assert run.returncode == 2 and "speed" in run.stderr
