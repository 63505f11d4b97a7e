"""The backend registry: built-in names, our own entry points, and a third-party distribution.

The third party is a real distribution created under ``tmp_path``: a package and a ``.dist-info``
directory with ``METADATA`` and ``entry_points.txt``, put on ``sys.path``, where
``importlib.metadata`` finds it like any installed distribution.
"""

from __future__ import annotations

import asyncio
import logging
import subprocess
import sys
import textwrap
from importlib.metadata import entry_points
from pathlib import Path

import numpy as np
import pytest

import sim.backend
from drivers import registry
from drivers.base import Arm, LifecycleState
from drivers.clock import VirtualClock
from drivers.errors import BackendImportError, BackendNotFoundError

PLUGIN = "acme_contour_drivers"

PLUGIN_SOURCE = '''
"""A third party's arm: one joint that integrates its commanded velocity on a virtual clock."""
import numpy as np
from drivers.base import Arm, ArmCapabilities, JointState

class AcmeArm(Arm):
    def __init__(self, *, clock, timeout=1.0):
        super().__init__(clock=clock, timeout=timeout)
        self.q, self.qdot, self.t = 0.0, 0.0, clock.now()

    @property
    def capabilities(self):
        return ArmCapabilities(1, [1.0], [-3.0], [3.0], feedback_rate=50.0, command_timeout=None)

    async def _on_configure(self):
        pass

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
        self.qdot = float(qdot[0])

class NotADriver:
    pass
'''

ENTRY_POINTS = f"""
[contourservo.drivers]
acme.arm = {PLUGIN}:AcmeArm
notadriver.frame_grabber = {PLUGIN}:NotADriver
missing.arm = {PLUGIN}:NoSuchClass
broken.arm = {PLUGIN}_broken:BrokenArm
pybullet.arm = {PLUGIN}:AcmeArm
nodot = {PLUGIN}:AcmeArm
acme.gripper = {PLUGIN}:AcmeArm
"""


@pytest.fixture
def third_party(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    """Install the ``acme-contour-drivers`` distribution under ``tmp_path`` for one test."""
    (tmp_path / f"{PLUGIN}.py").write_text(PLUGIN_SOURCE)
    (tmp_path / f"{PLUGIN}_broken.py").write_text("raise ImportError('libacme.so.3: cannot open shared object file')\n")
    info = tmp_path / "acme_contour_drivers-1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: acme-contour-drivers\nVersion: 1.0\n")
    (info / "entry_points.txt").write_text(textwrap.dedent(ENTRY_POINTS))
    monkeypatch.syspath_prepend(str(tmp_path))
    yield tmp_path
    for name in (PLUGIN, f"{PLUGIN}_broken"):
        sys.modules.pop(name, None)


def test_builtin_backend_is_found_by_name() -> None:
    assert registry.get_frame_grabber_class("pybullet") is sim.backend.PyBulletFrameGrabber
    assert registry.get_arm_class("pybullet") is sim.backend.PyBulletArm
    assert registry.available()["pybullet"] == ("frame_grabber", "arm")


def test_our_own_distribution_registers_every_built_in_backend_as_an_entry_point() -> None:
    ours = {ep.name: ep for ep in entry_points(group=registry.ENTRY_POINT_GROUP) if ep.dist.name == "contourservo"}
    builtin = {f"{name}.{role}" for name, roles in registry.BUILTIN_BACKENDS.items() for role in roles}
    assert set(ours) == builtin and {"pybullet.arm", "vme.frame_grabber", "can.arm"} <= builtin
    for name, roles in registry.BUILTIN_BACKENDS.items():
        if "arm" in roles:
            assert ours[f"{name}.arm"].load() is registry.get_arm_class(name)
        if "frame_grabber" in roles:
            assert ours[f"{name}.frame_grabber"].load() is registry.get_frame_grabber_class(name)


def test_unknown_names_and_missing_roles_are_lookup_errors(third_party: Path) -> None:
    with pytest.raises(BackendNotFoundError, match="pybullet") as info:
        registry.get_arm_class("pybulet")
    assert isinstance(info.value, LookupError)
    with pytest.raises(BackendNotFoundError):
        registry.get_frame_grabber_class("acme")  # acme only provides an arm


def test_a_third_party_backend_is_found_and_works_end_to_end(third_party: Path) -> None:
    cls = registry.get_arm_class("acme")
    assert issubclass(cls, Arm) and cls.__module__ == PLUGIN
    assert registry.available()["acme"] == ("arm",)

    async def scenario(arm: Arm, clock: VirtualClock) -> float:
        await arm.configure()
        await arm.activate()
        await arm.command_velocities([0.5])
        await clock.sleep_until(2.0)
        state = await arm.read_state()
        await arm.aclose()
        return float(state.position[0])

    clock = VirtualClock()
    arm = cls(clock=clock)
    q = asyncio.run(scenario(arm, clock))
    np.testing.assert_allclose(q, 1.0, rtol=1e-12)  # 0.5 rad/s for 2 s of virtual time
    assert arm.state is LifecycleState.CLOSED


def test_a_backend_that_fails_to_import_is_a_typed_error_chained_to_the_cause(third_party: Path) -> None:
    with pytest.raises(BackendImportError, match="libacme") as info:
        registry.get_arm_class("broken")
    assert isinstance(info.value, ImportError)
    assert isinstance(info.value.__cause__, ImportError)
    with pytest.raises(BackendImportError) as info:
        registry.get_arm_class("missing")
    assert isinstance(info.value.__cause__, AttributeError)
    with pytest.raises(BackendImportError, match="not a subclass of FrameGrabber"):
        registry.get_frame_grabber_class("notadriver")
    assert "broken" in registry.available()  # listing imports nothing, so a broken backend is still listed


def test_builtins_win_a_name_clash_and_malformed_entry_points_are_ignored(
    third_party: Path, caplog: pytest.LogCaptureFixture
) -> None:
    with caplog.at_level(logging.WARNING, logger=registry.__name__):
        names = registry.available()
        assert registry.get_arm_class("pybullet") is sim.backend.PyBulletArm
    assert "nodot" not in names and "gripper" not in str(names)
    messages = " ".join(r.getMessage() for r in caplog.records)
    assert "clashes with the built-in sim.backend:PyBulletArm" in messages and "'nodot'" in messages and "'acme.gripper'" in messages


def test_listing_and_importing_the_registry_imports_no_backend() -> None:
    code = (
        "import sys, drivers.registry as r\n"
        "names = r.available()\n"
        "assert 'pybullet' in names, names\n"
        "assert 'sim.backend' not in sys.modules and 'pybullet' not in sys.modules, 'a backend was imported'\n"
        "r.get_arm_class('pybullet')\n"
        "assert 'sim.backend' in sys.modules\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr

