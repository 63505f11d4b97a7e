"""Fuzz targets: every decoder that takes input from a wire, and the contract each must keep.

A target takes one generated input and either accepts it (a valid message) or refuses it with the
decoder's typed error; anything else (another exception, a crash, an invalid value passed on)
fails the target. The strategies are hypothesis's; ``tests/fuzz/test_fuzz.py`` runs each with a
bounded budget in the default suite and ``python -m tests.fuzz.campaign`` with a large one.

- ``serial``: bytes into the VME deframer and frame decoder, and every message body parser;
- ``can``: CAN frames of any id and payload onto the bus of an active :class:`~drivers.can.CanArm`
  (its TPDOs, heartbeats, SDO replies, EMCY, NMT, SYNC ids among them): the arm's readings stay
  finite or the driver reports a typed error;
- ``command``: any bytes and any JSON as the payload of any verb, into the daemon's request
  parser and the service's command handler: an error reply or a valid command, never a crash,
  never a phase change on a refusal;
- ``config``: any text, and TOML made of the schema's keys with values of every type, into the
  configuration loader: a configuration or a :class:`~protocol.config.ConfigError`.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import string
import tempfile
import threading
import typing
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
from hypothesis import strategies as st

from drivers.base import bring_up
from drivers.errors import DriverError
from protocol import vme
from protocol.config import ConfigError, DaemonConfig, load
from protocol.messages import REQUESTS, Phase, parse_request

# -- serial ---------------------------------------------------------------------------------------

_PARSERS = [
    vme.Hello.parse, vme.Configure.parse, vme.EdgeChunk.parse, vme.RawRequest.parse, vme.RawRow.parse,
    vme.RawEnd.parse, vme.Enable.parse, vme.Watchdog.parse, vme.BoardError.parse, vme.parse_hello_reply,
    lambda b: vme.Search.parse(b, 20), lambda b: vme.State.parse(b, 6), lambda b: vme.Velocity.parse(b, 6),
]

serial_input = st.one_of(st.binary(max_size=600),
                         st.lists(st.binary(max_size=80), max_size=8).map(lambda parts: b"\x00".join(parts)))


def serial(data: bytes) -> None:
    for chunk in vme.Deframer().feed(data + b"\x00"):
        try:
            vme.decode_frame(chunk)
        except vme.ProtocolError:
            pass
    for parse in _PARSERS:
        try:
            parse(data)
        except vme.MessageError:
            pass


# -- commands -------------------------------------------------------------------------------------

json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=40),
    lambda inner: st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=12), inner, max_size=5),
    max_leaves=20)
_FIELDS = ["name", "goal", "duration", "template", "to", "joints", "key"]
request_objects = st.dictionaries(st.sampled_from(_FIELDS) | st.text(max_size=8), json_values, max_size=4)
command_input = st.tuples(
    st.sampled_from([*REQUESTS, "fly", "", "teach/x", "*"]),
    st.one_of(st.binary(max_size=300), json_values.map(lambda v: json.dumps(v).encode()),
              request_objects.map(lambda v: json.dumps(v, allow_nan=True).encode())))


def command_parse(item: tuple[str, bytes]) -> None:
    verb, payload = item
    try:
        parse_request(verb, payload)
    except ValueError:
        pass


def command_handle(service, item: tuple[str, bytes]) -> None:
    """Into a live service: an error reply leaves the phase alone; an accepted one is stopped again."""
    verb, payload = item
    before = service.phase
    reply = service.handle(verb, payload)
    if not hasattr(reply, "ok"):
        reply.cancel()  # a reset waiting for the next cycle: not this target's concern
        return
    if not reply.ok:
        assert service.phase is before, (verb, payload, service.phase)
        assert reply.error
    elif service.phase not in (Phase.IDLE, Phase.ESTOP):
        service.handle("stop", b"")
    if service.phase is Phase.ESTOP:
        service.handle("reset", b"")


# -- configuration --------------------------------------------------------------------------------

def _toml_value(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value) if np.isfinite(value) else ("nan" if value != value else ("inf" if value > 0 else "-inf"))
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    return json.dumps(str(value))


def _fields(annotation: object) -> list[str]:
    for candidate in (annotation, *typing.get_args(annotation)):  # Sim | None -> Sim
        if hasattr(candidate, "model_fields"):
            return list(candidate.model_fields)
    return []


_SECTIONS = {name: _fields(DaemonConfig.model_fields[name].annotation)
             for name in ("zenoh", "vision", "task", "servo", "limits", "model", "sim", "frame_grabber", "arm")}
scalars = st.one_of(st.booleans(), st.integers(-10**6, 10**6), st.floats(), st.text(max_size=20))
toml_values = st.one_of(scalars, st.lists(scalars, max_size=4))
config_input = st.one_of(
    st.text(alphabet=string.printable, max_size=300),
    st.lists(st.tuples(st.sampled_from(sorted(_SECTIONS)), st.sampled_from(sum(_SECTIONS.values(), []) + ["zz"]),
                       toml_values), max_size=6).map(
        lambda items: "".join(f"[{section}]\n{key} = {_toml_value(value)}\n" for section, key, value in
                              {(s, k): (s, k, v) for s, k, v in items}.values())),
)


def config(text: str) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "fuzz.toml"
        path.write_text(text)
        try:
            load(path)
        except ConfigError as err:
            assert str(err)


# -- CAN ------------------------------------------------------------------------------------------

can_ids = st.one_of(st.integers(0, 0x7FF),
                    st.sampled_from([base + node for base in (0x000, 0x080, 0x180, 0x280, 0x580, 0x700)
                                     for node in range(0, 8)]))
can_input = st.lists(st.tuples(can_ids, st.binary(max_size=8)), min_size=1, max_size=12)


async def can(arm, attacker, clock, frames: list[tuple[int, bytes]]) -> None:
    """Frames onto the arm's bus, one SYNC period apart; every reading finite or a typed error."""
    import can as pycan

    from drivers.errors import DriverError

    for can_id, data in frames:
        attacker.send(pycan.Message(arbitration_id=can_id, data=data, is_extended_id=False))
        await clock.sleep_until(clock.now() + 0.01)
        try:
            state = await arm.read_state()
        except DriverError:
            return  # refused or faulted, typed: the daemon stops and goes to fault
        assert np.all(np.isfinite(state.position)) and np.all(np.isfinite(state.velocity))


# -- the live parts the service and CAN targets run against ----------------------------------------

@contextlib.contextmanager
def live_service(data_dir: Path) -> Iterator[Any]:
    """A service on the simulated world whose loop is not running: its command handler alone."""
    from protocol.views import ViewSpec
    from sim.service_rig import service_rig

    loop = asyncio.new_event_loop()
    views = [ViewSpec.parse(v).oTc() for v in ("d=0.5,slant=15,tilt=0,roll=0", "d=0.58,slant=30,tilt=40,roll=12")]
    context = service_rig(load(None), views, data_dir=data_dir, run=False)
    rig = loop.run_until_complete(context.__aenter__())
    try:
        yield rig.service
    finally:
        loop.run_until_complete(context.__aexit__(None, None, None))
        loop.close()


@contextlib.contextmanager
def live_can_arm() -> Iterator[tuple[Any, ...]]:
    """An active CAN arm on emulated drives in lockstep, a second bus handle to inject frames from,
    and the exceptions raised in library threads meanwhile."""
    import can as pycan

    from sim.backend import SimRig
    from sim.can.rig import lockstep_can_arm

    loop = asyncio.new_event_loop()
    sim = SimRig()
    context = lockstep_can_arm(sim.world, sim.clock)
    arm, drives = loop.run_until_complete(context.__aenter__())
    attacker = pycan.Bus(interface="virtual", channel=drives.channel)
    errors: list[BaseException] = []
    previous = threading.excepthook
    threading.excepthook = lambda hook_args: errors.append(hook_args.exc_value)
    try:
        yield loop, arm, attacker, sim.clock, errors
    finally:
        threading.excepthook = previous
        attacker.shutdown()
        try:
            loop.run_until_complete(context.__aexit__(None, None, None))
        except DriverError:
            pass  # fuzzed frames may leave a drive unwilling to leave Operation Enabled; the arm closed anyway
        finally:
            sim.close()
            loop.close()


def can_round(rig: tuple[Any, ...], frames: list[tuple[int, bytes]]) -> None:
    """One CAN example: recover an arm an earlier example faulted (as the daemon's reset does)."""
    from drivers.base import LifecycleState
    from drivers.errors import DriverError

    loop, arm, attacker, clock, errors = rig
    if arm.state is LifecycleState.ERROR:
        try:
            loop.run_until_complete(bring_up(arm))
        except DriverError:  # a spoofed SDO reply can foil a reconfigure too: refused, typed, try again later
            return
    loop.run_until_complete(can(arm, attacker, clock, frames))
    assert errors == [], errors  # nothing raised in canopen's or python-can's threads
