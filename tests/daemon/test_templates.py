"""Taught templates on disk: round trip, names refused, damage reported."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from daemon.templates import Template, TemplateStore
from daemon.vision.appearance import Appearance
from protocol.contour import Contour


def test_round_trip_and_listing(tmp_path: Path) -> None:
    store = TemplateStore(tmp_path)
    assert store.names() == []
    contour = Contour(np.random.default_rng(0).uniform(0, 256, size=(12, 2)))
    store.save("book", Template(contour), "r1")
    store.save("lid", Template(contour.transformed(np.eye(2) * 0.5)), "r1")
    assert store.names() == ["book", "lid"]
    np.testing.assert_array_equal(TemplateStore(tmp_path).load("book").contour.control_points, contour.control_points)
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


def test_a_template_keeps_its_print_and_profiles(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    contour = Contour(rng.uniform(0, 256, size=(12, 2)))
    patch = rng.integers(0, 256, size=(31, 45)).astype(np.uint8)
    mask = np.where(rng.uniform(size=patch.shape) < 0.5, 255, 0).astype(np.uint8)
    appearance = Appearance(rng.uniform(0, 256, size=(20, 2)), rng.integers(0, 256, size=(20, 128)).astype(np.float32),
                            patch, mask, (17, 9))
    profiles = rng.uniform(0, 255, size=(80, 7)).round(2)
    store = TemplateStore(tmp_path)
    store.save("cover", Template(contour, appearance, profiles), "r1")
    again = TemplateStore(tmp_path).load("cover")
    np.testing.assert_array_equal(again.appearance.points, appearance.points)
    np.testing.assert_array_equal(again.appearance.descriptors, appearance.descriptors)
    np.testing.assert_array_equal(again.appearance.patch, patch)
    np.testing.assert_array_equal(again.appearance.mask, mask)
    assert again.appearance.origin == (17, 9)
    store.save("keypoints-only", Template(contour, Appearance(appearance.points, appearance.descriptors)), "r1")
    assert store.load("keypoints-only").appearance.patch is None  # taught before the print was kept
    np.testing.assert_array_equal(again.profiles, profiles)
    store.save("plain", Template(contour), "r1")
    assert store.load("plain").appearance is None and store.load("plain").profiles is None
    (store.root / "torn.json").write_text('{"control_points": [[1, 2], [3, 4], [5, 6]], "profiles": [[1, "x"]]}')
    with pytest.raises(ValueError, match="damaged profiles"):
        store.load("torn")
    record = json.loads((store.root / "cover.json").read_text())
    record["appearance"]["print"]["shape"] = [99, 99]
    (store.root / "cut.json").write_text(json.dumps(record))
    with pytest.raises(ValueError, match="print damaged"):
        store.load("cut")
