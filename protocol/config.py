"""The daemon's configuration: a TOML file, ``CONTOUR_*`` environment variables, command-line flags.

Precedence, highest first: flags (passed as keyword overrides), environment (``CONTOUR_ROBOT_ID``,
nested fields with ``__``: ``CONTOUR_TASK__DURATION=15``), the file, the defaults below. Everything
is validated at start; :func:`load` raises :class:`ConfigError` with one line per bad field
(``where: why (got value)``) and the daemon does not start.

Which settings change live is declared here, not in the daemon: :data:`RELOADABLE` lists the
sections a SIGHUP applies; a reload that changes anything else is refused for those fields (they
need a restart) and says so.
"""

from __future__ import annotations

import ipaddress
import re
import tomllib
from contextvars import ContextVar
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, PlainValidator, ValidationError, field_validator, model_validator
from pydantic_settings import BaseSettings, PydanticBaseSettingsSource, SettingsConfigDict

from protocol.messages import RobotId, describe_fields

DEFAULT_LISTEN = "tcp/127.0.0.1:7447"
DEFAULT_LIVE = "127.0.0.1:8765"
"""Where ``contourd --live`` serves without an address: loopback, Foxglove's own default port."""


class ConfigError(ValueError):
    """A configuration that cannot be used; the message names each bad field, its value and why."""


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid")


class Backend(_Section):
    """A driver by registry name (``drivers.registry``) and the keyword options it is built with."""

    backend: Annotated[str, Field(min_length=1)] = "pybullet"
    options: dict[str, Any] = Field(default_factory=dict)


ENDPOINT = re.compile(r"(tcp|udp|tls|quic|ws|unixsock-stream|unixpipe)/\S+")
"""A zenoh endpoint: ``PROTOCOL/ADDRESS``, such as ``tcp/127.0.0.1:7447``."""


class Zenoh(_Section):
    """The zenoh session. ``config_file`` (JSON5) is passed through unchanged and applied first; the
    fields here then set mode, endpoints and scouting unless the file sets them itself."""

    mode: Literal["peer", "client", "router"] = "peer"
    listen: list[str] = Field(default_factory=lambda: [DEFAULT_LISTEN])
    connect: list[str] = Field(default_factory=list)
    multicast_scouting: bool = False
    config_file: Path | None = None

    @field_validator("listen", "connect")
    @classmethod
    def _endpoints(cls, v: list[str]) -> list[str]:
        bad = [e for e in v if not ENDPOINT.fullmatch(e)]
        if bad:
            raise ValueError(f"{', '.join(map(repr, bad))} is no zenoh endpoint: write PROTOCOL/ADDRESS, such as "
                             "tcp/127.0.0.1:7447")
        return v


class Vision(_Section):
    """The contour: control points N, samples K searched along normals each cycle (the cost on a
    slow link: K <= 60 fits 10 Hz over 38400 baud), and the tracker's shape space: ``projective``
    (a homography: it tells a goal from its mirror image across the object's normal, and steers
    near the normal) or ``affine`` (the paper's; goals given as view SPECs need it). ``edges``:
    where along each normal the outline is, ``gradient`` (the nearest strong gradient, the paper's;
    what a board that searches on board always does), ``appearance`` (anchored by the object's
    print, aligned with each frame, and chosen by the grey profile across the outline, where the
    host has the frame: it holds a printed object on a textured table where the gradient loses
    it, for about 3 ms a cycle), or ``auto``: appearance for a template with a print, the
    gradient for a uniform one."""

    control_points: Annotated[int, Field(ge=6, le=40)] = 20
    samples: Annotated[int, Field(ge=6, le=255)] = 80
    tracker: Literal["affine", "projective"] = "projective"
    edges: Literal["auto", "gradient", "appearance"] = "auto"


class Servo(_Section):
    """Feedback gains of the servo law (1/s): ``gain`` on the shape error against the plan,
    ``centroid_gain`` on the centroid's offset (fixation: most of what a fast plan leaves to
    settle), ``perspective_gain`` on a projective
    tracker's perspective terms (they jitter more than the affine part: half the shape gain).
    ``settle_gain``, ``settle_perspective_gain`` and ``settle_centroid_gain`` replace the three
    once the plan has ended, to remove its following error as fast as the loop allows (at the
    plan's gains, that took 1.7 s median on the simulated sweep; raised throughout the plan, the
    feedback fights a fast plan at the speed limits). The gains are those of a 10 Hz loop: at
    another rate the daemon runs them times ``daemon.settings.gain_factor`` (twice at 30 Hz,
    where the sweep at 0.5 m/s held 29 of 29 in 2.9 s against 28 in 3.5 s at these; 0.57 times
    at 5 Hz), since a faster loop sees its error sooner; each gain as run, times the period, must
    stay under 1 (the centroid's times the camera's focal length over 500 px)."""

    gain: Annotated[float, Field(ge=0.0, le=20.0)] = 2.0
    centroid_gain: Annotated[float, Field(ge=0.0, le=20.0)] = 6.0
    perspective_gain: Annotated[float, Field(ge=0.0, le=20.0)] = 1.0
    settle_gain: Annotated[float, Field(ge=0.0, le=20.0)] = 6.0
    settle_perspective_gain: Annotated[float, Field(ge=0.0, le=20.0)] = 3.0
    settle_centroid_gain: Annotated[float, Field(ge=0.0, le=20.0)] = 8.0


def _plan_duration(value: Any) -> float | Literal["auto"]:
    """``"auto"``, or a number of seconds within (0.5, 600]."""
    if value == "auto":
        return "auto"
    try:
        seconds = float(value) if not isinstance(value, bool) else float("nan")
    except (TypeError, ValueError):
        seconds = float("nan")
    if not 0.5 < seconds <= 600.0:
        raise ValueError('must be "auto" or a number of seconds greater than 0.5 and at most 600')
    return seconds


class Task(_Section):
    """How tasks run (reloadable). A positioning plans over ``duration`` s (``"auto"``: the shortest
    plan within the tracker's, the camera's, the joints' and the safety gate's limits) and may take
    ``settle_timeout`` s more to settle under ``tolerance_px`` (the part of the shape error the
    contour's jitter does not explain), or under the shape error a distance error of
    ``tolerance_mm`` makes at the plane's estimated depth where that is less (a far goal's small
    outline). Calibration translates 4.5 cm along each axis and back at
    ``calibration_speed`` (m/s) where the plane estimate is what a task relies on (view goals,
    ``calibrate``, ``track``); before positioning to a taught template, 4.5 cm back along the
    camera's diagonal at ``quick_calibration_speed``, the axes following only if that does not tell
    (faster legs tell the plane worse: at 10 Hz one leg towards the object at 0.15 m/s left the
    sweep's worst depth 48 percent off, against 20 at 0.1 m/s). That speed is a 10 Hz loop's, as the
    ``[servo]`` gains are: at another rate the daemon runs it times the gains' factor (twice at 30
    Hz, where the leg then lasts more cycles than at 10 Hz), within ``[limits] max_linear_speed``.
    ``goal_distance`` and ``goal_max_slant_deg`` bound the view SPECs a positioning request may ask
    for. ``law`` is the plan's time law: ``"profiled"``
    goes along the path as fast as the limits allow wherever it is (as fast as the costliest point
    of it allows, the others slow the plan down as a whole: ``"trapezoid"``, which cruises between
    two smooth blends, ``"quintic"``, or the paper's ``"cubic"``); over the sweep the worst time to
    hold fell from 10.2 to 7.7 s against the trapezoid."""

    plan: Literal["decomposed", "paper"] = "decomposed"
    law: Literal["profiled", "quintic", "cubic", "trapezoid"] = "profiled"
    duration: Annotated[float | Literal["auto"], PlainValidator(_plan_duration)] = "auto"
    tolerance_px: Annotated[float, Field(gt=0.0, le=10.0)] = 0.1
    tolerance_mm: Annotated[float, Field(gt=0.0, le=100.0)] = 1.0
    settle_timeout: Annotated[float, Field(gt=1.0, le=3600.0)] = 40.0
    d_guess: Annotated[float, Field(gt=0.05, le=5.0)] = 0.6
    calibration_speed: Annotated[float, Field(gt=0.0, le=0.2)] = 0.03
    quick_calibration_speed: Annotated[float, Field(gt=0.0, le=0.2)] = 0.1
    goal_distance: tuple[float, float] = (0.25, 1.5)
    goal_max_slant_deg: Annotated[float, Field(gt=0.0, lt=80.0)] = 60.0
    move_speed_fraction: Annotated[float, Field(gt=0.0, le=1.0)] = 0.3

    @field_validator("goal_distance")
    @classmethod
    def _ordered(cls, v: tuple[float, float]) -> tuple[float, float]:
        if not 0 < v[0] < v[1]:
            raise ValueError(f"must be two distances 0 < near < far (m), got {list(v)}")
        return v


class Limits(_Section):
    """Safety limits, enforced in one place before any command reaches the arm (``daemon.safety``;
    reloadable). Camera speeds (m/s, rad/s) also bound the servo and the plan's duration (0.25 m/s is
    ISO 10218-1's reduced speed, for a person at the cell); joint speeds are a fraction of the
    rated ones; ``joint_margin_rad`` keeps every joint that far from its limits; the workspace is a
    box for the camera in the arm's base frame (m; off unless both corners are given);
    ``singular_stop`` is the smallest singular value of the camera Jacobian that may still move;
    ``io_budget`` bounds a cycle's driver I/O."""

    max_linear_speed: Annotated[float, Field(gt=0.0, le=1.0)] = 0.25
    max_angular_speed: Annotated[float, Field(gt=0.0, le=3.0)] = 1.0
    joint_speed_fraction: Annotated[float, Field(gt=0.0, le=1.0)] = 1.0
    joint_margin_rad: Annotated[float, Field(ge=0.0, le=0.5)] = 0.02
    workspace_min: tuple[float, float, float] | None = None
    workspace_max: tuple[float, float, float] | None = None
    singular_stop: Annotated[float, Field(ge=0.0, le=0.1)] = 0.005
    io_budget: Annotated[float, Field(gt=0.0, le=5.0)] = 0.25
    """Wall seconds a cycle's driver I/O may take (cycles reading a whole frame excepted: a raw frame
    over a slow link takes what it takes); beyond, the driver is taken as not answering: a fault.
    The default leaves room for the VME line's retries at 38400 baud (cycles up to 131 ms measured)."""

    @model_validator(mode="after")
    def _box(self) -> Limits:
        if (self.workspace_min is None) != (self.workspace_max is None):
            raise ValueError("workspace_min and workspace_max come together")
        if self.workspace_min is not None and self.workspace_max is not None and \
                not all(a < b for a, b in zip(self.workspace_min, self.workspace_max)):
            raise ValueError(f"workspace_min {list(self.workspace_min)} must be below workspace_max "
                             f"{list(self.workspace_max)} on every axis")
        return self


class Model(_Section):
    """What the controller believes of the arm: its URDF (and the link the camera is fixed to), and
    the camera's pose in that link's frame (4x4, metres). Unset, they come from the arm backend, if
    it declares them (the simulated arm does); a real arm's configuration must say them."""

    urdf: Path | None = None
    tool_link: str = "link6"
    scale: Annotated[float, Field(gt=0.0)] = 1.0
    hand_eye: list[list[float]] | None = None

    @field_validator("hand_eye")
    @classmethod
    def _rigid(cls, v: list[list[float]] | None) -> list[list[float]] | None:
        if v is None:
            return v
        if len(v) != 4 or any(len(row) != 4 for row in v) or v[3] != [0.0, 0.0, 0.0, 1.0]:
            raise ValueError("must be a 4x4 homogeneous transform (last row 0, 0, 0, 1)")
        return v


class Sim(_Section):
    """The in-process world of ``contourd --sim``: the object, the views the arm must reach (the arm
    starts at the first; each is a named configuration ``view0``, ``view1``, ...), and the pace of
    virtual time (1 = real time; 0 = as fast as the machine goes)."""

    object: str = "book"
    views: list[str] = Field(default_factory=lambda: ["d=0.5,slant=15,tilt=0,roll=0",
                                                        "d=0.58,slant=30,tilt=40,roll=12"])
    speed: Annotated[float, Field(ge=0.0, le=100.0)] = 1.0
    seed: int = 0


def live_address(text: str) -> tuple[str, int]:
    """``HOST:PORT`` (``[::1]:PORT`` for IPv6) as host and port; ``ValueError`` saying why not. The
    host is an IP address or ``localhost``, so that nothing is served on an interface by accident."""
    host, sep, port = text.rpartition(":")
    if not sep or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"{text!r} is no HOST:PORT with a port from 1 to 65535, such as {DEFAULT_LIVE}")
    host = host[1:-1] if host.startswith("[") and host.endswith("]") else host
    if host != "localhost":
        try:
            ipaddress.ip_address(host)
        except ValueError:
            raise ValueError(f"{host!r} is no IP address: write one, such as {DEFAULT_LIVE}") from None
    return host, int(port)


def live_overrides(address: str) -> dict[str, Any]:
    """``[live]`` as the flag ``--live [HOST:PORT]`` sets it (an empty address: the default)."""
    return {"enabled": True, **({"address": address} if address else {})}


def is_loopback(host: str) -> bool:
    return host == "localhost" or ipaddress.ip_address(host).is_loopback


class Live(_Section):
    """The live view for Foxglove (``contourd --live``, docs/live.md): a Foxglove WebSocket server at
    ``address`` (loopback unless another address is written here; it has no authentication) with the
    camera, the contours, the plan, the arm in 3D and the signals. ``image_hz``: camera images sent
    per second (0: none), as ``image_format``; ``queue``: cycles that may wait for the sending
    thread, beyond which the oldest are dropped (and counted): the loop never waits for a viewer."""

    enabled: bool = False
    address: str = DEFAULT_LIVE
    image_hz: Annotated[float, Field(ge=0.0, le=100.0)] = 10.0
    image_format: Literal["jpeg", "png"] = "jpeg"
    jpeg_quality: Annotated[int, Field(ge=1, le=100)] = 80
    queue: Annotated[int, Field(ge=1, le=1000)] = 16

    @field_validator("address")
    @classmethod
    def _address(cls, v: str) -> str:
        live_address(v)
        return v


_FILE_DATA: ContextVar[dict[str, Any] | None] = ContextVar("contourd_config_file", default=None)
"""The table of the file :func:`load` reads, for the duration of one load."""


class _FileTable(PydanticBaseSettingsSource):
    """The configuration file's table as the lowest-precedence settings source."""

    def __init__(self, settings_cls: type[BaseSettings], data: dict[str, Any]) -> None:
        super().__init__(settings_cls)
        self.data = data

    def get_field_value(self, field: Any, field_name: str) -> tuple[Any, str, bool]:
        return self.data.get(field_name), field_name, False

    def __call__(self) -> dict[str, Any]:
        return dict(self.data)


class DaemonConfig(BaseSettings):
    """All of ``contourd``'s settings (see the module docstring for where they come from)."""

    model_config = SettingsConfigDict(env_prefix="CONTOUR_", env_nested_delimiter="__", extra="forbid")

    robot_id: RobotId = "robot"
    data_dir: Path = Path("~/.local/share/contourservo")
    rate_hz: Annotated[float, Field(gt=0.5, le=100.0)] = 10.0
    log_level: Literal["debug", "info", "warning", "error"] = "info"
    record: Path | None = Field(None, description="an MCAP file to record state, events and images into")
    record_image_hz: Annotated[float, Field(ge=0.0, le=100.0, description="camera images recorded per second "
                                            "(0: none); images are most of a recording")] = 2.0
    frame_grabber: Backend = Field(default_factory=Backend)
    arm: Backend = Field(default_factory=Backend)
    zenoh: Zenoh = Field(default_factory=Zenoh)
    live: Live = Field(default_factory=Live)
    vision: Vision = Field(default_factory=Vision)
    task: Task = Field(default_factory=Task)
    servo: Servo = Field(default_factory=Servo)
    limits: Limits = Field(default_factory=Limits)
    model: Model = Field(default_factory=Model)
    poses: dict[str, list[float]] = Field(default_factory=dict, description="named joint configurations (rad) "
                                          "for 'contourctl move NAME', over those the arm declares")
    sim: Sim | None = Field(None, description="run on the in-process simulated world (contourd --sim)")

    @model_validator(mode="after")
    def _sim_backends(self) -> DaemonConfig:
        if self.sim is not None and (self.frame_grabber.backend, self.arm.backend) != ("pybullet", "pybullet"):
            raise ValueError("with [sim] both backends are the in-process world's: frame_grabber and arm "
                             "must be 'pybullet'")
        return self

    @classmethod
    def settings_customise_sources(cls, settings_cls: type[BaseSettings], init_settings: PydanticBaseSettingsSource,
                                   env_settings: PydanticBaseSettingsSource,
                                   dotenv_settings: PydanticBaseSettingsSource,
                                   file_secret_settings: PydanticBaseSettingsSource,
                                   ) -> tuple[PydanticBaseSettingsSource, ...]:
        return init_settings, env_settings, _FileTable(settings_cls, _FILE_DATA.get() or {})

    @property
    def period(self) -> float:
        return 1.0 / self.rate_hz


RELOADABLE = ("task", "limits", "servo", "log_level")
"""Settings a SIGHUP applies to a running daemon; the rest need a restart."""


def load(path: Path | None, **overrides: Any) -> DaemonConfig:
    """The configuration from ``path`` (TOML, optional), the environment and ``overrides``."""
    data: dict[str, Any] = {}
    if path is not None:
        try:
            data = tomllib.loads(Path(path).read_text())
        except OSError as err:
            raise ConfigError(f"{path}: cannot read: {err.strerror or err}") from None
        except tomllib.TOMLDecodeError as err:
            raise ConfigError(f"{path}: not valid TOML: {err}") from None
    token = _FILE_DATA.set(data)
    try:
        return DaemonConfig(**{k: v for k, v in overrides.items() if v is not None})
    except ValidationError as err:
        where = f"{path}: " if path is not None else ""
        raise ConfigError("\n".join(where + line for line in describe_fields(err, DaemonConfig))) from None
    finally:
        _FILE_DATA.reset(token)
