"""The ``can`` arm against the emulated CiA 402 drives on a real python-can ``virtual`` bus, in the
lockstep world: joint states and limits against PyBullet's ground truth, the state machine, the
heartbeat consumer, drive faults and their reset, bus-off, lost frames, and malformed frames."""

from __future__ import annotations

import asyncio
import itertools
import socket
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

import can
import numpy as np
import pytest

from drivers import registry
from drivers.base import LifecycleState
from drivers.can import CanArm, DriveFaultError, _Drive
from drivers.clock import VirtualClock
from drivers.errors import DriverConfigError, DriverTimeoutError
from protocol import cia402
from protocol.cia402 import DriveState
from sim.can.rig import DriveRig
from sim.world import World, WorldConfig

QDOT = np.array([0.2, -0.1, 0.1, 0.3, -0.2, 0.25])
_channels = itertools.count()


@asynccontextmanager
async def lockstep(drop_rate: float = 0.0, **options: Any) -> AsyncIterator[tuple[World, VirtualClock, DriveRig, CanArm]]:
    """A world stepped by a virtual clock, its drives on a fresh virtual channel, and a CanArm on it."""
    world = World(WorldConfig())
    clock = VirtualClock(start=world.time, tick=1.0 / world.config.physics_hz)
    unhook = clock.on_advance(world.step)
    channel = f"test-can-{next(_channels)}"
    drives = DriveRig(world, clock, channel=channel, drop_rate=drop_rate)
    drives.attach(clock)
    arm = CanArm(clock=clock, interface="virtual", channel=channel, **options)
    try:
        yield world, clock, drives, arm
    finally:
        arm.close()
        drives.close()
        unhook()
        world.close()


async def run_for(clock: VirtualClock, arm: CanArm, seconds: float, qdot: np.ndarray | None = None) -> None:
    """The 10 Hz loop's part: command (if given) every 0.1 s for ``seconds`` of virtual time."""
    end = clock.now() + seconds
    while clock.now() < end - 1e-9:
        if qdot is not None:
            await arm.command_velocities(qdot)
        await clock.sleep_until(min(end, clock.now() + 0.1))


def test_joint_states_and_limits_match_the_world() -> None:
    async def main() -> None:
        async with lockstep() as (world, clock, drives, arm):
            await arm.configure()
            lower, upper, vmax = world.joint_limits()
            resolution = 2 * np.pi / cia402.DEFAULT_COUNTS_PER_REV
            np.testing.assert_allclose(arm.capabilities.position_lower, lower, atol=resolution)
            np.testing.assert_allclose(arm.capabilities.position_upper, upper, atol=resolution)
            np.testing.assert_allclose(arm.capabilities.velocity_limits, vmax, atol=resolution)
            assert arm.capabilities.feedback_rate == 100.0
            await arm.activate()
            assert {d.state for d in drives.drives} == {DriveState.OPERATION_ENABLED}
            modes = {d.node.get_data(cia402.MODES_DISPLAY, 0) for d in drives.drives}
            assert modes == {bytes([cia402.PROFILE_VELOCITY_MODE])}

            q0 = world.joint_positions()
            state = await arm.read_state()
            np.testing.assert_allclose(state.position, q0, atol=resolution)
            await run_for(clock, arm, 2.0, QDOT)
            state = await arm.read_state()
            # sampled at the last SYNC, at most one SYNC period before now
            assert clock.now() - 0.01 - 1e-9 <= state.timestamp <= clock.now()
            np.testing.assert_allclose(state.velocity, world.joint_velocities(), atol=1e-3)
            status = arm.drive_status()
            assert sorted(status) == [1, 2, 3, 4, 5, 6]
            assert {state for state, _sw, _code in status.values()} == {DriveState.OPERATION_ENABLED}
            assert all(sw & cia402.SW_TARGET_REACHED for _state, sw, _code in status.values())
            assert np.all(np.abs(state.position - world.joint_positions()) <= 0.01 * np.abs(QDOT) + resolution)
            # the joints moved as commanded, less the bus latency (under two SYNC periods)
            moved = world.joint_positions() - q0
            assert np.all(np.abs(moved - 2.0 * QDOT) <= 0.02 * np.abs(QDOT) + 1e-4), moved
            await arm.deactivate()
            assert {d.state for d in drives.drives} == {DriveState.READY_TO_SWITCH_ON}
            np.testing.assert_allclose(world.joint_velocities(), 0.0, atol=1e-3)
            await arm.aclose()

    asyncio.run(main())


def test_a_lost_heartbeat_stops_every_drive_in_the_cycle_it_is_noticed() -> None:
    async def main() -> None:
        async with lockstep() as (world, clock, drives, arm):
            await arm.configure()
            await arm.activate()
            await run_for(clock, arm, 0.5, QDOT)
            drives.silence_heartbeat(3)
            silenced_at = clock.now()
            with pytest.raises(DriverTimeoutError, match="heartbeat from node 3"):
                await run_for(clock, arm, 1.0, QDOT)
            assert arm.state is LifecycleState.ERROR
            stops = [e for e in drives.events if e.what == "quick_stop"]
            assert sorted(e.node for e in stops) == [1, 2, 3, 4, 5, 6]
            # the last heartbeat came at most one period before silencing and is stamped on arrival (by
            # the next SYNC cycle at the latest): noticed within the timeout and two SYNC periods, and
            # every drive got its Quick Stop in that same cycle
            times = [e.t for e in stops]
            assert max(times) - min(times) < 1e-9
            assert silenced_at + arm.heartbeat_timeout - arm.heartbeat_period <= min(times)
            assert max(times) <= silenced_at + arm.heartbeat_timeout + 2 * arm.sync_period
            await clock.sleep_until(clock.now() + 0.1)
            np.testing.assert_allclose(world.joint_velocities(), 0.0, atol=1e-3)
            await arm.stop()  # a safety command is accepted in ERROR

    asyncio.run(main())


def test_a_reset_that_times_out_names_the_silent_node() -> None:
    """A drive that boots and takes its configuration but sends no heartbeat (its firmware's producer
    hung) never shows OPERATIONAL: configure times out, and says which node it waited for."""
    async def main() -> None:
        async with lockstep() as (_world, _clock, drives, arm):
            drives.silence_heartbeat(4)
            with pytest.raises(DriverTimeoutError, match=r"OPERATIONAL heartbeat from node\(s\) \[4\]"):
                await arm.configure()
            assert arm.state is LifecycleState.ERROR

    asyncio.run(main())


def test_a_drive_fault_is_an_error_and_reconfiguring_resets_it_once_the_cause_is_gone() -> None:
    async def main() -> None:
        async with lockstep() as (world, clock, drives, arm):
            await arm.configure()
            await arm.activate()
            await run_for(clock, arm, 0.5, QDOT)
            drives.inject_fault(2, 0x2310)  # continuous over-current
            with pytest.raises(DriveFaultError) as info:
                await run_for(clock, arm, 0.5, QDOT)
            assert (info.value.node_id, info.value.error_code) == (2, 0x2310)
            assert arm.state is LifecycleState.ERROR
            await clock.sleep_until(clock.now() + 0.1)
            np.testing.assert_allclose(world.joint_velocities(), 0.0, atol=1e-3)
            assert drives.drive(2).state is DriveState.FAULT
            assert {d.state for d in drives.drives if d.id != 2} == {DriveState.QUICK_STOP_ACTIVE}

            with pytest.raises(DriveFaultError, match="node 2 stays in FAULT"):
                await arm.configure()  # the cause is still there: the fault reset does not take
            drives.clear_fault(2)
            await arm.configure()  # the daemon's reset: reconfigure runs the CiA 402 fault reset
            assert [e.node for e in drives.events if e.what == "fault_reset"] == [2]
            await arm.activate()
            q0 = world.joint_positions()
            await run_for(clock, arm, 1.0, QDOT)
            assert np.all(np.abs(world.joint_positions() - q0 - QDOT) <= 0.02 * np.abs(QDOT) + 1e-4)
            await arm.aclose()

    asyncio.run(main())


def test_an_operational_heartbeat_from_before_the_boot_up_is_not_the_start_configure_waits_for() -> None:
    """Reconnecting after a fault, the host hears the drives still OPERATIONAL before its reset
    makes them boot; that must not count as the OPERATIONAL it then waits for (a reset in the
    daemon's drive-fault test once went on, and found node 1 PRE-OPERATIONAL)."""
    arm = CanArm(clock=VirtualClock(), interface="virtual", channel=f"test-can-{next(_channels)}")
    drive = _Drive(1, None)  # type: ignore[arg-type]  # the heartbeat consumer's record of node 1; no bus needed
    for state, seen in ((5, True), (0, False), (127, False), (5, True)):  # before the reset, boot-up, started
        arm._on_heartbeat(drive, state)
        assert drive.operational_seen is seen, state


def test_bus_off_is_noticed_and_the_arm_recovers_when_the_bus_is_back() -> None:
    async def main() -> None:
        async with lockstep() as (world, clock, drives, arm):
            await arm.configure()
            await arm.activate()
            await run_for(clock, arm, 0.3, QDOT)
            drives.set_bus_off()
            with pytest.raises(DriverTimeoutError):
                await run_for(clock, arm, 1.0, QDOT)
            # cut off from the host, every drive stopped itself on its target timeout
            assert sorted(e.node for e in drives.events if e.what == "stopped") == [1, 2, 3, 4, 5, 6]
            assert {d.error_code for d in drives.drives} == {cia402.RPDO_TIMEOUT_CODE}
            np.testing.assert_allclose(world.joint_velocities(), 0.0, atol=1e-3)
            drives.set_bus_off(False)
            await arm.configure()
            await arm.activate()
            await run_for(clock, arm, 0.3, QDOT)
            assert np.all(np.abs(world.joint_velocities() - QDOT) < 1e-3)
            await arm.aclose()

    asyncio.run(main())


def test_lost_frames_and_malformed_pdos_lose_nothing_else() -> None:
    async def main() -> None:
        async with lockstep(drop_rate=0.05) as (world, clock, drives, arm):
            await arm.configure()
            await arm.activate()
            q0 = world.joint_positions()
            with can.Bus(interface="virtual", channel=drives.channel) as rogue:
                rogue.send(can.Message(arbitration_id=cia402.tpdo1_cob_id(4), data=b"\x01\x02\x03", is_extended_id=False))
                await run_for(clock, arm, 2.0, QDOT)
            assert arm.bad_frames == 1
            assert drives.faults.dropped > 50
            moved = world.joint_positions() - q0
            assert np.all(np.abs(moved - 2.0 * QDOT) <= 0.03 * np.abs(QDOT) + 1e-4), moved
            await arm.aclose()

    asyncio.run(main())


def test_options_are_checked_and_the_registry_builds_the_arm_from_them() -> None:
    cls = registry.get_arm_class("can")
    assert cls is CanArm
    arm = cls.from_options(VirtualClock(), {"interface": "socketcand", "channel": "127.0.0.1:29536",
                                            "node_ids": [11, 12, 13, 14, 15, 16], "sync_rate": 200.0})
    assert arm._bus_kwargs == {"interface": "socketcand", "channel": "can0", "host": "127.0.0.1", "port": 29536,
                               "tcp_tune": True}  # no Nagle: a cycle's small frames would wait for an ACK
    untuned = cls.from_options(VirtualClock(), {"interface": "socketcand", "channel": "127.0.0.1:29536",
                                                "bus_options": {"tcp_tune": False}})
    assert untuned._bus_kwargs["tcp_tune"] is False
    assert arm.sync_period == 0.005 and arm.node_ids == [11, 12, 13, 14, 15, 16]
    with pytest.raises(DriverConfigError, match="bad options"):
        cls.from_options(VirtualClock(), {"chanel": "can0"})
    with pytest.raises(DriverConfigError, match="node_ids"):
        CanArm(clock=VirtualClock(), node_ids=[1, 1])
    with pytest.raises(DriverConfigError, match="heartbeat_timeout"):
        CanArm(clock=VirtualClock(), heartbeat_period=0.5, heartbeat_timeout=0.25)


def _af_can_missing() -> str | None:
    family = getattr(socket, "AF_CAN", None)
    if family is None:
        return "this Python has no socket.AF_CAN"
    try:
        socket.socket(family, socket.SOCK_RAW, socket.CAN_RAW).close()
    except OSError as err:
        return f"the kernel has no CAN sockets (AF_CAN: {err.strerror})"
    try:
        socket.if_nametoindex("vcan0")
    except OSError:
        return "no vcan0 interface (modprobe vcan; ip link add vcan0 type vcan; ip link set up vcan0)"
    return None


@pytest.mark.skipif(_af_can_missing() is not None, reason=f"socketcan needs AF_CAN: {_af_can_missing()}")
def test_socketcan_on_vcan0() -> None:
    """The interface of a real arm; runs where the kernel has CAN and a vcan0 interface."""

    async def main() -> None:
        world = World(WorldConfig())
        clock = VirtualClock(start=world.time, tick=1.0 / world.config.physics_hz)
        unhook = clock.on_advance(world.step)
        drives = DriveRig(world, clock, interface="socketcan", channel="vcan0")
        drives.attach(clock)
        arm = CanArm(clock=clock, interface="socketcan", channel="vcan0")
        try:
            await arm.configure()
            await arm.activate()
            await run_for(clock, arm, 1.0, QDOT)
            np.testing.assert_allclose((await arm.read_state()).velocity, QDOT, atol=1e-3)
            await arm.aclose()
        finally:
            arm.close()
            drives.close()
            unhook()
            world.close()

    asyncio.run(main())
