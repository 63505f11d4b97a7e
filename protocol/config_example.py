"""The example configuration ``deploy/contourd.toml``, written from the schema itself.

Every key of :class:`~protocol.config.DaemonConfig` appears with its default, under its section's
own description, except the few a site must set (:data:`SITE`: the robot's id, where templates
live, the backends and their ports, the arm's model), which carry an example value and say so.
Keys whose default is "unset" are written commented out. ``tests/protocol/test_config.py`` checks
that the file is what this writes and that it loads back to the defaults and the site's values.

    python -m protocol.config_example > deploy/contourd.toml
"""

from __future__ import annotations

import inspect
import json
import sys
from pathlib import Path
from typing import Any

from pydantic import BaseModel

from protocol.config import RELOADABLE, DaemonConfig

SITE: dict[str, Any] = {
    "robot_id": "arm1",
    "data_dir": "/var/lib/contourservo",
    "frame_grabber": {"backend": "vme", "options": {"port": "/dev/ttyUSB0", "baud": 38400}},
    "arm": {"backend": "can", "options": {"interface": "socketcan", "channel": "can0", "node_ids": [1, 2, 3, 4, 5, 6]}},
    "model": {"urdf": "/opt/contourservo/xarm6_robot.urdf",
              "hand_eye": [[0.0, -1.0, 0.0, 0.06], [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.04], [0.0, 0.0, 0.0, 1.0]]},
}
"""What a site sets for itself: an arm on CAN drives and the VME frame grabber, as an example."""

SKIPPED = ("sim",)
"""Sections a deployed daemon has no use for (``[sim]`` is ``contourd --sim``'s world, docs/daemon.md)."""


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {_value(x)}" for k, x in v.items()) + "}"
    return json.dumps(str(v))


def _comment(text: str | None) -> list[str]:
    return [f"# {line}".rstrip() for line in inspect.cleandoc(text or "").splitlines()]


def _keys(model: BaseModel, site: dict[str, Any]) -> list[str]:
    lines = []
    for name, field in type(model).model_fields.items():
        if isinstance(getattr(model, name), BaseModel) or name in SKIPPED or (name == "options" and name in site):
            continue  # sections, and a driver's options, are tables of their own
        value = site.get(name, getattr(model, name))
        value = value.model_dump(mode="json") if isinstance(value, BaseModel) else value
        if isinstance(value, Path):
            value = str(value)
        note = "  # the site's own" if name in site else ""
        if field.description:
            note += ("  #" if not note else ";") + f" {field.description}"
        if value is None:
            lines.append(f"# {name} = ...{note or '  # unset by default'}")
        elif isinstance(value, dict) and not value:
            lines.append(f"# [{name}] ...{note or '  # none by default'}")
        else:
            lines.append(f"{name} = {_value(value)}{note}")
    return lines


def example_toml() -> str:
    """The text of ``deploy/contourd.toml``."""
    defaults = DaemonConfig.model_construct()  # the defaults, whatever the environment says
    out = ["# contourd's configuration, written from its schema (python -m protocol.config_example):",
           "# every key with its default but those marked as the site's own. Environment variables",
           "# override the file (CONTOUR_ROBOT_ID, CONTOUR_TASK__DURATION, ...), flags override both.",
           f"# A SIGHUP (systemctl reload contourd) applies {', '.join(RELOADABLE)}; the rest needs a restart.", ""]
    out += _keys(defaults, SITE)
    for name, field in DaemonConfig.model_fields.items():
        section = getattr(defaults, name)
        if not isinstance(section, BaseModel) or name in SKIPPED:
            continue
        site = SITE.get(name, {})
        out += ["", *_comment(type(section).__doc__), f"[{name}]", *_keys(section, site)]
        options = site.get("options")
        if options:
            out += [f"[{name}.options]", *(f"{k} = {_value(v)}" for k, v in options.items())]
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    sys.stdout.write(example_toml())
