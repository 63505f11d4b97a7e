"""The conformance checks as pytest tests, for a third party's CI (and ours).

Import the tests into a test module and provide the ``conformance_subject`` fixture: a function that
returns an async context manager yielding a :class:`~drivers.conformance.checks.Subject` with the
drivers under test, unconfigured::

    # tests/test_acme_conformance.py
    import pytest
    from drivers.conformance.checks import Subject
    from drivers.conformance.pytest_suite import conformance_results, test_conformance  # noqa: F401

    @pytest.fixture(scope="module")
    def conformance_subject():
        @contextlib.asynccontextmanager
        async def make():
            clock = MonotonicClock()
            yield Subject(clock=clock, arm=AcmeArm(clock=clock, port="/dev/ttyACM0"))
        return make

Every check becomes one test, ``test_conformance[<role>.<check>]``, failed or skipped with the
suite's reason. The checks run once per subject, in their order on the same drivers (they build on
each other: configured once, closed at the end), in one event loop: ``conformance_results`` does
that the first time a test asks; a fixture parametrized over several subjects runs them all.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from contextlib import AbstractAsyncContextManager

import pytest

from drivers.conformance.checks import CHECKS, Outcome, Result, Subject, run_checks

SubjectFactory = Callable[[], AbstractAsyncContextManager[Subject]]


async def _run(make: SubjectFactory) -> dict[str, Result]:
    async with make() as subject:
        return {result.check: result for result in await run_checks(subject)}


@pytest.fixture(scope="module")
def conformance_results(conformance_subject: SubjectFactory) -> dict[str, Result]:
    """Every check's result on the subject, run once for the module."""
    return asyncio.run(_run(conformance_subject))


@pytest.mark.parametrize("check", [c.name for c in CHECKS])
def test_conformance(conformance_results: dict[str, Result], check: str) -> None:
    result = conformance_results[check]
    if result.outcome is Outcome.SKIP:
        pytest.skip(result.reason)
    if result.outcome is Outcome.FAIL:
        pytest.fail(result.reason, pytrace=False)
