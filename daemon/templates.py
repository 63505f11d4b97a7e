"""Taught templates on disk: one JSON file per name in ``<data_dir>/templates``, written atomically.

A template is the contour the tracker saw at the goal (its control points, pixels), the object's
appearance inside it if it carries print (keypoints and descriptors, to find it again in clutter),
plus when and by which robot it was taught. Files are replaced by rename, so a crash mid-write leaves the old
template or the new one, never half of either, and templates survive restarts.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from pydantic import TypeAdapter, ValidationError

from daemon.vision.appearance import Appearance
from protocol.contour import Contour
from protocol.messages import TemplateName

_NAME = TypeAdapter(TemplateName)


@dataclass(frozen=True)
class Template:
    """A taught view: the contour, the object's appearance inside it (None for an object without
    print), and the grey profiles across it at the tracker's samples (None if not learnt)."""

    contour: Contour
    appearance: Appearance | None = None
    profiles: NDArray[np.float64] | None = None


class TemplateStore:
    """Templates by name under ``root`` (created on first use)."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root).expanduser() / "templates"

    def _path(self, name: str) -> Path:
        try:
            _NAME.validate_python(name)
        except ValidationError:
            raise KeyError(f"not a template name: {name!r}") from None
        return self.root / f"{name}.json"

    def save(self, name: str, template: Template, robot_id: str) -> Path:
        path = self._path(name)
        self.root.mkdir(parents=True, exist_ok=True)
        record = {"name": name, "robot_id": robot_id, "taught_unix_s": time.time(),
                  "control_points": template.contour.control_points.tolist()}
        if template.appearance is not None:
            record["appearance"] = template.appearance.to_json()
        if template.profiles is not None:
            record["profiles"] = np.round(template.profiles, 2).tolist()
        tmp = path.with_suffix(".json.tmp")
        with open(tmp, "w") as fh:
            json.dump(record, fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
        return path

    def load(self, name: str) -> Template:
        """The template ``name``; ``KeyError`` if there is none, ``ValueError`` if its file is damaged."""
        path = self._path(name)
        try:
            record = json.loads(path.read_text())
        except FileNotFoundError:
            raise KeyError(f"no template named {name!r} (taught: {', '.join(self.names()) or 'none'})") from None
        except (OSError, json.JSONDecodeError) as err:
            raise ValueError(f"template {name!r} at {path} is unreadable: {err}") from None
        try:
            points = np.asarray(record.get("control_points"), dtype=float)
        except (TypeError, ValueError):
            points = np.empty(0)
        if points.ndim != 2 or points.shape[1] != 2 or not np.all(np.isfinite(points)):
            raise ValueError(f"template {name!r} at {path} has no valid control points")
        appearance = None
        if record.get("appearance") is not None:
            try:
                appearance = Appearance.from_json(record["appearance"])
            except ValueError as err:
                raise ValueError(f"template {name!r} at {path}: {err}") from None
        profiles = None
        if record.get("profiles") is not None:
            try:
                profiles = np.asarray(record["profiles"], dtype=float)
            except (TypeError, ValueError):
                profiles = np.empty(0)
            if profiles.ndim != 2 or not np.all(np.isfinite(profiles)):
                raise ValueError(f"template {name!r} at {path} has damaged profiles")
        return Template(Contour(points), appearance, profiles)

    def names(self) -> list[str]:
        if not self.root.is_dir():
            return []
        return sorted(p.stem for p in self.root.glob("*.json"))
