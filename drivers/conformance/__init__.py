"""The driver conformance suite: does a backend behave as the daemon assumes?

One set of checks (:mod:`drivers.conformance.checks`) runs against any :class:`~drivers.base.FrameGrabber`
and :class:`~drivers.base.Arm`, given as a :class:`~drivers.conformance.checks.Subject`: the drivers
(still ``UNCONFIGURED``), the clock they run on, and optional :class:`~drivers.conformance.checks.Hooks`
for what only the rig's owner can do (show a scene with no object, cut a link). Checks without the
hook they need are skipped, with the reason.

Two ways to run it:

- ``python -m drivers.conformance --frame-grabber NAME --arm NAME [--option KEY=VALUE ...]`` builds
  the backends by registry name (:mod:`drivers.conformance.__main__`) and prints one line per check;
- a third party's pytest run imports the parametrized tests of :mod:`drivers.conformance.pytest_suite`
  and provides a ``conformance_subject`` fixture.
"""
