"""The daemon's service on the simulated world, in one process: the one way to run it in process.

Scenarios, the fault table, the fuzz targets and the tests all build the daemon here, and command
it with the requests ``contourctl`` sends (:meth:`ServiceRig.send`, through
:meth:`~daemon.service.Service.submit`, as zenoh delivers them), so every figure they report is a
figure of the loop ``contourd`` runs: its safety gate, I/O budget, stale-camera check and phase
table included. The service is built by :func:`daemon.contourd.build_service` from a
:class:`~protocol.config.DaemonConfig`, the same file ``contourd`` reads; the rig only adds what
the world decides: the named configurations ``view0``, ``view1``, ... of the views it placed the
object for, the arm's model where the backend declares none, and a scratch data directory.

Time is the world's lockstep virtual clock (or, with ``speed``, paced to the wall): the loop and
whoever awaits the rig share one asyncio loop, and the loop's cycle moves time.
"""

from __future__ import annotations

import asyncio
import json
import tempfile
from collections.abc import AsyncIterator, Callable, Sequence
from contextlib import AsyncExitStack, asynccontextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from daemon.activities import Inline
from daemon.bus import Bus
from daemon.contourd import build_service, view_options
from daemon.control.estimator import PlaneEstimate
from daemon.control.kinematics import default_urdf_path
from daemon.recording import Recorder
from daemon.service import Outputs, Service
from drivers.base import Arm, bring_up
from protocol import messages as m
from protocol.config import DaemonConfig
from protocol.frames import inv_transform
from protocol.messages import Phase
from sim.backend import SimRig
from sim.can.rig import lockstep_can_arm
from sim.vme.rig import VmeBoards, VmeSettings
from sim.world import World, WorldConfig

FloatArray = NDArray[np.float64]

FRAME_GRABBERS = ("pybullet", "vme")
"""Frame grabbers the rig can put around its world: ``vme`` is the emulated board on lockstep virtual lines."""

ARMS = FRAME_GRABBERS + ("can",)
"""Arms: ``can`` drives the world's joints through emulated CiA 402 drives on a lockstep virtual bus."""

ENDED = frozenset({Phase.IDLE, Phase.HOLDING, Phase.LOST, Phase.FAULT, Phase.ESTOP})
"""Phases a chain of steps ends in: done (idle, holding), or stopped (lost, fault, estop)."""


@dataclass
class ServiceRig:
    """A running service, its world, and everything it published."""

    service: Service
    world: World
    backend: Any = None
    """The VME boards or the CAN drives behind the drivers, if any."""
    recording: Path | None = None
    states: list[m.State] = field(default_factory=list)
    events: list[m.Event] = field(default_factory=list)
    peak_command: FloatArray = field(default_factory=lambda: np.zeros(0))
    """The largest |joint rate| (rad/s) of each joint among the commands the arm driver took."""
    scratch: dict[str, Any] = field(default_factory=dict)
    """What an injected fault keeps to undo itself."""
    on_state: list[Callable[[m.State], None]] = field(default_factory=list)
    on_event: list[Callable[[m.Event], None]] = field(default_factory=list)
    """Called in the cycle that published, with the world as it is then (appending one adds a listener)."""

    @property
    def clock(self) -> Any:
        return self.service.clock

    async def send(self, verb: str, body: dict[str, Any] | bytes | None = None, timeout: float = 60.0) -> m.Reply:
        """The request as ``contourctl`` sends it and zenoh delivers it: applied at the next cycle; its reply."""
        payload = body if isinstance(body, bytes) else json.dumps(body or {}).encode()
        reply = self.service.submit(verb, payload)
        return await asyncio.wait_for(reply, timeout) if isinstance(reply, asyncio.Future) else reply

    async def until(self, condition: Callable[[], bool], cycles: int) -> bool:
        """Whether ``condition`` holds within ``cycles`` cycles of the loop."""
        start = self.service.cycle_index
        paced = self.clock.wall_time(self.clock.now()) is not None
        while not condition():
            if self.service.cycle_index - start >= cycles:
                return False
            await asyncio.sleep(0.001 if paced else 0)
        return True

    async def run_chain(self, verb: str, body: dict[str, Any] | None = None, cycles: int = 10_000) -> m.Reply:
        """Send a command that starts a chain of steps and wait for it to end (:data:`ENDED`);
        the reply, or the refusal."""
        reply = await self.send(verb, body)
        if reply.ok:
            await self.until(lambda: self.service.phase in ENDED, cycles)
        return reply

    def phases(self) -> list[str]:
        """The daemon's phases in the order it went through them, starting from idle."""
        return [Phase.IDLE.value] + [e.phase.value for e in self.events if e.kind in ("transition", "fault")
                                     and e.previous is not None and e.previous is not e.phase]

    def oTc(self) -> FloatArray:
        """Ground truth: the camera's pose in the object's frame."""
        return inv_transform(self.world.object_pose()) @ self.world.camera_pose()

    def arm_speed(self) -> float:
        """The fastest joint's speed (rad/s), from PyBullet."""
        return float(np.max(np.abs(self.world.joint_velocities())))


@asynccontextmanager
async def service_rig(config: DaemonConfig, views: Sequence[FloatArray], *, at: int = 0,
                      world: WorldConfig = WorldConfig(), frame_grabber: str = "pybullet", arm: str = "pybullet",
                      vme: VmeSettings | None = None, can_drop_rate: float = 0.0, speed: float | None = None,
                      hand_eye: FloatArray | None = None, calibrated: Callable[[PlaneEstimate], PlaneEstimate] | None
                      = None, record: Path | None = None, zenoh: bool = False, data_dir: Path | None = None,
                      run: bool = True) -> AsyncIterator[ServiceRig]:
    """The service of ``config`` on a world whose object is placed so every view (``oTc``) is
    reachable, the arm at view ``at``, its loop running (unless ``run`` is False: then only its
    command handler serves).

    ``hand_eye`` replaces the camera mount the controller believes (the scenarios' hand-eye error);
    ``calibrated`` spoils a calibration (see :class:`~daemon.service.Service`); ``record`` writes an
    MCAP recording of state and events; ``zenoh`` opens the configuration's zenoh session too.
    """
    for kind, name, known in (("frame grabber", frame_grabber, FRAME_GRABBERS), ("arm", arm, ARMS)):
        if name not in known:
            raise ValueError(f"unknown {kind} backend {name!r} for a simulated run; available: {', '.join(known)}")
    async with AsyncExitStack() as stack:
        sim = SimRig(world, speed=speed)
        stack.push_async_callback(sim.aclose)  # last: after whatever drives its world
        sim.world.place_object_for(list(views))
        sim.world.reset_joints(sim.world.placement_joints[at])
        grabber, arm_driver, backend = sim.grabber, sim.arm, None
        if "vme" in (frame_grabber, arm):
            settings = replace(vme or VmeSettings(), control_points=config.vision.control_points)
            backend = stack.enter_context(VmeBoards(sim, settings))
            stack.push_async_callback(backend.aclose)
            grabber = backend.grabber if frame_grabber == "vme" else grabber
            arm_driver = backend.arm if arm == "vme" else arm_driver
        if arm == "can":
            arm_driver, backend = await stack.enter_async_context(
                lockstep_can_arm(sim.world, sim.clock, drop_rate=can_drop_rate, seed=world.seed))
        await bring_up(grabber, arm_driver)
        if data_dir is None:
            data_dir = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="contourservo-")))
        config = _for_world(config, sim.world, arm_driver, data_dir, hand_eye)
        states: list[m.State] = []
        events: list[m.Event] = []
        on_state: list[Callable[[m.State], None]] = [states.append]
        on_event: list[Callable[[m.Event], None]] = [events.append]
        outputs = Outputs(state=lambda s: _each(s, on_state), event=lambda e: _each(e, on_event))
        peak = _tap_commands(arm_driver)
        service = build_service(config, sim.clock, grabber, arm_driver, Inline(), outputs, calibrated)
        if record is not None:
            recorder = Recorder(record, image_interval=None, options=view_options(service))
            stack.callback(recorder.close)
            outputs.cycle = recorder.cycle
            on_event.append(recorder.event)
        rig = ServiceRig(service=service, world=sim.world, backend=backend, recording=record, states=states,
                         events=events, peak_command=peak, on_state=on_state, on_event=on_event)
        if zenoh:
            bus = Bus(config.zenoh, config.robot_id, asyncio.get_running_loop(), rig.service.submit)
            stack.callback(bus.close)
            rig.on_state.append(bus.publish_state)
            rig.on_event.append(bus.publish_event)
        if run:
            task = asyncio.create_task(rig.service.run())

            async def stop_loop() -> None:
                rig.service.shutdown()
                await asyncio.wait_for(task, 30)
            stack.push_async_callback(stop_loop)
        yield rig


def _each(item: Any, callbacks: list[Callable[[Any], None]]) -> None:
    for callback in callbacks:
        callback(item)


def _for_world(config: DaemonConfig, world: World, arm: Arm, data_dir: Path, hand_eye: FloatArray | None
               ) -> DaemonConfig:
    """``config`` with what the world decides: the views' joints as named configurations (the file's
    win), the arm's model where the backend declares none (a VME or CAN arm), the data directory."""
    model: dict[str, Any] = {}
    caps = arm.capabilities
    if config.model.urdf is None and caps.description is None:
        model["urdf"] = default_urdf_path()
        if "scale" not in config.model.model_fields_set:
            model["scale"] = world.config.arm_scale
    if hand_eye is not None:
        model["hand_eye"] = np.asarray(hand_eye, dtype=float).tolist()
    elif config.model.hand_eye is None and caps.camera_mount is None:
        model["hand_eye"] = np.asarray(world.fTc, dtype=float).tolist()
    poses = {f"view{i}": [float(v) for v in q] for i, q in enumerate(world.placement_joints)}
    return config.model_copy(update={"data_dir": data_dir, "poses": poses | config.poses,
                                     "model": config.model.model_copy(update=model)})


def _tap_commands(arm: Arm) -> FloatArray:
    """Keep the largest |rate| of each joint among the commands ``arm`` accepts (in place, returned)."""
    peak = np.zeros(arm.capabilities.joint_count)
    command = arm.command_velocities

    async def tapped(qdot: Any) -> None:
        await command(qdot)
        np.maximum(peak, np.abs(np.asarray(qdot, dtype=float)), out=peak)

    arm.command_velocities = tapped  # type: ignore[method-assign]
    return peak
