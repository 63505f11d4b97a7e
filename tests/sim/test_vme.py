"""The VME backend end to end: bandwidth over virtual lines, bit errors, raw frames, and the boards
in another process over pty pairs."""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from daemon.vision.silhouette import init_contour
from drivers.clock import MonotonicClock
from drivers.edges import EdgeSearch, search_edges
from drivers.errors import DriverConfigError, DriverConnectionError, DriverTimeoutError
from drivers.vme import VmeArm, VmeFrameGrabber
from protocol import vme
from protocol.contour import Contour, Samples
from protocol.views import ViewSpec
from sim.backend import SimRig
from sim.bandwidth import BandwidthRun, run, run_raw
from sim.vme.firmware import ArmFirmware, GrabberFirmware
from sim.vme.link import LinkConfig
from sim.vme.rig import VmeBoards, VmeSettings


def test_onboard_positioning_holds_10_hz_at_38400_baud_with_the_bits_as_the_only_cost() -> None:
    r = run(BandwidthRun(samples=40, duration=8.0))
    print({k: r[k] for k in ("cycle_s_max", "link_s_per_cycle", "link_lower_bound_s", "final_error")})
    assert r["converged"], r["reason"]
    assert r["cycle_s_max"] <= 0.1 + 1e-9 and r["cycles_over_100ms"] == 0
    assert r["cycle_s_median"] == pytest.approx(0.1)  # 10 Hz: no burst of cycles after the raw frames of teaching
    assert r["bytes_per_cycle"] == r["bytes_per_cycle_expected"]
    expected = sum(vme.cycle_bytes(20, 40, 20, 6).values()) * 10 / 38400  # 8N1: 10 bits a byte
    assert r["link_lower_bound_s"] == pytest.approx(expected, rel=1e-9)
    assert r["link_lower_bound_s"] <= r["link_s_per_cycle"] <= 1.05 * r["link_lower_bound_s"]
    assert r["final_error"]["orientation_deg"] < 1.0 and r["final_error"]["distance_mm"] < 1.0
    assert r["corrupt_frames_accepted"] == 0 and r["retries"] == 0


def test_positioning_converges_through_bit_errors_and_accepts_no_corrupt_frame() -> None:
    r = run(BandwidthRun(samples=40, duration=8.0, bit_error_rate=1e-4))
    print({k: r[k] for k in ("frames_rejected", "missed_measurements", "retries", "final_error")})
    assert r["converged"], r["reason"]
    assert r["frames_rejected"]["host"] > 50 and r["frames_rejected"]["boards"] > 5  # the errors were there
    assert r["corrupt_frames_accepted"] == 0
    assert r["final_error"]["orientation_deg"] < 1.5 and r["final_error"]["distance_mm"] < 1.5


def test_a_raw_frame_takes_the_time_of_its_bits() -> None:
    r = asyncio.run(run_raw(BandwidthRun(mode="raw")))
    assert r["raw_payload_s"] == pytest.approx(256 * 256 * 10 / 38400)  # 17.07 s
    assert r["raw_frame_s"] == pytest.approx(r["raw_frame_bytes"] * 10 / 38400, rel=1e-9)
    assert 0.03 < r["framing_overhead"] < 0.04


async def _raw_through_errors() -> tuple[np.ndarray, np.ndarray, int]:
    link = LinkConfig(bit_error_rate=1e-4)
    with SimRig() as sim:
        async with VmeBoards(sim, VmeSettings(grabber_link=link, arm_link=link, seed=5)) as boards:
            await boards.grabber.configure()
            frame = await boards.grabber.read_frame()
            return frame.image, boards.grabber_firmware.exposed_frame, boards.grabber.line.stats.rejected


def test_a_raw_frame_through_bit_errors_arrives_whole_and_exact() -> None:
    image, exposed, rejected = asyncio.run(_raw_through_errors())
    assert rejected > 10  # about 1 - (1 - 1e-4) ** 2650 = 23 percent of the rows were hit
    np.testing.assert_array_equal(image, exposed)


async def _faults() -> None:
    with SimRig() as sim:
        async with VmeBoards(sim) as boards:
            await boards.start()
            grabber, arm = boards.grabber, boards.arm
            sim.world.place_object_for([ViewSpec.parse("d=0.5,slant=15").oTc()])
            sim.world.reset_joints(sim.world.placement_joints[0])
            with pytest.raises(DriverConfigError):  # not the samples of a 20-point contour
                points = np.column_stack([np.linspace(50, 200, 40), np.full(40, 128.0)])
                await grabber.search_edges(Samples(points, np.tile([0.0, 1.0], (40, 1))), EdgeSearch())
            assert grabber.state.value == "active"
            contour = init_contour(sim.world.render(), 20)
            report = await grabber.search_edges(contour.sample(40), EdgeSearch())
            assert report.edges.found.sum() >= 30
            boards.grabber_line.cut()
            boards.arm_line.cut()
            t0 = sim.clock.now()
            missed = await grabber.search_edges(contour.sample(40), EdgeSearch())
            assert not missed.edges.found.any() and grabber.line.stats.missed == 1
            assert sim.clock.now() - t0 <= grabber.cycle_budget + 0.07
            with pytest.raises(DriverTimeoutError):
                await arm.read_state()
            assert arm.state.value == "error"
            for _ in range(grabber.missed_limit - 2):  # misses until the limit ...
                assert not (await grabber.search_edges(contour.sample(40), EdgeSearch())).edges.found.any()
            with pytest.raises(DriverTimeoutError, match="no edge reply to 10 searches in a row"):
                await grabber.search_edges(contour.sample(40), EdgeSearch())  # ... then the line is lost
            assert grabber.state.value == "error" and grabber.line.stats.missed == grabber.missed_limit
            boards.grabber_line.cut(False)
            await grabber.configure()
            await grabber.activate()
            assert (await grabber.search_edges(contour.sample(40), EdgeSearch())).edges.found.sum() >= 30


def test_a_cut_line_is_a_missed_measurement_then_a_timeout_and_bad_samples_are_refused() -> None:
    asyncio.run(_faults())


def test_a_missing_port_is_a_connection_error() -> None:
    async def go() -> None:
        async with VmeArm(clock=MonotonicClock(), port="/dev/does-not-exist") as arm:
            with pytest.raises(DriverConnectionError):
                await arm.configure()

    asyncio.run(go())


async def _host(ready: dict) -> None:
    clock = MonotonicClock()
    baud = ready["baud"]
    async with VmeFrameGrabber(clock=clock, port=ready["frame_grabber"], baud=baud) as grabber, \
            VmeArm(clock=clock, port=ready["arm"], baud=baud) as arm:
        await grabber.configure()
        await arm.configure()
        await arm.activate()
        frame = await grabber.read_frame()
        contour = init_contour(frame.image, 20)
        samples = contour.sample(40)
        report = await grabber.search_edges(samples, EdgeSearch())
        on_host = search_edges(frame.image, samples.points, samples.normals, EdgeSearch())
        both = report.edges.found & on_host.found
        assert both.sum() >= 30
        # another exposure of a still scene: the same edges within the sensor noise
        assert np.median(np.abs(report.edges.offsets[both] - on_host.offsets[both])) < 0.2
        before = await arm.read_state()
        await arm.command_velocities(np.full(6, 0.05))
        await asyncio.sleep(0.3)
        after = await arm.read_state()
        assert np.all(after.position - before.position > 0.005)
        await arm.stop()


def test_the_boards_in_another_process_over_pty_pairs_serve_the_same_drivers() -> None:
    """At 460800 baud. At 1 Mbaud the boards' process, which takes about half a core to keep its world
    in real time, fell behind on a loaded machine and a frame (0.68 s on the wire) missed its 2.7 s
    timeout: in one clean-clone run and one local run in a day, and in 4 of 5 runs beside two busy
    loops (the board dropping what a full pty could not take). Here a frame takes 1.5 s and has 3.2 s
    to spare: 5 of 5 beside the same loops."""
    proc = subprocess.Popen([sys.executable, "-m", "sim", "boards", "--baud", "460800"], stdout=subprocess.PIPE,
                            text=True)
    try:
        assert proc.stdout is not None
        ready = json.loads(proc.stdout.readline())  # the ready line: printed once both boards listen
        asyncio.run(_host(ready))
    finally:
        proc.terminate()
        assert proc.wait(timeout=10) == 0
        proc.stdout.close()


@pytest.mark.slow
def test_the_sweep_table_covers_every_baud_and_k(tmp_path: Path) -> None:
    from sim.bandwidth import SWEEP_BAUDS, SWEEP_SAMPLES, sweep

    rows = sweep(BandwidthRun(duration=8.0), tmp_path / "sweep.png", as_json=True)
    assert [(r["baud"], r["samples"]) for r in rows] == [(b, k) for b in SWEEP_BAUDS for k in SWEEP_SAMPLES]
    assert (tmp_path / "sweep.png").stat().st_size > 0
    fast = [r for r in rows if r["baud"] >= 38400 and r["samples"] <= 40]
    assert all(r["cycle_s_max"] <= 0.1 + 1e-9 for r in fast)


@pytest.mark.parametrize("k", [20, 21, 40, 160])
def test_the_host_recovers_the_control_points_the_board_needs_from_the_samples(k: int) -> None:
    """K = N = 20 is the singular case: the samples alone leave an alternating shift of the control
    points free, which the normals fix."""
    rng = np.random.default_rng(k)
    angles = np.linspace(0, 2 * np.pi, 20, endpoint=False)
    contour = Contour(np.column_stack([128 + 60 * np.cos(angles), 128 + 40 * np.sin(angles)]) + rng.normal(0, 2, (20, 2)))
    with VmeFrameGrabber(clock=MonotonicClock(), port="loop://") as grabber:
        Q = grabber._control_points(contour.sample(k))
    np.testing.assert_allclose(Contour(Q).sample(k).points, contour.sample(k).points, atol=1e-9)
    np.testing.assert_allclose(Contour(Q).sample(k).normals, contour.sample(k).normals, atol=1e-9)


def test_the_boards_answer_any_well_framed_garbage_with_an_error_or_nothing() -> None:
    """Random bodies with a good CRC, of every request type: the firmware never raises, and a request
    it cannot serve gets an ERROR frame echoing its seq."""
    rng = np.random.default_rng(11)
    with SimRig() as sim:
        world = sim.world
        grabber = GrabberFirmware(world.render, 256, 256, 10 / 38400)
        arm = ArmFirmware(world, 10 / 38400)
        grabber.receive(vme.encode_frame(vme.Configure(20, 40, 10, 8.0, 40.0, vme.Polarity.ANY, 20), 1)[:-1], 0.0)
        arm.receive(vme.encode_frame(vme.Enable(True), 1)[:-1], 0.0)
        for i in range(400):
            kind = vme.MsgType(rng.choice([m.value for m in vme.MsgType]))
            body = rng.integers(0, 256, rng.integers(0, 100)).astype(np.uint8).tobytes()
            content = bytes([kind, 7]) + body
            frame = vme.cobs.encode(content + vme._frame_crc(content).to_bytes(2, "big"))
            for board in (grabber, arm):
                for reply in board.receive(frame, 0.01 * i):
                    packet = vme.decode_frame(reply[:-1])
                    assert packet.seq == 7
        assert grabber.rx_rejected == 0 and arm.rx_rejected == 0
