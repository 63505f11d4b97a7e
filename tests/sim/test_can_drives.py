"""The emulated drives across processes: the socketcand server with python-can's stock client, and
``python -m sim drives`` stepping the world in wall time while a host process drives the arm and is
killed mid-motion. Times are measured by the emulator, stillness by PyBullet."""

from __future__ import annotations

import asyncio
import json
import queue
import socket
import subprocess
import sys
import threading
from pathlib import Path
from typing import IO, Any

import can

from sim.can.socketcand import SocketcandServer, format_frame, parse_send


def test_send_commands_parse_and_frames_format_as_socketcand_does() -> None:
    msg = parse_send("< send 201 6 f 0 0 0 10 27 >")
    assert (msg.arbitration_id, bytes(msg.data), msg.is_extended_id) == (0x201, bytes([15, 0, 0, 0, 16, 39]), False)
    assert parse_send("< send 1ABCDEF0 0 >").is_extended_id
    frame = can.Message(arbitration_id=0x181, data=b"\x00\x11\xff", timestamp=12.5, is_extended_id=False)
    assert format_frame(frame) == "< frame 181 12.500000 0011FF >"


def test_python_cans_socketcand_client_reaches_the_virtual_bus_and_bad_commands_lose_nothing() -> None:
    async def main() -> None:
        server = SocketcandServer("test-socketcand")
        host, port = await server.start()
        try:
            with can.Bus(interface="virtual", channel="test-socketcand") as drives_side:
                client = await asyncio.to_thread(can.Bus, interface="socketcand", channel="can0", host=host, port=port)
                try:
                    await asyncio.sleep(0.05)  # let the server open the client's bus before frames flow
                    client.send(can.Message(arbitration_id=0x601, data=b"\x40\x00\x10\x00", is_extended_id=False))
                    got = await asyncio.to_thread(drives_side.recv, 5.0)
                    assert got is not None and (got.arbitration_id, bytes(got.data)) == (0x601, b"\x40\x00\x10\x00")
                    drives_side.send(can.Message(arbitration_id=0x581, data=b"\x4b\x00\x10\x00\x92\x01", is_extended_id=False))
                    back = await asyncio.to_thread(client.recv, 5.0)
                    assert back is not None and (back.arbitration_id, bytes(back.data)) == (0x581, b"\x4b\x00\x10\x00\x92\x01")
                finally:
                    client.shutdown()

                raw = await asyncio.to_thread(socket.create_connection, (host, port), 5.0)
                with raw:
                    handshake = [b"< open can0 >", b"< rawmode >"]
                    assert await asyncio.to_thread(raw.recv, 64) == b"< hi >"
                    for line in handshake:
                        raw.sendall(line)
                        assert await asyncio.to_thread(raw.recv, 64) == b"< ok >"
                    raw.sendall(b"< send zz 1 00 >< send 123 3 1 2 >< send 123 2 a b >")
                    got = await asyncio.to_thread(drives_side.recv, 5.0)
                    assert got is not None and (got.arbitration_id, bytes(got.data)) == (0x123, b"\x0a\x0b")
                    assert server.bad_commands == 2
        finally:
            await server.close()

    asyncio.run(main())


HOST = """
import asyncio, sys
import numpy as np
from drivers.can import CanArm
from drivers.clock import MonotonicClock

async def main():
    arm = CanArm(clock=MonotonicClock(), interface="socketcand", channel=sys.argv[1])
    await arm.configure()
    await arm.activate()
    qdot = np.array([0.2, -0.15, 0.1, 0.3, -0.25, 0.2])
    announced = False
    while True:
        await arm.command_velocities(qdot)
        state = await arm.read_state()
        if not announced and np.all(np.abs(state.velocity - qdot) < 0.01):
            print("moving", flush=True)
            announced = True
        await asyncio.sleep(0.1)

asyncio.run(main())
"""


FAULTY_HOST = """
import asyncio, sys
import numpy as np
from drivers.can import CanArm, DriveFaultError
from drivers.clock import MonotonicClock

async def main():
    arm = CanArm(clock=MonotonicClock(), interface="socketcand", channel=sys.argv[1])
    await arm.configure()
    await arm.activate()
    qdot = np.array([0.2, -0.15, 0.1, 0.3, -0.25, 0.2])
    print("moving", flush=True)
    try:
        while True:
            await arm.command_velocities(qdot)
            await asyncio.sleep(0.1)
    except DriveFaultError as err:
        print("fault", err.node_id, hex(err.error_code), arm.state.value, flush=True)
    await arm.stop()
    sys.stdin.readline()  # the cause is gone: reset, as the daemon's reset does
    await arm.configure()
    await arm.activate()
    await arm.command_velocities(qdot)
    await asyncio.sleep(0.5)
    print("recovered", np.abs((await arm.read_state()).velocity - qdot).max(), flush=True)
    await arm.aclose()

asyncio.run(main())
"""


def _lines(stream: IO[str], into: queue.Queue[dict[str, Any]]) -> None:
    for line in stream:
        into.put(json.loads(line))


def _next(events: queue.Queue[dict[str, Any]], kind: str, timeout: float = 60.0) -> dict[str, Any]:
    while True:
        event = events.get(timeout=timeout)
        if event["event"] == kind:
            return event


def test_every_drive_stops_within_250_ms_of_the_host_being_killed(tmp_path: Path) -> None:
    ready = tmp_path / "drives.json"
    command = [sys.executable, "-m", "sim", "drives", "--view", "d=0.5,slant=15", "--socketcand", "127.0.0.1:0",
               "--ready-file", str(ready)]
    with (open(tmp_path / "drives.err", "w") as drives_err,
          subprocess.Popen(command, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=drives_err,
                           text=True) as drives):
        assert drives.stdin is not None and drives.stdout is not None
        events: queue.Queue[dict[str, Any]] = queue.Queue()
        threading.Thread(target=_lines, args=(drives.stdout, events), daemon=True).start()
        try:
            endpoint = _next(events, "ready")["channel"]
            assert json.loads(ready.read_text())["channel"] == endpoint
            with (open(tmp_path / "host.err", "w") as host_err,
                  subprocess.Popen([sys.executable, "-c", HOST, endpoint], stdout=subprocess.PIPE, stderr=host_err,
                                   text=True) as host):
                assert host.stdout is not None
                assert host.stdout.readline().strip() == "moving", (tmp_path / "host.err").read_text()
                host.kill()
                assert host.wait() == -9
            stopped = {}
            while len(stopped) < 6:
                event = _next(events, "stopped", timeout=10.0)
                stopped[event["node"]] = event["since_last_target_s"]
            print("stopped after the last target (s):", stopped)
            assert sorted(stopped) == [1, 2, 3, 4, 5, 6]
            assert all(0.2 <= since <= 0.25 for since in stopped.values()), stopped
            drives.stdin.write("status\n")
            drives.stdin.flush()
            status = _next(events, "status", timeout=10.0)
            assert max(abs(v) for v in status["joint_velocities"]) < 1e-3
            assert set(status["drive_states"].values()) == {"FAULT"}
        finally:
            drives.terminate()
            drives.stdin.close()
        assert drives.wait(timeout=20) == 0, (tmp_path / "drives.err").read_text()


def test_a_drive_fault_injected_in_the_emulator_faults_the_host_which_recovers_once_cleared(tmp_path: Path) -> None:
    command = [sys.executable, "-m", "sim", "drives", "--socketcand", "127.0.0.1:0"]
    with (open(tmp_path / "drives.err", "w") as drives_err,
          subprocess.Popen(command, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=drives_err,
                           text=True) as drives):
        assert drives.stdin is not None and drives.stdout is not None
        events: queue.Queue[dict[str, Any]] = queue.Queue()
        threading.Thread(target=_lines, args=(drives.stdout, events), daemon=True).start()

        def tell(line: str) -> None:
            drives.stdin.write(line + "\n")
            drives.stdin.flush()

        try:
            endpoint = _next(events, "ready")["channel"]
            with (open(tmp_path / "host.err", "w") as host_err,
                  subprocess.Popen([sys.executable, "-c", FAULTY_HOST, endpoint], stdin=subprocess.PIPE,
                                   stdout=subprocess.PIPE, stderr=host_err, text=True) as host):
                assert host.stdin is not None and host.stdout is not None
                assert host.stdout.readline().strip() == "moving", (tmp_path / "host.err").read_text()
                tell("fault 2 0x2310")
                assert host.stdout.readline().split() == ["fault", "2", "0x2310", "error"]
                assert {_next(events, "stopped", timeout=10.0)["node"] for _ in range(6)} == {1, 2, 3, 4, 5, 6}
                tell("status")
                status = _next(events, "status", timeout=10.0)
                assert max(abs(v) for v in status["joint_velocities"]) < 1e-3
                assert status["drive_states"]["2"] == "FAULT"
                assert {state for node, state in status["drive_states"].items() if node != "2"} == {"QUICK STOP ACTIVE"}
                tell("clear 2")
                assert _next(events, "ack", timeout=10.0)["command"] == "clear 2"
                host.stdin.write("reset\n")
                host.stdin.flush()
                words = host.stdout.readline().split()
                assert words[0] == "recovered", (tmp_path / "host.err").read_text()
                assert float(words[1]) < 0.01
                assert host.wait(timeout=20) == 0
        finally:
            drives.terminate()
            drives.stdin.close()
        assert drives.wait(timeout=20) == 0, (tmp_path / "drives.err").read_text()
