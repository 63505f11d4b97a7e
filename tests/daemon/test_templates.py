"""Taught templates on disk: round trip, names refused, damage reported."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from daemon.templates import TemplateStore
from protocol.contour import Contour


def test_round_trip_and_listing(tmp_path: Path) -> None:
    store = TemplateStore(tmp_path)
    assert store.names() == []
    contour = Contour(np.random.default_rng(0).uniform(0, 256, size=(12, 2)))
    store.save("book", contour, "r1")
    store.save("lid", contour.transformed(np.eye(2) * 0.5), "r1")
    assert store.names() == ["book", "lid"]
    np.testing.assert_array_equal(TemplateStore(tmp_path).load("book").control_points, contour.control_points)
    assert not list((tmp_path / "templates").glob("*.tmp"))


def test_bad_names_and_damaged_files(tmp_path: Path) -> None:
    store = TemplateStore(tmp_path)
    with pytest.raises(KeyError, match="not a template name"):
        store.load("../secrets")
    with pytest.raises(KeyError, match="no template named 'x'"):
        store.load("x")
    store.root.mkdir(parents=True)
    (store.root / "bad.json").write_text('{"control_points": [[1, 2], [3]]}')
    with pytest.raises(ValueError, match="no valid control points"):
        store.load("bad")
    (store.root / "worse.json").write_text("{")
    with pytest.raises(ValueError, match="unreadable"):
        store.load("worse")
