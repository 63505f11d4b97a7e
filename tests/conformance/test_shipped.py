"""The conformance suite against every backend the project ships: ``pybullet``, ``vme`` (emulated
boards on virtual serial lines), ``can`` (emulated drives on a ``virtual`` bus) and ``opencv`` on a
video file written here, through the same pytest module a third party imports.

Each backend passes every check that applies; the checks skipped are exactly those listed in
:data:`EXPECTED_SKIPS`, each for the reason given there.
"""

from __future__ import annotations

from collections.abc import AsyncIterator, Callable
from contextlib import AbstractAsyncContextManager, asynccontextmanager
from pathlib import Path

import pytest

from drivers.clock import MonotonicClock
from drivers.conformance.checks import CHECKS, Hooks, Outcome, Result, Subject
from drivers.conformance.pytest_suite import conformance_results, test_conformance  # noqa: F401
from drivers.opencv import OpenCvFrameGrabber
from sim.conformance import subject
from tests.videos import write_disc_video

GRABBER = {c.name for c in CHECKS if c.role == "frame_grabber"}
ARM = {c.name for c in CHECKS if c.role == "arm"}

EXPECTED_SKIPS: dict[str, set[str]] = {
    # the world is in process: no link to cut
    "pybullet": {"frame_grabber.stuck_link", "arm.stuck_link"},
    "vme": set(),
    # an arm alone
    "can": GRABBER,
    # a grabber alone, on a file: it cannot be shown an empty scene, nor have its link cut
    "opencv": ARM | {"frame_grabber.no_object", "frame_grabber.stuck_link"},
}


def _opencv(path: Path) -> Callable[[], AbstractAsyncContextManager[Subject]]:
    @asynccontextmanager
    async def make() -> AsyncIterator[Subject]:
        clock = MonotonicClock()  # as the daemon runs a real-time backend; the file plays at its 25 fps
        hooks = Hooks(absent={"hide_object": "a video file shows what was recorded", "cut_link": "a file has no link"})
        yield Subject(clock=clock, frame_grabber=OpenCvFrameGrabber(clock=clock, source=str(path), loop=True),
                      hooks=hooks)

    return make


@pytest.fixture(scope="module", params=sorted(EXPECTED_SKIPS))
def conformance_subject(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory):
    if request.param == "opencv":
        path = tmp_path_factory.mktemp("video") / "disc.avi"
        write_disc_video(path)
        return _opencv(path)
    return lambda: subject(request.param)


def test_only_the_expected_checks_are_skipped(conformance_subject, conformance_results: dict[str, Result],  # noqa: F811
                                              request: pytest.FixtureRequest) -> None:
    backend = request.node.callspec.params["conformance_subject"]
    skipped = {name for name, r in conformance_results.items() if r.outcome is Outcome.SKIP}
    assert skipped == EXPECTED_SKIPS[backend]
    assert all(r.reason for r in conformance_results.values() if r.outcome is Outcome.SKIP)
