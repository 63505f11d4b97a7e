"""What crosses zenoh under ``contour/<robot-id>/``: state, events, command requests and replies.

Every payload is JSON made from these pydantic models, so both ends validate the same schema and a
request that does not fit is refused with pydantic's own account of the field and why. Requests
forbid unknown fields: a misspelt option is an error, never silently ignored.

Keys (``<id>`` is the robot id):

- ``contour/<id>/state``: :class:`State`, published every control cycle;
- ``contour/<id>/event``: :class:`Event`, on every phase transition, fault, refusal of a running
  task, limit hit and reload;
- ``contour/<id>/cmd/<verb>``: queryables; the query's payload is the verb's request model (an empty
  payload means the defaults), the reply a :class:`Reply` (an error reply for a refusal);
- ``contour/<id>``: the daemon's liveliness token.
"""

from __future__ import annotations

import difflib
import typing
from enum import Enum
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, StringConstraints, ValidationError, model_validator

from protocol.views import ViewSpec

ROOT = "contour"

RobotId = Annotated[str, StringConstraints(pattern=r"^[A-Za-z0-9_-]{1,64}$")]
"""A robot id is one key chunk: no ``/``, no wildcards, nothing zenoh would read as syntax."""

TemplateName = Annotated[str, StringConstraints(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$", strict=True)]
"""Template names become file names in the data directory: no path separators, no leading dot."""


def state_key(robot_id: str) -> str:
    return f"{ROOT}/{robot_id}/state"


def event_key(robot_id: str) -> str:
    return f"{ROOT}/{robot_id}/event"


def command_key(robot_id: str, verb: str) -> str:
    return f"{ROOT}/{robot_id}/cmd/{verb}"


def liveliness_key(robot_id: str) -> str:
    return f"{ROOT}/{robot_id}"


class Phase(str, Enum):
    """The daemon's phases (see :mod:`daemon.phases` for the legal transitions)."""

    IDLE = "idle"
    INITIALIZING = "initializing"
    TEACHING = "teaching"
    CALIBRATING = "calibrating"
    MOVING = "moving"
    TRACKING = "tracking"
    POSITIONING = "positioning"
    HOLDING = "holding"
    LOST = "lost"
    FAULT = "fault"
    ESTOP = "estop"


class _Message(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Timing(_Message):
    """Timing of one control cycle on the daemon's clock (s)."""

    index: int
    t: float
    period_s: float = Field(description="time since the previous cycle started")
    compute_s: float = Field(description="time the cycle took from its deadline to the arm command")
    lateness_s: float = Field(description="how late the cycle started after its deadline")
    overruns: int = Field(description="cycles so far that missed their deadline")


class Plane(_Message):
    p: float
    q: float
    d: float


class State(_Message):
    """Everything a cycle knows, published every cycle."""

    robot_id: str
    phase: Phase
    task: str | None = Field(None, description="what the phase is doing, e.g. the goal being reached")
    timing: Timing
    control_points: list[tuple[float, float]] | None = None
    centroid: tuple[float, float] | None = None
    invariants_measured: tuple[float, float, float, float] | None = Field(
        None, description="div, curl, def1, def2 (1/s)")
    invariants_planned: tuple[float, float, float, float] | None = None
    twist: tuple[float, float, float, float, float, float] | None = Field(
        None, description="Vx Vy Vz (m/s) Wx Wy Wz (rad/s)")
    joint_positions: list[float]
    joint_velocities: list[float]
    commanded_velocities: list[float]
    plane: Plane | None = None
    quality: float | None = Field(None, description="tracker quality in [0, 1]")
    shape_error_px: float | None = None
    progress: float | None = Field(None, description="fraction of the plan's time elapsed")


class Event(_Message):
    """A phase transition, a fault, a refusal, a limit hit, a reload."""

    robot_id: str
    t: float
    kind: Literal["transition", "fault", "refused", "limit", "reload", "info"]
    phase: Phase
    previous: Phase | None = None
    message: str


class Reply(_Message):
    """A command's answer. ``ok`` is False in error replies; ``error`` says what was wrong."""

    ok: bool
    error: str | None = None
    data: dict[str, Any] = Field(default_factory=dict)


# -- requests, one per verb ---------------------------------------------------------------------


class Empty(_Message):
    """Verbs that take no arguments."""


class Box(_Message):
    """A box a person drew around the object in the image (pixels): where to look for it."""

    x0: float = Field(ge=-1e4, le=1e4)
    y0: float = Field(ge=-1e4, le=1e4)
    x1: float = Field(ge=-1e4, le=1e4)
    y1: float = Field(ge=-1e4, le=1e4)

    @model_validator(mode="after")
    def _ordered(self) -> Box:
        if not (self.x1 > self.x0 and self.y1 > self.y0):
            raise ValueError(f"a box needs x1 > x0 and y1 > y0, got {self.x0:g},{self.y0:g},{self.x1:g},{self.y1:g}")
        return self

    @classmethod
    def parse(cls, text: str) -> Box:
        """``X0,Y0,X1,Y1``; ``ValueError`` saying what is wrong."""
        parts = text.split(",")
        try:
            values = [float(p) for p in parts]
        except ValueError:
            values = []
        if len(values) != 4:
            raise ValueError(f"a box is X0,Y0,X1,Y1 in pixels, got {text!r}")
        if not (values[2] > values[0] and values[3] > values[1]):
            raise ValueError(f"a box X0,Y0,X1,Y1 needs X1 > X0 and Y1 > Y0, got {text!r}")
        try:
            return cls(x0=values[0], y0=values[1], x1=values[2], y1=values[3])
        except ValidationError as err:
            raise ValueError("; ".join(describe_fields(err))) from None

    def corners(self) -> tuple[float, float, float, float]:
        return (self.x0, self.y0, self.x1, self.y1)


class Teach(_Message):
    name: TemplateName
    box: Box | None = Field(None, description="where the object is in the image; default: at its centre")


class Init(_Message):
    template: TemplateName | None = Field(None, description="lock on to this template's shape; default: the "
                                          "silhouette as it is")
    box: Box | None = Field(None, description="where the object is in the image; default: at its centre")


class Position(_Message):
    goal: Annotated[str, StringConstraints(min_length=1, max_length=200, strict=True)] = Field(
        description="a stored template's name, or a view SPEC such as d=0.5,slant=15,tilt=0,roll=0")
    duration: float | None = Field(None, gt=0.5, le=600.0, description="the plan's T (s)")

    def view(self) -> ViewSpec | None:
        """The goal as a view SPEC, or None if it names a template (anything with no ``=``)."""
        return ViewSpec.parse(self.goal) if "=" in self.goal else None


class Move(_Message):
    """A joint-space move without vision, to a named configuration or to joint positions (rad)."""

    to: Annotated[str, StringConstraints(pattern=r"^[A-Za-z0-9_.-]{1,64}$", strict=True)] | None = None
    joints: list[float] | None = None


class Calibrate(_Message):
    """The plane by the paper's translations, or, with ``hand_eye``, the camera's mount by turns."""

    hand_eye: bool = Field(False, description="measure the camera mount's rotation by turning the camera about its "
                                              "own axes, instead of the plane by translations")


class ConfigGet(_Message):
    key: str | None = Field(None, description="a dotted path into the configuration; default: all of it")


REQUESTS: dict[str, type[_Message]] = {
    "init": Init,
    "teach": Teach,
    "calibrate": Calibrate,
    "track": Empty,
    "position": Position,
    "move": Move,
    "stop": Empty,
    "estop": Empty,
    "reset": Empty,
    "status": Empty,
    "templates": Empty,
    "config": ConfigGet,
}
"""Every verb the daemon serves and the model its request must fit."""


def parse_request(verb: str, payload: bytes) -> _Message:
    """The request of ``verb`` from a query's payload; ``ValueError`` saying why it is refused."""
    model = REQUESTS.get(verb)
    if model is None:
        raise ValueError(f"unknown verb {verb!r}; verbs: {', '.join(REQUESTS)}")
    if not payload.strip():
        payload = b"{}"
    try:
        request = model.model_validate_json(payload)
    except ValidationError as err:
        raise ValueError(f"{verb}: {describe(err, model)}") from None
    if isinstance(request, Position):
        try:
            request.view()
        except ValueError as err:
            raise ValueError(f"position: goal: {err}") from None
    if isinstance(request, Move) and (request.to is None) == (request.joints is None):
        raise ValueError("move: give exactly one of 'to' (a named configuration) and 'joints'")
    return request


def describe(err: ValidationError, model: type[BaseModel] | None = None) -> str:
    """A pydantic error as one clause per field, ``where: why (got value)``, joined by ``; ``."""
    return "; ".join(describe_fields(err, model))


def describe_fields(err: ValidationError, model: type[BaseModel] | None = None) -> list[str]:
    """One line per bad field: ``where: why (got value)``; an unknown field of ``model`` (or of a
    model inside it) ends in the nearest field it has, if one is near."""
    lines = []
    for e in err.errors(include_url=False):
        where = ".".join(str(x) for x in e["loc"]) or "payload"
        got = e.get("input")
        shown = repr(got) if not isinstance(got, dict) or len(repr(got)) < 80 else "{...}"
        hint = _nearest(model, e["loc"]) if model is not None and e["type"] == "extra_forbidden" else None
        lines.append(f"{where}: {e['msg']} (got {shown})" + (f", did you mean {hint!r}?" if hint else ""))
    return lines


def _nearest(model: type[BaseModel], loc: tuple[Any, ...]) -> str | None:
    """The field of the model at ``loc[:-1]`` whose name is nearest ``loc[-1]``."""
    for key in loc[:-1]:
        field = model.model_fields.get(str(key))
        inner = [a for a in (field.annotation, *typing.get_args(field.annotation)) if isinstance(a, type)
                 and issubclass(a, BaseModel)] if field is not None else []
        if not inner:
            return None
        model = inner[0]
    close = difflib.get_close_matches(str(loc[-1]), list(model.model_fields), n=1, cutoff=0.6)
    return close[0] if close else None
