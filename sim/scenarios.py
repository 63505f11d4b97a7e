"""Scenarios of the paper's experiment in the simulated world, judged by ground truth.

``run_position`` is the paper's whole sequence (3.1): teach at the goal, move to the start without
vision, lock on, calibrate with three fixating translations, then plan and servo to the template.
``run_track`` holds a view while a scripted disturbance moves the object on the table. Both return a
JSON-able report whose errors come from PyBullet's poses, never from the image. ``virtual_s`` and
``wall_s`` cover the simulated run from teaching on, and their ratio is ``realtime_factor``;
``setup_s`` is the wall time spent placing the object where the arm can reach both views (IK
searches, no simulated time).
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from daemon.control.estimator import PlaneEstimate
from daemon.control.kinematics import ArmKinematics, default_urdf_path
from daemon.controller import ControllerConfig, CycleOutput, VisualController
from daemon.tasks import CycleHook, PositionSettings, Rig, acquire, calibrate, move_joints, position, teach, track
from drivers.base import bring_up
from protocol.contour import Contour
from protocol.frames import inv_transform, plane_from_normal, rot_z, transform
from protocol.views import ViewSpec
from sim.backend import SimRig
from sim.can.rig import lockstep_can_arm
from sim.spec import pose_errors
from sim.vme.rig import VmeBoards, VmeSettings
from sim.world import CAMERA, SUPERSAMPLE, World, WorldConfig

FloatArray = NDArray[np.float64]

BACKENDS = ("pybullet", "vme")
"""Backends a scenario can build around its world: ``vme`` puts the emulated boards on virtual serial
lines (:mod:`sim.vme.rig`) between the world and the host drivers; the CAN issue adds more."""

ARM_BACKENDS = BACKENDS + ("can",)
"""Arm backends: ``can`` drives the world's joints through emulated CiA 402 drives on a virtual bus."""


@dataclass(frozen=True, kw_only=True)
class Scenario:
    """What every simulated run has: the scene, the backends, and what the controller gets wrong."""

    target: str = "book"
    frame_grabber: str = "pybullet"
    arm: str = "pybullet"
    guess_error: float = 0.0
    hand_eye_error_deg: float = 0.0
    d_guess: float = 0.6
    seed: int = 0
    can_drop_rate: float = 0.0  # fraction of CAN frames lost, with arm = "can"
    n_control: int = 20
    camera: str = CAMERA  # WorldConfig.camera
    supersample: int = SUPERSAMPLE  # the rendered camera's samples per pixel side (WorldConfig.supersample)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    vme: VmeSettings = VmeSettings()


@dataclass(frozen=True, kw_only=True)
class PositionScenario(Scenario):
    """One positioning run: where the camera starts and must end."""

    start: ViewSpec
    goal: ViewSpec
    settings: PositionSettings = PositionSettings()


@dataclass
class Trace:
    """Ground truth and controller state sampled every cycle, for reports and plots."""

    t: list[float] = field(default_factory=list)
    distance_m: list[float] = field(default_factory=list)
    errors: list[dict[str, float]] = field(default_factory=list)
    cycles: list[CycleOutput] = field(default_factory=list)
    template: Contour | None = None
    first_image: NDArray[np.uint8] | None = None
    first_contour: Contour | None = None
    last_image: NDArray[np.uint8] | None = None
    last_contour: Contour | None = None

    def record(self, out: CycleOutput, oTc: FloatArray, oTc_reference: FloatArray) -> None:
        self.t.append(out.t)
        self.distance_m.append(float(np.linalg.norm(oTc[:3, 3])))
        self.errors.append(pose_errors(oTc, oTc_reference))
        self.cycles.append(out)


def perturbed_hand_eye(fTc: FloatArray, error_deg: float, rng: np.random.Generator) -> FloatArray:
    """The hand-eye transform rotated by ``error_deg`` about a random axis: what the controller believes."""
    if error_deg == 0.0:
        return fTc.copy()
    axis = rng.normal(size=3)
    R = Rotation.from_rotvec(np.radians(error_deg) * axis / np.linalg.norm(axis)).as_matrix()
    return transform(fTc[:3, :3] @ R, fTc[:3, 3])


def perturbed_plane(plane: PlaneEstimate, error: float, rng: np.random.Generator) -> PlaneEstimate:
    """``p, q, d`` each scaled by a factor drawn in ``[1 - error, 1 + error]``."""
    if error == 0.0:
        return plane
    f = 1.0 + rng.uniform(-error, error, size=3)
    return PlaneEstimate(plane.p * f[0], plane.q * f[1], plane.d * f[2])


def _check_backends(frame_grabber: str, arm: str) -> None:
    for kind, name, known in (("frame grabber", frame_grabber, BACKENDS), ("arm", arm, ARM_BACKENDS)):
        if name not in known:
            raise ValueError(f"unknown {kind} backend {name!r} for a simulated run; available: {', '.join(known)}")


@asynccontextmanager
async def _staged(
    scenario: Scenario, oTc_views: list[FloatArray], at: int
) -> AsyncIterator[tuple[SimRig, Rig, float, Callable[[], dict[str, Any]]]]:
    """A started rig whose object is placed so that every view is reachable, the arm at view ``at``.

    Yields the rig, its drivers and clock, the wall time the placement took (IK searches), and a
    function giving the backend's own figures for the report (the CAN bus load).
    """
    _check_backends(scenario.frame_grabber, scenario.arm)
    wall0 = time.perf_counter()
    config = WorldConfig(seed=scenario.seed, target=scenario.target, camera=scenario.camera,
                         supersample=scenario.supersample)
    async with SimRig(config) as sim:
        sim.world.place_object_for(oTc_views)
        sim.world.reset_joints(sim.world.placement_joints[at])  # configurations checked along the path
        setup_s = time.perf_counter() - wall0
        async with contextlib.AsyncExitStack() as stack:
            grabber, arm = sim.grabber, sim.arm
            extra: Callable[[], dict[str, Any]] = dict
            if "vme" in (scenario.frame_grabber, scenario.arm):
                boards = await stack.enter_async_context(
                    VmeBoards(sim, replace(scenario.vme, control_points=scenario.n_control)))
                grabber = boards.grabber if scenario.frame_grabber == "vme" else grabber
                arm = boards.arm if scenario.arm == "vme" else arm
            if scenario.arm == "can":
                arm, drives = await stack.enter_async_context(
                    lockstep_can_arm(sim.world, sim.clock, drop_rate=scenario.can_drop_rate, seed=scenario.seed))
                t0 = sim.clock.now()
                drives.reset_bus_load()  # the load of the cyclic exchange, configuration traffic left out
                can_arm = arm

                def can_report() -> dict[str, Any]:
                    return {"can_bus": drives.bus_load(sim.clock.now() - t0),
                            "can_watchdog_trips": can_arm.watchdog_trips}
                extra = can_report
            await bring_up(grabber, arm)
            yield sim, Rig(grabber=grabber, arm=arm, clock=sim.clock), setup_s, extra


async def run_position(scenario: PositionScenario, watch: Callable[[Rig], CycleHook] | None = None) -> dict:
    """Run the positioning sequence and report ground-truth errors (see module docstring).

    ``watch``, given the staged rig, returns a hook called after every positioning cycle (the
    bandwidth scenario measures the links with it).
    """
    oTc_start, oTc_goal = scenario.start.oTc(), scenario.goal.oTc()
    async with _staged(scenario, [oTc_start, oTc_goal], at=1) as (sim, rig, setup_s, backend_report):
        hook = watch(rig) if watch is not None else None
        wall0 = time.perf_counter()
        world, config = sim.world, sim.world.config
        q_start = world.placement_joints[0]
        virtual0 = sim.clock.now()

        oTc_taught = _oTc(world)
        template = await teach(rig, scenario.n_control, scenario.controller.tracker)
        await move_joints(rig, q_start)

        controller, calibrated = await _lock_on_and_calibrate(rig, template, config, scenario)

        trace = Trace(template=template, first_image=world.render(), first_contour=controller.tracker.contour)
        d_start = float(np.linalg.norm(_oTc(world)[:3, 3]))
        def on_cycle(out: CycleOutput) -> None:
            trace.record(out, _oTc(world), oTc_taught)
            if hook is not None:
                hook(out)

        report = await position(rig, controller, scenario.settings, on_cycle=on_cycle)
        oTc_final = _oTc(world)
        trace.last_image, trace.last_contour = world.render(), controller.tracker.contour
        virtual_s = sim.clock.now() - virtual0
        true_plane = _true_plane(oTc_final)
        backend = backend_report()
    wall_s = time.perf_counter() - wall0
    d_goal = float(np.linalg.norm(oTc_taught[:3, 3]))
    return {
        "task": "position",
        "start": str(scenario.start),
        "goal": str(scenario.goal),
        "target": scenario.target,
        "plan": scenario.settings.plan,
        "converged": report.converged,
        "reason": report.reason,
        "cycles": len(report.cycles),
        "position_s": len(report.cycles) * scenario.controller.period,
        "setup_s": setup_s,
        "virtual_s": virtual_s,
        "wall_s": wall_s,
        "realtime_factor": virtual_s / wall_s if wall_s > 0 else None,
        "final_error": pose_errors(oTc_final, oTc_taught),
        "final_shape_error_px": report.cycles[-1].shape_error_px if report.cycles else None,
        "max_distance_ratio": max(trace.distance_m, default=d_start) / max(d_start, d_goal),
        "calibration": _plane_dict(calibrated),
        "plane_final_estimate": _plane_dict(report.plane) if report.plane else None,
        "plane_final_true": _plane_dict(true_plane),
        **backend,
        "_trace": trace,
    }


async def _lock_on_and_calibrate(
    rig: Rig, template: Contour, config: WorldConfig, scenario: Scenario
) -> tuple[VisualController, PlaneEstimate]:
    """The controller as the scenario has it believe (hand-eye error), locked on, and its plane
    calibrated and then spoiled by the scenario's guess error; returns it and the calibrated plane."""
    rng = np.random.default_rng(scenario.seed)
    kinematics = ArmKinematics(default_urdf_path(), scale=config.arm_scale)
    fTc_believed = perturbed_hand_eye(np.asarray(config.fTc), scenario.hand_eye_error_deg, rng)
    controller = VisualController(template, kinematics, fTc_believed, scenario.controller)
    await acquire(rig, controller)
    calibrated = await calibrate(rig, controller, d_guess=scenario.d_guess)
    controller.set_plane(perturbed_plane(calibrated, scenario.guess_error, rng))
    return controller, calibrated


def _oTc(world: World) -> FloatArray:
    """Ground truth: the camera pose in the target frame."""
    return inv_transform(world.object_pose()) @ world.camera_pose()


def _true_plane(oTc: FloatArray) -> PlaneEstimate:
    """``p, q, d`` of the target plane (z = 0 of the target frame) seen from camera pose ``oTc``."""
    cTo = inv_transform(oTc)
    return PlaneEstimate(*plane_from_normal(cTo[:3, 2], cTo[:3, 3]))


def _plane_dict(plane: PlaneEstimate) -> dict[str, float]:
    return {"p": plane.p, "q": plane.q, "d": plane.d, "slant_deg": plane.slant_deg, "tilt_deg": plane.tilt_deg}


@dataclass(frozen=True, kw_only=True)
class TrackScenario(Scenario):
    """Hold the view ``view`` while the object slides and turns on the table.

    The disturbance is a smooth loop: the object's centre moves on a circle of diameter ``shift_m``
    and its yaw swings by ``turn_deg``, with period ``period_s``, starting from rest.
    """

    view: ViewSpec
    duration: float = 20.0
    shift_m: float = 0.05
    turn_deg: float = 15.0
    period_s: float = 20.0


def disturbance(t: float, shift_m: float, turn_deg: float, period_s: float) -> FloatArray:
    """Object motion ``o0To(t)`` relative to its start: zero, with zero velocity, at ``t = 0``."""
    phase = 2.0 * np.pi * t / period_s
    ramp = 0.5 * (1.0 - np.cos(min(phase, np.pi)))  # 0 -> 1 over the first half period, smoothly
    offset = shift_m * ramp * np.array([np.sin(phase), 1.0 - np.cos(phase), 0.0]) / 2.0
    return transform(rot_z(np.radians(turn_deg) * ramp * np.sin(phase)), offset)


async def run_track(scenario: TrackScenario) -> dict:
    """Lock on and calibrate at ``view``, then hold it while the disturbance moves the object."""
    async with _staged(scenario, [scenario.view.oTc()], at=0) as (sim, rig, setup_s, backend_report):
        wall0 = time.perf_counter()
        world, config = sim.world, sim.world.config
        virtual0 = sim.clock.now()
        template = await teach(rig, scenario.n_control, scenario.controller.tracker)
        controller, calibrated = await _lock_on_and_calibrate(rig, template, config, scenario)
        oTc_hold = _oTc(world)

        wTo0 = world.object_pose()
        t_start = sim.clock.now()
        unhook = sim.clock.on_advance(lambda _dt: world.set_object_pose(
            wTo0 @ disturbance(sim.clock.now() - t_start, scenario.shift_m, scenario.turn_deg, scenario.period_s)))
        trace = Trace(template=template, first_image=world.render(), first_contour=controller.tracker.contour)
        try:
            report = await track(rig, controller, scenario.duration,
                                 on_cycle=lambda out: trace.record(out, _oTc(world), oTc_hold))
        finally:
            unhook()
        trace.last_image, trace.last_contour = world.render(), controller.tracker.contour
        final = pose_errors(_oTc(world), oTc_hold)
        virtual_s = sim.clock.now() - virtual0
        backend = backend_report()
    wall_s = time.perf_counter() - wall0
    worst = {key: max((abs(e[key]) for e in trace.errors), default=0.0) for key in final}
    moved = disturbance(scenario.duration, scenario.shift_m, scenario.turn_deg, scenario.period_s)
    return {
        "task": "track",
        "view": str(scenario.view),
        "target": scenario.target,
        "converged": report.converged,
        "reason": report.reason,
        "cycles": len(report.cycles),
        "virtual_s": virtual_s,
        "wall_s": wall_s,
        "realtime_factor": virtual_s / wall_s if wall_s > 0 else None,
        "setup_s": setup_s,
        "object_moved_mm": 1000.0 * float(np.linalg.norm(moved[:3, 3])),
        "worst_error": worst,
        "final_error": final,
        "calibration": _plane_dict(calibrated),
        **backend,
        "_trace": trace,
    }
