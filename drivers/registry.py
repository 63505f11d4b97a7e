"""Backends by name: a built-in table of import strings, extended by third parties through entry points.

A backend provides one or both roles, ``frame_grabber`` and ``arm``. The built-in table maps a backend
name to ``"module:Class"`` import strings per role; nothing is imported until a class is asked for,
so a backend whose dependencies are missing costs nothing until it is used, and then fails with a
:class:`~drivers.errors.BackendImportError` chained to the original exception.

Third parties register backends in one entry-point group, ``contourservo.drivers``, with entry-point
names ``<backend>.<role>``; in a ``pyproject.toml``::

    [project.entry-points."contourservo.drivers"]
    acme.arm = "acme_robots.driver:AcmeArm"
    acme.frame_grabber = "acme_robots.camera:AcmeFrameGrabber"

One group rather than one per role, so that a distribution lists all it provides in one table and
:func:`available` can answer with a single scan. Our own backends are in the table below and also
declared as entry points in our ``pyproject.toml``; the table keeps them usable from a plain checkout.
On a name clash the built-in table wins (a plugin cannot silently replace the simulator or a real
arm's driver); the clash is logged. Entry points are read afresh on every lookup (lookups happen at
start-up), so a distribution installed while the process runs is found.
"""

from __future__ import annotations

import importlib
import logging
from importlib.metadata import entry_points
from typing import Literal, TypeVar, cast

from drivers.base import Arm, Driver, FrameGrabber
from drivers.errors import BackendImportError, BackendNotFoundError

ENTRY_POINT_GROUP = "contourservo.drivers"

Role = Literal["frame_grabber", "arm"]
ROLES: tuple[Role, ...] = ("frame_grabber", "arm")

# backend name -> role -> "module:Class".
BUILTIN_BACKENDS: dict[str, dict[Role, str]] = {
    "pybullet": {
        "frame_grabber": "sim.backend:PyBulletFrameGrabber",
        "arm": "sim.backend:PyBulletArm",
    },
    "vme": {
        "frame_grabber": "drivers.vme:VmeFrameGrabber",
        "arm": "drivers.vme:VmeArm",
    },
    "can": {"arm": "drivers.can:CanArm"},
    "opencv": {"frame_grabber": "drivers.opencv:OpenCvFrameGrabber"},
}

log = logging.getLogger(__name__)
D = TypeVar("D", bound=Driver)


def _table() -> dict[str, dict[Role, str]]:
    """The built-in table merged with the entry points of group ``contourservo.drivers``."""
    table = {name: dict(roles) for name, roles in BUILTIN_BACKENDS.items()}
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        name, _, role = ep.name.rpartition(".")
        if not name or role not in ROLES:
            log.warning(
                "ignoring entry point %r (%s): not named <backend>.<role> with a role in %s", ep.name, ep.value, ROLES
            )
            continue
        target = f"{ep.module}:{ep.attr}"
        known = BUILTIN_BACKENDS.get(name, {}).get(cast(Role, role))
        if known is not None:
            if known != target:
                log.warning("entry point %s = %s ignored: it clashes with the built-in %s", ep.name, target, known)
            continue
        table.setdefault(name, {})[cast(Role, role)] = target
    return table


def available() -> dict[str, tuple[Role, ...]]:
    """Every registered backend name and the roles it provides, without importing any backend."""
    return {name: tuple(r for r in ROLES if r in roles) for name, roles in sorted(_table().items())}


def _load(name: str, role: Role, base: type[D]) -> type[D]:
    table = _table()
    target = table.get(name, {}).get(role)
    if target is None:
        offers = sorted(n for n, roles in table.items() if role in roles)
        raise BackendNotFoundError(f"no {role} backend named {name!r}; registered: {offers}")
    module_name, _, attr = target.partition(":")
    try:
        obj: object = importlib.import_module(module_name)
        for part in attr.split("."):
            obj = getattr(obj, part)
    except Exception as err:
        raise BackendImportError(f"cannot load {role} backend {name!r} from {target!r}: {err!r}") from err
    if not (isinstance(obj, type) and issubclass(obj, base)):
        raise BackendImportError(f"{role} backend {name!r}: {target!r} is not a subclass of {base.__name__}")
    return obj


def get_frame_grabber_class(name: str) -> type[FrameGrabber]:
    """The :class:`~drivers.base.FrameGrabber` subclass registered as ``name`` (imported now)."""
    return _load(name, "frame_grabber", FrameGrabber)


def get_arm_class(name: str) -> type[Arm]:
    """The :class:`~drivers.base.Arm` subclass registered as ``name`` (imported now)."""
    return _load(name, "arm", Arm)
