"""Camera views of a planar target, written as text: the goals users type, and the scenes of the simulation.

A :class:`ViewSpec` ``d=0.7,slant=30,tilt=45,roll=10`` is a camera pose in the target frame ``o``
(metres and degrees): the camera at distance ``d`` from the target origin, looking at it, its line of
sight at ``slant`` from the target normal, the slant leaning towards the direction at ``tilt`` about
the normal from the target's x axis, and rolled by ``roll`` about its optical axis.

Roll 0 is defined without a singularity at slant 0: start from the fronto-parallel camera (camera at
``d z_o``, ``z_c = -z_o``, ``x_c = x_o``, ``y_c = -y_o``), rotate it about the object origin by
``slant`` about the in-plane axis ``a = (-sin tilt, cos tilt, 0)``, then roll it about its own
optical axis. At slant 0 the tilt has no effect, as it should.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from protocol.frames import rot_z, transform

FloatArray = NDArray[np.float64]

_FIELDS = ("d", "slant", "tilt", "roll")
FRONTO_PARALLEL = np.diag([1.0, -1.0, -1.0])  # oRc of the fronto-parallel camera


@dataclass(frozen=True)
class ViewSpec:
    """Distance ``d`` (m, > 0), ``slant`` (deg, in [0, 90)), ``tilt`` and ``roll`` (deg)."""

    d: float
    slant: float
    tilt: float = 0.0
    roll: float = 0.0

    def __post_init__(self) -> None:
        for name in _FIELDS:
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name} must be finite, got {getattr(self, name)}")
        if self.d <= 0:
            raise ValueError(f"d must be > 0 m, got {self.d}")
        if not 0 <= self.slant < 90:
            raise ValueError(f"slant must be within [0, 90) degrees, got {self.slant}")

    @classmethod
    def parse(cls, text: str) -> ViewSpec:
        """Read ``"d=0.7,slant=30,tilt=45,roll=10"``; ``tilt`` and ``roll`` default to 0."""
        values: dict[str, float] = {}
        for item in text.split(","):
            key, sep, raw = item.partition("=")
            key = key.strip()
            if not sep or not key:
                raise ValueError(f"bad view spec {text!r}: expected key=value items like d=0.7,slant=30")
            if key not in _FIELDS:
                raise ValueError(f"bad view spec {text!r}: unknown key {key!r} (keys: {', '.join(_FIELDS)})")
            if key in values:
                raise ValueError(f"bad view spec {text!r}: {key!r} given twice")
            try:
                values[key] = float(raw)
            except ValueError:
                raise ValueError(f"bad view spec {text!r}: {key}={raw.strip()!r} is not a number") from None
        missing = [k for k in ("d", "slant") if k not in values]
        if missing:
            raise ValueError(f"bad view spec {text!r}: missing {', '.join(missing)}")
        return cls(**values)

    def __str__(self) -> str:
        return f"d={self.d:g},slant={self.slant:g},tilt={self.tilt:g},roll={self.roll:g}"

    def oTc(self) -> FloatArray:
        """The camera pose in the target frame, 4x4 (OpenCV camera axes)."""
        t = math.radians(self.tilt)
        axis = np.array([-math.sin(t), math.cos(t), 0.0])
        oRa = Rotation.from_rotvec(math.radians(self.slant) * axis).as_matrix()
        oRc = oRa @ FRONTO_PARALLEL @ rot_z(math.radians(self.roll))
        return transform(oRc, oRa @ np.array([0.0, 0.0, self.d]))
