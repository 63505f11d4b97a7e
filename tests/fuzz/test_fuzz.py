"""Every decoder on a wire, fuzzed with hypothesis on a bounded budget (``CONTOUR_FUZZ_EXAMPLES``,
200 a target by default, a quarter of that for CAN; ``python -m tests.fuzz.campaign`` runs a long
campaign and reports the inputs tried)."""

from __future__ import annotations

import os
from collections.abc import Iterator
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings

from drivers.base import LifecycleState
from tests.fuzz import targets

BUDGET = settings(max_examples=int(os.environ.get("CONTOUR_FUZZ_EXAMPLES", "200")), deadline=None,
                  suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])


@BUDGET
@given(targets.serial_input)
def test_serial_frames(data: bytes) -> None:
    targets.serial(data)


@BUDGET
@given(targets.command_input)
def test_command_payloads_parse_or_are_refused(item: tuple[str, bytes]) -> None:
    targets.command_parse(item)


@BUDGET
@given(targets.config_input)
def test_configuration_files_load_or_are_refused(text: str) -> None:
    targets.config(text)


@pytest.fixture(scope="module")
def service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Any]:
    with targets.live_service(tmp_path_factory.mktemp("fuzz-service")) as live:
        yield live


@BUDGET
@given(targets.command_input)
def test_command_payloads_into_the_service_never_crash_it(service: Any, item: tuple[str, bytes]) -> None:
    targets.command_handle(service, item)
    assert service.arm.state is LifecycleState.ACTIVE  # nothing reached the arm's driver to upset it


@pytest.fixture(scope="module")
def can_rig() -> Iterator[tuple[Any, ...]]:
    with targets.live_can_arm() as rig:
        yield rig


@settings(parent=BUDGET, max_examples=max(10, BUDGET.max_examples // 4))
@given(targets.can_input)
def test_can_frames_into_the_host_give_readings_or_typed_errors(can_rig: tuple[Any, ...], frames: list) -> None:
    targets.can_round(can_rig, frames)
