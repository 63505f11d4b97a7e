"""The daemon's command verbs: one handler per request model of :mod:`protocol.messages`, in a table.

A handler takes the service and the validated request, and answers with a :class:`~protocol.messages.Reply`
(or, for a reset from ``fault``, a future of one, answered once the drivers are reconfigured). It
refuses by raising :class:`~daemon.errors.Refused`, changing nothing. The table is checked at import
against :data:`protocol.messages.REQUESTS`: every verb has a handler, and each handler takes its
verb's model, so a verb cannot be served with another verb's request, or not at all.
"""

import asyncio
import inspect
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from daemon import phases
from daemon.errors import Refused
from daemon.settings import position_settings
from protocol import messages as m
from protocol.messages import Phase

if TYPE_CHECKING:
    from daemon.service import Service

Answer = m.Reply | asyncio.Future[m.Reply]
Handler = Callable[["Service", Any], Answer]


def _ok(service: "Service", **data: Any) -> m.Reply:
    return m.Reply(ok=True, data={"phase": service.phase.value, **data})


def _need_lock(service: "Service", verb: str) -> None:
    if not service.sequencer.locked:
        raise Refused(f"{verb}: no contour is tracked; init or teach first")


def _template(service: "Service", name: str) -> Any:
    try:
        return service.store.load(name)
    except KeyError as err:
        raise Refused(str(err.args[0])) from None
    except ValueError as err:  # a template file that cannot be read: say which, and go on
        raise Refused(str(err)) from None


def status(service: "Service", request: m.Empty) -> m.Reply:
    return m.Reply(ok=True, data=service.status())


def templates(service: "Service", request: m.Empty) -> m.Reply:
    return m.Reply(ok=True, data={"templates": service.store.names()})


def config(service: "Service", request: m.ConfigGet) -> m.Reply:
    data: Any = service.config.model_dump(mode="json")
    if request.key:
        for part in request.key.split("."):
            if not isinstance(data, dict) or part not in data:
                raise Refused(f"config: no key {request.key!r}")
            data = data[part]
    return m.Reply(ok=True, data={"key": request.key, "value": data})


def teach(service: "Service", request: m.Teach) -> m.Reply:
    phases.check(service.phase, Phase.TEACHING)
    service.sequencer.teach(request.name, request.box.corners() if request.box else None)
    return _ok(service)


def init(service: "Service", request: m.Init) -> m.Reply:
    phases.check(service.phase, Phase.INITIALIZING)
    template = _template(service, request.template) if request.template else None
    goal = f"contour {'of ' + repr(request.template) if request.template else 'in view'}"
    box = request.box.corners() if request.box else None
    service.sequencer.queue(goal, [service.sequencer.init_step(request.template, template, box)])
    return _ok(service)


def calibrate(service: "Service", request: m.Calibrate) -> m.Reply:
    phases.check(service.phase, Phase.CALIBRATING)
    _need_lock(service, "calibrate")
    seq = service.sequencer
    if request.hand_eye:
        seq.queue("the camera mount", [seq.hand_eye_step])
    else:
        seq.queue("plane", [seq.calibrate_step])
    return _ok(service)


def track(service: "Service", request: m.Empty) -> m.Reply:
    phases.check(service.phase, Phase.TRACKING)
    _need_lock(service, "track")
    seq = service.sequencer
    seq.queue("tracking", [*([] if seq.has_plane else [seq.calibrate_step]), seq.track_step])
    return _ok(service)


def move(service: "Service", request: m.Move) -> m.Reply:
    phases.check(service.phase, Phase.MOVING)
    caps = service.arm.capabilities
    if request.to is not None:
        poses = service.poses()
        if request.to not in poses:
            raise Refused(f"move: no configuration named {request.to!r} (known: {', '.join(poses) or 'none'})")
        q = np.asarray(poses[request.to], dtype=float)
        if q.shape != (caps.joint_count,):
            raise Refused(f"move: configuration {request.to!r} has {q.size} joints, the arm {caps.joint_count}")
    else:
        q = np.asarray(request.joints, dtype=float)
        if q.shape != (caps.joint_count,) or not np.all(np.isfinite(q)):
            raise Refused(f"move: joints must be {caps.joint_count} finite numbers (rad), got {request.joints}")
        outside = np.flatnonzero((q < caps.position_lower) | (q > caps.position_upper))
        if len(outside):
            raise Refused(f"move: joints {outside.tolist()} beyond their limits")
    service.sequencer.queue(f"joints {request.to or 'given'}", [service.sequencer.move_step(q)])
    return _ok(service, target=q.tolist())


def position(service: "Service", request: m.Position) -> m.Reply:
    phases.check(service.phase, Phase.POSITIONING)
    view = request.view()
    task = service.config.task
    settings = position_settings(service.config, request.duration, service.grabber.capabilities.exposure)
    seq = service.sequencer
    if view is not None:
        near, far = task.goal_distance
        if not near <= view.d <= far:
            raise Refused(f"position: goal distance {view.d} m outside [{near}, {far}] m")
        if view.slant > task.goal_max_slant_deg:
            raise Refused(f"position: goal slant {view.slant} deg beyond {task.goal_max_slant_deg} deg")
        if service.config.vision.tracker != "affine":
            raise Refused("position: view goals need the affine tracker (the projective one steers "
                          "perspective to a taught template's): teach the goal, or set [vision] tracker = \"affine\"")
        _need_lock(service, "position to a view")
        steps = [*([] if seq.has_plane else [seq.calibrate_step]), seq.position_to_view_step(view, settings)]
        goal = str(view)
    else:
        template = _template(service, request.goal)
        steps = [] if seq.template_name == request.goal and seq.locked else [seq.init_step(request.goal, template)]
        if not seq.has_plane:
            steps.append(seq.quick_calibrate_step)
        steps.append(seq.position_step(settings))
        goal = f"template {request.goal!r}"
    seq.queue(goal, steps)
    return _ok(service, goal=goal)


def stop(service: "Service", request: m.Empty) -> m.Reply:
    if service.phase not in phases.WORKING:
        return _ok(service, note="nothing to stop")
    service.sequencer.end(Phase.IDLE, f"stopped ({service.phase.value} ended by command)")
    service.command_zero()
    return _ok(service)


def estop(service: "Service", request: m.Empty) -> m.Reply:
    """Latch the emergency stop: the next cycle, within one period, sends stop to the arm."""
    service.sequencer.clear(unlock=False)
    if service.phase is not Phase.ESTOP:
        service.transition(Phase.ESTOP, "emergency stop: latched until reset")
    return _ok(service)


def reset(service: "Service", request: m.Empty) -> Answer:
    if service.phase is Phase.FAULT:
        return service.await_recovery()
    if service.phase not in (Phase.LOST, Phase.ESTOP):
        return _ok(service, note="nothing to reset")
    service.transition(Phase.IDLE, f"reset from {service.phase.value}")
    return _ok(service, locked=service.sequencer.locked)


HANDLERS: dict[str, Handler] = {
    "status": status, "templates": templates, "config": config,
    "teach": teach, "init": init, "calibrate": calibrate, "track": track, "move": move, "position": position,
    "stop": stop, "estop": estop, "reset": reset,
}
"""Every verb's handler; :data:`READ_ONLY` ones are answered at once, the rest at the next cycle."""

READ_ONLY = frozenset({"status", "templates", "config"})
"""Verbs that change nothing: answered at once, even mid-cycle."""


def _check_table() -> None:
    if HANDLERS.keys() != m.REQUESTS.keys():
        raise RuntimeError(f"command handlers and request models disagree: handlers only "
                           f"{sorted(HANDLERS.keys() - m.REQUESTS.keys())}, models only "
                           f"{sorted(m.REQUESTS.keys() - HANDLERS.keys())}")
    for verb, handler in HANDLERS.items():
        takes = inspect.signature(handler).parameters["request"].annotation
        if takes is not m.REQUESTS[verb]:
            raise RuntimeError(f"the handler of {verb!r} takes {takes}, its request model is {m.REQUESTS[verb]}")


_check_table()
