"""Taught templates on disk: one JSON file per name in ``<data_dir>/templates``, written atomically.

A template is the contour the tracker saw at the goal (its control points, pixels) plus when and by
which robot it was taught. Files are replaced by rename, so a crash mid-write leaves the old
template or the new one, never half of either, and templates survive restarts.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np
from pydantic import TypeAdapter, ValidationError

from protocol.contour import Contour
from protocol.messages import TemplateName

_NAME = TypeAdapter(TemplateName)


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

    def save(self, name: str, contour: Contour, robot_id: str) -> Path:
        path = self._path(name)
        self.root.mkdir(parents=True, exist_ok=True)
        record = {"name": name, "robot_id": robot_id, "taught_unix_s": time.time(),
                  "control_points": contour.control_points.tolist()}
        tmp = path.with_suffix(".json.tmp")
        with open(tmp, "w") as fh:
            json.dump(record, fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
        return path

    def load(self, name: str) -> Contour:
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
        return Contour(points)

    def names(self) -> list[str]:
        if not self.root.is_dir():
            return []
        return sorted(p.stem for p in self.root.glob("*.json"))
