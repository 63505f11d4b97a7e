"""``contourd``: the contourservo control daemon.

    contourd [--config FILE] [--sim] [--robot-id ID] [--zenoh-config FILE] [--listen ENDPOINT]
             [--connect ENDPOINT] [--record FILE.mcap] [--live [HOST:PORT]] [--data-dir DIR]
             [--list-backends]

Starts the drivers named in the configuration (or, with ``--sim``, the in-process simulated world),
opens the zenoh session, tells systemd it is ready, and runs the control loop until SIGTERM or
SIGINT, which stop the arm and close the drivers before it exits. ``--live`` also serves the live
view for Foxglove (:mod:`daemon.live`, docs/live.md) on loopback, or on the address given. SIGHUP reloads the configuration
file and applies what can change live (:data:`protocol.config.RELOADABLE`), saying what it did.

Exit status: 0 after a clean stop; 78 (``EX_CONFIG``) for a configuration that is refused, before
anything starts (the unit file does not restart on it); 1 when the drivers or zenoh cannot start.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import signal
import sys
from collections.abc import AsyncIterator, Callable
from concurrent.futures import Executor, ThreadPoolExecutor
from contextlib import asynccontextmanager
from dataclasses import dataclass, replace
from importlib.metadata import version
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from daemon import logs
from daemon.activities import Inline
from daemon.bus import Bus
from daemon.cli import OneLineParser, zenoh_reason
from daemon.control.estimator import PlaneEstimate
from daemon.control.kinematics import ArmKinematics
from daemon.foxglove_view import ArmModel, ViewOptions
from daemon.live import LiveServer
from daemon.notify import Notifier
from daemon.recording import Recorder
from daemon.service import CycleView, Outputs, Service
from daemon.settings import controller_config, gain_factor
from daemon.templates import TemplateStore
from daemon.view_sink import ViewSink
from drivers.base import Arm, Driver, FrameGrabber, bring_up
from drivers.clock import Clock, MonotonicClock, PacedClock
from drivers.errors import BackendImportError, BackendNotFoundError, DriverConfigError, DriverError
from drivers.registry import available, get_arm_class, get_frame_grabber_class
from protocol.config import DEFAULT_LIVE, ConfigError, DaemonConfig, live_overrides, load

EX_CONFIG = 78
log = logging.getLogger("contourd")


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog="contourd", description="The contourservo control daemon.")
    parser.add_argument("--version", action="version", version=f"contourd {version('contourservo')}")
    parser.add_argument("--list-backends", action="store_true", help="print the registered backends and their roles")
    parser.add_argument("--config", type=Path, metavar="FILE", help="TOML configuration")
    parser.add_argument("--sim", action="store_true", help="run on the in-process simulated world")
    parser.add_argument("--robot-id", metavar="ID", help="robot id: zenoh keys live under contour/<ID>/")
    parser.add_argument("--zenoh-config", type=Path, metavar="FILE", help="zenoh JSON5 configuration, used unchanged")
    parser.add_argument("--listen", action="append", metavar="ENDPOINT", help="zenoh endpoint to listen on (repeat)")
    parser.add_argument("--connect", action="append", metavar="ENDPOINT", help="zenoh endpoint to connect to (repeat)")
    parser.add_argument("--record", type=Path, metavar="FILE.mcap", help="record state, events and images (MCAP)")
    parser.add_argument("--live", nargs="?", const="", metavar="HOST:PORT",
                        help=f"serve the live view for Foxglove (default {DEFAULT_LIVE}, loopback)")
    parser.add_argument("--data-dir", type=Path, metavar="DIR", help="where taught templates are kept")
    return parser


def configuration(args: argparse.Namespace) -> DaemonConfig:
    """The configuration from the file, the environment and the flags (flags win)."""
    zenoh_flags: dict[str, Any] = {}
    if args.zenoh_config is not None:
        zenoh_flags["config_file"] = args.zenoh_config
    if args.listen:
        zenoh_flags["listen"] = args.listen
    if args.connect:
        zenoh_flags["connect"] = args.connect
    overrides: dict[str, Any] = {"robot_id": args.robot_id, "record": args.record, "data_dir": args.data_dir}
    if zenoh_flags:
        overrides["zenoh"] = zenoh_flags  # merged into the file's [zenoh] table, field by field
    if args.live is not None:
        overrides["live"] = live_overrides(args.live)
    if args.sim:
        overrides["sim"] = {}  # the file's [sim] table if it has one, else the defaults
    return load(args.config, **overrides)


def make_clock(config: DaemonConfig) -> Clock:
    if config.sim is not None:
        return PacedClock(speed=config.sim.speed)
    return MonotonicClock()


def make_executor(config: DaemonConfig) -> Executor:
    """Where slow work goes: a worker thread while the loop keeps real time; inline when simulated
    time runs free (``sim.speed = 0``): a loop that never sleeps would starve a thread of the GIL,
    and waiting for the work costs no simulated time anyway (as in the scenarios)."""
    if config.sim is not None and config.sim.speed == 0:
        return Inline()
    return ThreadPoolExecutor(max_workers=1, thread_name_prefix="contourd-work")


def make_drivers(config: DaemonConfig, clock: Clock) -> tuple[FrameGrabber, Arm]:
    """Both drivers by registry name, built from their option tables (the [sim] table adds the world's)."""
    world = {} if config.sim is None else {"object": config.sim.object, "views": config.sim.views,
                                           "seed": config.sim.seed}
    grabber = get_frame_grabber_class(config.frame_grabber.backend).from_options(
        clock, world | config.frame_grabber.options)
    try:
        arm = get_arm_class(config.arm.backend).from_options(clock, world | config.arm.options)
    except BaseException:
        grabber.close()
        raise
    return grabber, arm


def arm_model(config: DaemonConfig, arm: Arm) -> tuple[ArmKinematics, np.ndarray]:
    """The kinematics and hand-eye transform the controller believes: configured, else the arm's own."""
    caps = arm.capabilities
    urdf = config.model.urdf or caps.description
    hand_eye = config.model.hand_eye if config.model.hand_eye is not None else caps.camera_mount
    if urdf is None or hand_eye is None:
        raise ConfigError("model: the arm backend declares no "
                          + " and no ".join(w for w, v in (("URDF", urdf), ("camera mount", hand_eye)) if v is None)
                          + "; set [model] urdf and hand_eye")
    scale = config.model.scale if "scale" in config.model.model_fields_set else caps.description_scale
    try:
        return ArmKinematics(urdf, config.model.tool_link, scale=scale), np.asarray(hand_eye, dtype=float)
    except (OSError, ValueError) as err:
        raise ConfigError(f"model: cannot load the URDF {urdf}: {err}") from None


def build_service(config: DaemonConfig, clock: Clock, grabber: FrameGrabber, arm: Arm, executor: Executor,
                  outputs: Outputs | None = None,
                  calibrated: Callable[[PlaneEstimate], PlaneEstimate] | None = None) -> Service:
    """The service on started drivers: the one way to build it, for ``contourd`` and for everything
    that runs the daemon in process (scenarios, the demo, the fault table, tests); ``calibrated``
    is the scenarios' seam for a spoilt calibration (:class:`~daemon.service.Service`)."""
    kinematics, hand_eye = arm_model(config, arm)
    return Service(config, clock, grabber, arm, kinematics, hand_eye, TemplateStore(config.data_dir), executor,
                   outputs, calibrated)


def view_options(service: Service) -> ViewOptions:
    """What the recording and the live view show of this daemon: the arm the controller believes,
    and the focal length the servo assumes."""
    k = service.kinematics
    return ViewOptions(arm=ArmModel(k.urdf_path, k.scale, k.tool_link, service.hand_eye),
                       focal_px=controller_config(service.config).servo.f_guess)


def _interval(hz: float) -> float | None:
    return 1.0 / hz if hz > 0 else None


@dataclass
class Running:
    """A started daemon: drivers active, the service built, zenoh open (its loop not yet running)."""

    config: DaemonConfig
    service: Service
    bus: Bus
    notifier: Notifier
    sinks: list[ViewSink]
    """The recording and the live view, those configured."""


@asynccontextmanager
async def started(config: DaemonConfig, notifier: Notifier | None = None) -> AsyncIterator[Running]:
    """Everything :func:`serve` runs, up; on exit the drivers closed (arm stopped), zenoh and the
    recording closed. Also what the simulated demo and the benchmarks run in their own process."""
    notifier = notifier or Notifier()
    clock = make_clock(config)
    loop = asyncio.get_running_loop()
    executor = make_executor(config)
    drivers: list[Driver] = []
    bus: Bus | None = None
    sinks: list[ViewSink] = []
    try:
        grabber, arm = make_drivers(config, clock)
        drivers = [grabber, arm]
        await bring_up(grabber, arm)
        outputs = Outputs()
        service = build_service(config, clock, grabber, arm, executor, outputs)
        options = view_options(service)
        if config.record is not None:
            sinks.append(Recorder(config.record, _interval(config.record_image_hz), options=options))
        if config.live.enabled:
            sinks.append(LiveServer(config.live, replace(
                options, image_interval=_interval(config.live.image_hz), image_format=config.live.image_format,
                jpeg_quality=config.live.jpeg_quality), name=f"contourd {config.robot_id}"))
        bus = Bus(config.zenoh, config.robot_id, loop, service.submit)
        _wire(outputs, bus, sinks, notifier)
        yield Running(config, service, bus, notifier, sinks)
    finally:
        for driver in reversed(drivers):
            try:
                await driver.aclose()
            except DriverError as err:
                log.error("closing %s: %s", type(driver).__name__, err)
        if bus is not None:
            bus.close()
        for sink in sinks:
            sink.close()
        executor.shutdown(wait=False, cancel_futures=True)


async def serve(config: DaemonConfig, args: argparse.Namespace) -> int:
    """Run the daemon until SIGTERM or SIGINT (see the module docstring for the exit status)."""
    notifier = Notifier()
    try:
        async with started(config, notifier) as daemon:
            _say_where(config)
            stop = _signals(asyncio.get_running_loop(), daemon.service, notifier, args)
            notifier.ready(f"{config.robot_id}: idle, {config.frame_grabber.backend}/{config.arm.backend}")
            log.info("ready: the loop at %g Hz, the [servo] gains and the calibration leg's speed (a 10 Hz "
                     "loop's) times %.2f", config.rate_hz,
                     gain_factor(config.period), extra={"fields": {"event": "ready", "robot": config.robot_id}})
            try:
                await daemon.service.run()
            finally:
                stop()
                notifier.stopping()
        log.info("stopped: arm stopped, drivers closed", extra={"fields": {"event": "stopped"}})
        return 0
    except (ConfigError, DriverConfigError, BackendNotFoundError, BackendImportError) as err:
        print(f"contourd: configuration refused: {err}", file=sys.stderr)
        return EX_CONFIG
    except zenoh.ZError as err:
        reason = zenoh_reason(err)
        hint = ("another process (another contourd?) listens there: give this one its own --listen, or stop "
                "the other" if "Address already in use" in reason else "check --listen, --connect and --zenoh-config")
        log.error("cannot open zenoh: %s; %s", reason, hint, extra={"fields": {"event": "fault"}})
        return 1
    except (DriverError, OSError) as err:
        log.error("cannot start: %s", err, extra={"fields": {"event": "fault"}})
        return 1
    finally:
        notifier.close()


def _wire(outputs: Outputs, bus: Bus, sinks: list[ViewSink], notifier: Notifier) -> None:
    """Every cycle's state and every event to zenoh, the recording and the live view; the phase
    into systemd's STATUS."""
    def cycle(view: CycleView) -> None:
        for sink in sinks:
            sink.cycle(view)

    def event(e: Any) -> None:
        bus.publish_event(e)
        for sink in sinks:
            sink.event(e)
        if e.kind in ("transition", "fault"):
            notifier.status(f"{e.robot_id}: {e.phase.value}: {e.message}"[:200])

    outputs.state, outputs.event, outputs.tick = bus.publish_state, event, notifier.tick
    if sinks:
        outputs.cycle = cycle


def _say_where(config: DaemonConfig) -> None:
    z = config.zenoh
    if z.config_file is None:
        loopback = all("127.0.0.1" in e or "[::1]" in e or "localhost" in e for e in z.listen)
        note = "loopback only, no authentication or access control" if loopback else \
            "NOT loopback, and no authentication or access control: pass --zenoh-config to secure it"
        log.info("zenoh %s listening on %s (%s)", z.mode, ", ".join(z.listen) or "nothing", note,
                 extra={"fields": {"event": "zenoh"}})
    else:
        log.info("zenoh configured by %s", z.config_file, extra={"fields": {"event": "zenoh"}})


def _signals(loop: asyncio.AbstractEventLoop, service: Service, notifier: Notifier, args: argparse.Namespace) -> Any:
    def terminate(signame: str) -> None:
        log.info("%s: stopping the arm and closing the drivers", signame, extra={"fields": {"event": "signal"}})
        service.shutdown()

    def reload() -> None:
        notifier.reloading()
        try:
            notes = service.reload(configuration(args))
        except ConfigError as err:
            log.error("SIGHUP: configuration refused, nothing changed: %s", err, extra={"fields": {"event": "reload"}})
            notes = ["refused"]
        notifier.reloaded(f"{service.config.robot_id}: reloaded ({'; '.join(notes)})"[:200])

    loop.add_signal_handler(signal.SIGTERM, terminate, "SIGTERM")
    loop.add_signal_handler(signal.SIGINT, terminate, "SIGINT")
    loop.add_signal_handler(signal.SIGHUP, reload)

    def remove() -> None:
        for sig in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP):
            loop.remove_signal_handler(sig)
    return remove


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.list_backends:
        for name, roles in sorted(available().items()):
            print(f"{name}: {', '.join(roles)}")
        return 0
    try:
        config = configuration(args)
    except ConfigError as err:
        print(f"contourd: configuration refused: {err}", file=sys.stderr)
        return EX_CONFIG
    logs.setup(config.log_level)
    zenoh.init_log_from_env_or("error")
    return asyncio.run(serve(config, args))


if __name__ == "__main__":
    sys.exit(main())
