"""Scenarios of the paper's experiment in the simulated world, run through the daemon and judged by ground truth.

Each builds the daemon's service on the world (:mod:`sim.service_rig`, from the same configuration
``contourd`` reads) and commands it as ``contourctl`` would. ``run_position`` is the paper's whole
sequence (3.1): ``teach goal`` at the goal, ``move view0`` to the start without vision, then
``position goal``, which the daemon chains as lock-on, calibration by fixating translations,
plan and servo, until it holds the taught view. ``run_track`` teaches a view and ``track``s it
while a scripted disturbance moves the object on the table. Both return a JSON-able report whose
errors come from PyBullet's poses, never from the image, with the daemon's phases, the events it
published, its overruns and the fastest joint rates it commanded. ``virtual_s`` and ``wall_s``
cover the run from teaching on, and their ratio is ``realtime_factor``; ``setup_s`` is the wall
time spent placing the object where the arm can reach both views (IK searches, no simulated time).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from daemon.activities import Position
from daemon.control.estimator import PlaneEstimate
from protocol import messages as m
from protocol.config import DaemonConfig, load
from protocol.contour import Contour
from protocol.frames import inv_transform, plane_from_normal, project, rot_z, transform
from protocol.messages import Phase
from protocol.views import ViewSpec
from sim.can.rig import DriveRig
from sim.service_rig import ServiceRig, service_rig
from sim.spec import pose_errors
from sim.vme.rig import VmeSettings
from sim.scene import SceneConfig
from sim.world import CAMERA, SUPERSAMPLE, WorldConfig, rotation_angle

FloatArray = NDArray[np.float64]


def default_config() -> DaemonConfig:
    """What a scenario runs with no configuration file: ``contourd``'s defaults, logging only errors."""
    return load(None, log_level="error")


@dataclass(frozen=True, kw_only=True)
class Scenario:
    """What every simulated run has: the scene, the backends, the daemon's configuration (the file
    ``contourd`` reads; its defaults unless given), and what the controller gets wrong."""

    target: str = "book"
    frame_grabber: str = "pybullet"
    arm: str = "pybullet"
    guess_error: float = 0.0
    hand_eye_error_deg: float = 0.0
    seed: int = 0
    can_drop_rate: float = 0.0  # fraction of CAN frames lost, with arm = "can"
    camera: str = CAMERA  # WorldConfig.camera
    supersample: int = SUPERSAMPLE  # the rendered camera's samples per pixel side (WorldConfig.supersample)
    scene: SceneConfig = SceneConfig()  # WorldConfig.scene: printed planes, distractors, the camera's faults
    blur_sigma: float = WorldConfig.blur_sigma
    noise_sigma: float = WorldConfig.noise_sigma
    exposure: float = WorldConfig.exposure  # s: the camera's; motion blurs over it
    vme: VmeSettings = VmeSettings()
    teach_box: bool = False  # teach and init get a box around the object, as a person draws it (person_box)
    teach_plain: bool = False  # taught on a plain table, then its texture and clutter laid around (World.set_scene)
    config: DaemonConfig = field(default_factory=default_config)


@dataclass(frozen=True, kw_only=True)
class PositionScenario(Scenario):
    """One positioning run: where the camera starts and must end; with ``hand_eye_check``, the
    camera's mount measured once after teaching (``contourctl calibrate --hand-eye``), as a person
    would at installation, its time not counted in the positioning's."""

    start: ViewSpec
    goal: ViewSpec
    hand_eye_check: bool = False


@dataclass
class Trace:
    """Ground truth and the daemon's published state, every positioning (or tracking) cycle, for plots."""

    t: list[float] = field(default_factory=list)
    distance_m: list[float] = field(default_factory=list)
    errors: list[dict[str, float]] = field(default_factory=list)
    states: list[m.State] = field(default_factory=list)
    template: Contour | None = None
    first_image: NDArray[np.uint8] | None = None
    first_contour: Contour | None = None
    last_image: NDArray[np.uint8] | None = None
    last_contour: Contour | None = None
    t0: float = 0.0
    recording: bool = False

    def start(self, rig: ServiceRig) -> None:
        """The task starts now: record the view it starts from, and every cycle from here on."""
        ctl = rig.service.controller
        self.t0, self.recording = rig.clock.now(), True
        self.first_image = rig.world.render()
        self.first_contour = ctl.tracker.contour if ctl is not None else None

    def record(self, state: m.State, oTc: FloatArray, oTc_reference: FloatArray) -> None:
        self.t.append(state.timing.t - self.t0)
        self.distance_m.append(float(np.linalg.norm(oTc[:3, 3])))
        self.errors.append(pose_errors(oTc, oTc_reference))
        self.states.append(state)

    def finish(self, rig: ServiceRig) -> None:
        ctl = rig.service.controller
        self.recording = False
        self.last_image = rig.world.render()
        self.last_contour = ctl.tracker.contour if ctl is not None else None


BOX_ERROR = 0.15
"""A person's box is off by up to this fraction of the object's size on each side."""


def person_box(rig: ServiceRig, rng: np.random.Generator) -> dict[str, float]:
    """A box around the object in the current view as a person would draw it: its image's bounding
    box from the ground truth, each side moved by up to :data:`BOX_ERROR` of its size."""
    world = rig.world
    cTo = inv_transform(world.camera_pose()) @ world.object_pose()
    outline = project(world.target_outline() @ cTo[:3, :3].T + cTo[:3, 3], world.intrinsics)
    (x0, y0), (x1, y1) = outline.min(axis=0), outline.max(axis=0)
    e = rng.uniform(-BOX_ERROR, BOX_ERROR, size=4) * np.array([x1 - x0, y1 - y0, x1 - x0, y1 - y0])
    return {"x0": float(x0 + e[0]), "y0": float(y0 + e[1]), "x1": float(x1 + e[2]), "y1": float(y1 + e[3])}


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


class _Run:
    """One scenario's rig, as the scenario set it up: the daemon, what it was told to believe, and
    the calibration it made (before the guess error spoilt it)."""

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self.rng = np.random.default_rng(scenario.seed)
        self.world = WorldConfig(seed=scenario.seed, target=scenario.target, camera=scenario.camera,
                                 supersample=scenario.supersample,
                                 scene=replace(scenario.scene, table_texture=None, clutter=0)
                                 if scenario.teach_plain else scenario.scene,
                                 blur_sigma=scenario.blur_sigma, noise_sigma=scenario.noise_sigma,
                                 exposure=scenario.exposure)
        error = scenario.hand_eye_error_deg
        self.hand_eye = perturbed_hand_eye(np.asarray(self.world.fTc), error, self.rng) if error else None
        self.calibration: PlaneEstimate | None = None

    def spoil(self, plane: PlaneEstimate) -> PlaneEstimate:
        """The daemon's calibration, kept for the report and scaled by the guess error."""
        self.calibration = plane
        return perturbed_plane(plane, self.scenario.guess_error, self.rng)

    def rig(self, views: list[FloatArray], at: int) -> Any:
        s = self.scenario
        return service_rig(s.config, views, at=at, world=self.world, frame_grabber=s.frame_grabber, arm=s.arm,
                           vme=s.vme, can_drop_rate=s.can_drop_rate, hand_eye=self.hand_eye, calibrated=self.spoil)


async def _step(rig: ServiceRig, verb: str, body: dict[str, Any] | None = None, cycles: int = 10_000) -> str | None:
    """Run one command's chain to its end; None if it ended as asked, else why not (one line)."""
    since = len(rig.events)
    reply = await rig.run_chain(verb, body, cycles)
    if not reply.ok:
        return f"{verb} refused: {reply.error}"
    failed = _failures(rig, since)
    if failed:
        return failed[-1]
    if rig.service.phase not in (Phase.IDLE, Phase.HOLDING):
        return f"{verb} did not end within {cycles} cycles (still {rig.service.phase.value})"
    return None


def _failures(rig: ServiceRig, since: int) -> list[str]:
    """What the daemon said went wrong (faults, losses) in the events from index ``since`` on."""
    return [e.message for e in rig.events[since:] if e.kind == "fault" or e.phase is Phase.LOST]


def _chain_cycles(config: DaemonConfig) -> int:
    """Cycles a positioning chain may take before the daemon's own timeout must have ended it:
    the plan (an "auto" one at most the longest a configuration may set), the settling allowed,
    and a minute for finding the contour and calibrating."""
    T = 600.0 if config.task.duration == "auto" else config.task.duration
    return int((T + config.task.settle_timeout + 60.0) / config.period)


async def daemon_report(rig: ServiceRig, virtual0: float) -> dict[str, Any]:
    """What the daemon itself said of the run: the settings it ran with (its ``config`` verb's
    answer), its phases, its safety, fault and loss events (time from the run's start), its
    overruns and the deadlines it skipped (a full frame over a slow link takes many periods), and
    the fastest rate of each joint the arm driver took."""
    settings = (await rig.send("config")).data["value"]
    caps = rig.service.arm.capabilities
    limit = rig.service.config.limits.joint_speed_fraction * np.asarray(caps.velocity_limits, dtype=float)
    return {
        "config": {key: settings[key] for key in ("rate_hz", "vision", "task", "servo", "limits")},
        "phases": rig.phases(),
        "template_half_turn_symmetric": rig.service.status()["template_half_turn_symmetric"],
        "events": [{"t": round(e.t - virtual0, 3), "kind": e.kind, "phase": e.phase.value, "message": e.message}
                   for e in rig.events if e.kind in ("limit", "fault", "refused") or e.phase is Phase.LOST],
        "overruns": rig.service.overruns,
        "missed_deadlines": rig.service.missed,
        "max_joint_speed_rad_s": [round(float(v), 5) for v in rig.peak_command],
        "joint_speed_limit_rad_s": [round(float(v), 5) for v in limit],
    }


def _backend_report(rig: ServiceRig, t0: float) -> dict[str, Any]:
    """The CAN bus's load and the master's watchdog trips, with the ``can`` arm."""
    if not isinstance(rig.backend, DriveRig):
        return {}
    return {"can_bus": rig.backend.bus_load(rig.clock.now() - t0),
            "can_watchdog_trips": rig.service.arm.watchdog_trips}  # type: ignore[attr-defined]


StateHook = Callable[[m.State], None]


async def run_position(scenario: PositionScenario, watch: Callable[[ServiceRig], StateHook] | None = None) -> dict:
    """Run the positioning sequence through the daemon and report ground-truth errors (module docstring).

    ``watch``, given the rig, returns a hook called with the state of every positioning cycle (the
    bandwidth scenario measures the links with it).
    """
    run = _Run(scenario)
    config = scenario.config
    wall0 = time.perf_counter()
    async with run.rig([scenario.start.oTc(), scenario.goal.oTc()], at=1) as rig:
        setup_s = time.perf_counter() - wall0
        hook = watch(rig) if watch is not None else None
        if isinstance(rig.backend, DriveRig):
            rig.backend.reset_bus_load()  # the load of the cyclic exchange, configuration traffic left out
        wall1, virtual0 = time.perf_counter(), rig.clock.now()
        oTc_taught = rig.oTc()
        trace = Trace()

        plan: dict[str, Any] = {}
        positions: list[Position] = []  # the positioning step, to read its last verdict once it has ended

        def on_event(e: m.Event) -> None:
            if e.kind == "transition" and e.phase is Phase.POSITIONING and not trace.recording:
                trace.start(rig)

        def on_state(state: m.State) -> None:
            if not trace.recording:
                return
            activity = rig.service.activity
            if not plan and isinstance(activity, Position):  # the plan the daemon chose, and what chose it
                plan["plan_duration_s"] = activity.plan.duration
                plan["plan_duration_limit"] = activity.duration.binding if activity.duration else "given"
                plan["plan_duration_bounds_s"] = activity.duration.bounds if activity.duration else {}
                positions.append(activity)
            if state.invariants_planned is not None:
                trace.record(state, rig.oTc(), oTc_taught)
                if hook is not None:
                    hook(state)
            if state.phase is not Phase.POSITIONING:
                trace.finish(rig)

        cycle_of: dict[int, int] = {}  # the cycle each event was published in, by its index in rig.events
        rig.on_event.append(lambda e: cycle_of.setdefault(len(rig.events) - 1, rig.service.cycle_index))
        rig.on_event.append(on_event)
        rig.on_state.append(on_state)
        boxes = np.random.default_rng(scenario.seed + 1) if scenario.teach_box else None
        failure = await _step(rig, "teach", {"name": "goal", **({"box": person_box(rig, boxes)} if boxes else {})})
        trace.template = rig.service.store.load("goal").contour if failure is None else None
        if scenario.teach_plain:
            rig.world.set_scene(scenario.scene)
        mount: dict[str, Any] = {}
        if scenario.hand_eye_check and failure is None:  # refused (no room to turn here), the run goes on without
            t0, believed = rig.clock.now(), rig.service.hand_eye[:3, :3].copy()
            checked = await _step(rig, "calibrate", {"hand_eye": True})
            mount = {"fRc_believed": believed, "failure": checked, "s": rig.clock.now() - t0}
        failure = failure or await _step(rig, "move", {"to": "view0"})
        if boxes is not None:  # found in the box, the position request goes on from that contour
            failure = failure or await _step(rig, "init", {"template": "goal", "box": person_box(rig, boxes)})
        d_start = float(np.linalg.norm(rig.oTc()[:3, 3]))
        camera_bound = camera_move_bound_s(rig.oTc()[:3, 3], oTc_taught[:3, 3],
                                           rig.service.config.limits.max_linear_speed)
        since = len(rig.events)
        failure = failure or await _step(rig, "position", {"goal": "goal"}, _chain_cycles(config))
        if trace.recording:
            trace.finish(rig)
        if positions and positions[-1].settle is not None:  # the last window judged: the one that arrived, if any
            verdict = positions[-1].settle
            plan["settle"] = {"mean_px": verdict.mean, "jitter_px": verdict.jitter,
                              "systematic_px": verdict.systematic, "arrived": verdict.arrived,
                              "held_px": verdict.held, "tolerance_px": verdict.tolerance,
                              "cycles": verdict.cycles, "turning_deg": verdict.turning}
        held = [i for i in range(since, len(rig.events))
                if rig.events[i].kind == "transition" and rig.events[i].phase is Phase.HOLDING]
        started = [i for i in range(since, len(rig.events)) if rig.events[i].kind == "transition"]
        time_to_hold = rig.events[held[0]].t - rig.events[started[0]].t if held and started else None
        cycles_to_hold = cycle_of[held[0]] - cycle_of[started[0]] if held and started else None
        bound = joint_move_bound_s(rig.world.placement_joints[0], rig.world.placement_joints[1],
                                   rig.world.joint_limits()[2])
        oTc_final = rig.oTc()
        ctl = rig.service.controller
        plane = ctl.estimator.estimate if ctl is not None and ctl.estimator is not None else None
        virtual_s = rig.clock.now() - virtual0
        daemon = await daemon_report(rig, virtual0)
        backend = _backend_report(rig, virtual0)
        converged = failure is None and rig.service.phase is Phase.HOLDING
        reason = next((e.message for e in reversed(rig.events) if e.phase is Phase.HOLDING), "") if converged \
            else (failure or f"ended in {rig.service.phase.value}")
    wall_s = time.perf_counter() - wall1
    d_goal = float(np.linalg.norm(oTc_taught[:3, 3]))
    t_position = trace.t[-1] if trace.t else None
    return {
        "task": "position",
        "start": str(scenario.start),
        "goal": str(scenario.goal),
        "target": scenario.target,
        "plan": config.task.plan,
        "tracker": config.vision.tracker,
        "converged": converged,
        "reason": reason,
        "cycles": len(trace.states),
        **plan,
        "position_s": t_position,
        "time_to_hold_s": time_to_hold,
        "cycles_to_hold": cycles_to_hold,
        "joint_move_bound_s": bound,
        "camera_move_bound_s": camera_bound,
        "setup_s": setup_s,
        "virtual_s": virtual_s,
        "wall_s": wall_s,
        "realtime_factor": virtual_s / wall_s if wall_s > 0 else None,
        "final_error": pose_errors(oTc_final, oTc_taught),
        "final_shape_error_px": trace.states[-1].shape_error_px if trace.states else None,
        "max_distance_ratio": max(trace.distance_m, default=d_start) / max(d_start, d_goal),
        "calibration": _plane_dict(run.calibration) if run.calibration else None,
        "plane_final_estimate": _plane_dict(plane) if plane else None,
        "plane_final_true": _plane_dict(_true_plane(oTc_final)),
        **({"hand_eye_check": _mount_report(mount, rig)} if mount else {}),
        **daemon,
        **backend,
        "_trace": trace,
    }


def _mount_report(mount: dict[str, Any], rig: ServiceRig) -> dict[str, Any]:
    """The hand-eye check against the truth: the mount's rotation error before and after it (deg),
    what it took (simulated s), and why it failed if it did."""
    def off(fRc: FloatArray) -> float:
        return float(np.degrees(rotation_angle(rig.world.fTc[:3, :3].T @ fRc)))
    return {"error_before_deg": off(mount["fRc_believed"]), "error_after_deg": off(rig.service.hand_eye[:3, :3]),
            "s": mount["s"], "failure": mount["failure"]}


def joint_move_bound_s(q_start: FloatArray, q_goal: FloatArray, velocity_limits: FloatArray) -> float:
    """A lower bound on any positioning's time (s): the slowest joint's travel from the start's to the
    goal's configuration at its rated speed, every joint at full speed from the first instant."""
    travel = np.abs(np.asarray(q_goal, dtype=float) - np.asarray(q_start, dtype=float))
    return float(np.max(travel / np.asarray(velocity_limits, dtype=float)))


def camera_move_bound_s(c_start: FloatArray, c_goal: FloatArray, max_linear_speed: float) -> float:
    """Another lower bound (s): the camera's straight line from the start's position to the goal's
    (the object's frame) at the safety gate's camera speed limit (``[limits] max_linear_speed``),
    at full speed from the first instant. At the default 0.25 m/s it is what a loop rate cannot
    shorten."""
    return float(np.linalg.norm(np.asarray(c_goal, dtype=float) - np.asarray(c_start, dtype=float)) / max_linear_speed)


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
    """``teach`` the view, then ``track`` it (the daemon calibrates first) while the disturbance
    moves the object, for ``duration`` s of tracking; then ``stop``."""
    run = _Run(scenario)
    wall0 = time.perf_counter()
    async with run.rig([scenario.view.oTc()], at=0) as rig:
        setup_s = time.perf_counter() - wall0
        wall1, virtual0 = time.perf_counter(), rig.clock.now()
        world = rig.world
        trace = Trace()
        hold: dict[str, Any] = {}

        def on_event(e: m.Event) -> None:
            if e.kind == "transition" and e.phase is Phase.TRACKING:  # the view held from here, and moved
                hold["oTc"], hold["t"], wTo0 = rig.oTc(), rig.clock.now(), world.object_pose()
                hold["unhook"] = rig.clock.on_advance(lambda _dt: world.set_object_pose(wTo0 @ disturbance(
                    rig.clock.now() - hold["t"], scenario.shift_m, scenario.turn_deg, scenario.period_s)))
                trace.start(rig)

        def on_state(state: m.State) -> None:
            if trace.recording and state.phase is Phase.TRACKING and state.invariants_planned is not None:
                trace.record(state, rig.oTc(), hold["oTc"])

        rig.on_event.append(on_event)
        rig.on_state.append(on_state)
        box = person_box(rig, np.random.default_rng(scenario.seed + 1)) if scenario.teach_box else None
        failure = await _step(rig, "teach", {"name": "view", **({"box": box} if box else {})})
        trace.template = rig.service.store.load("view").contour if failure is None else None
        if scenario.teach_plain:
            rig.world.set_scene(scenario.scene)
        if failure is None:
            since = len(rig.events)
            reply = await rig.send("track")
            failure = None if reply.ok else f"track refused: {reply.error}"
            cycles = int((scenario.duration + 60.0) / scenario.config.period)
            if failure is None:
                await rig.until(lambda: rig.service.phase not in (Phase.CALIBRATING, Phase.TRACKING) or (
                    "t" in hold and rig.clock.now() - hold["t"] >= scenario.duration), cycles)
                ended = _failures(rig, since)
                if rig.service.phase is not Phase.TRACKING:
                    failure = ended[-1] if ended else f"ended in {rig.service.phase.value}"
        if "unhook" in hold:
            hold["unhook"]()
        if trace.recording:
            trace.finish(rig)
        final = pose_errors(rig.oTc(), hold["oTc"]) if "oTc" in hold else None
        if failure is None:
            await rig.send("stop")
        virtual_s = rig.clock.now() - virtual0
        daemon = await daemon_report(rig, virtual0)
        backend = _backend_report(rig, virtual0)
    wall_s = time.perf_counter() - wall1
    keys = ("orientation_deg", "roll_deg", "distance_mm", "position_mm")
    worst = {key: max((abs(e[key]) for e in trace.errors), default=0.0) for key in keys}
    moved = disturbance(scenario.duration, scenario.shift_m, scenario.turn_deg, scenario.period_s)
    return {
        "task": "track",
        "view": str(scenario.view),
        "target": scenario.target,
        "tracker": scenario.config.vision.tracker,
        "converged": failure is None,
        "reason": failure or "held",
        "cycles": len(trace.states),
        "virtual_s": virtual_s,
        "wall_s": wall_s,
        "realtime_factor": virtual_s / wall_s if wall_s > 0 else None,
        "setup_s": setup_s,
        "object_moved_mm": 1000.0 * float(np.linalg.norm(moved[:3, 3])),
        "worst_error": worst,
        "final_error": final,
        "calibration": _plane_dict(run.calibration) if run.calibration else None,
        **daemon,
        **backend,
        "_trace": trace,
    }
