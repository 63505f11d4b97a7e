"""``contourctl``: command a ``contourd`` over zenoh.

    contourctl [--connect ENDPOINT] [--zenoh-config FILE] [--robot ID] [--json] [--timeout S] VERB ...

Verbs: ``robots`` (every daemon alive, by its liveliness token), ``status``, ``watch``, ``init
[--template NAME] [--box X0,Y0,X1,Y1]``, ``teach NAME [--box X0,Y0,X1,Y1]``, ``calibrate``,
``track``, ``move NAME | --joints Q,...``, ``position NAME|SPEC [--duration T]``, ``stop``,
``estop``, ``reset``, ``templates``, ``config get [KEY]``. ``--wait`` (init, teach, calibrate, move, position) blocks until the task is done (back in
idle; for position, holding the goal) with progress on stderr, or failed.

Exit status: 0 done; 1 refused (the daemon's error reply, or a ``--wait`` that ended in failure);
2 bad usage, found before anything is sent; 3 unreachable (no daemon answered in time: zenoh gives
no error for a key nobody serves); 130 interrupted (Ctrl-C during ``--wait``, which stops the task
it started). Errors are one line on stderr; ``--json`` prints the daemon's reply on stdout as JSON,
refusals included (or, after ``--wait``, the reply with the state or event it ended on).
"""

from __future__ import annotations

import argparse
import json
import queue
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from importlib.metadata import version
from pathlib import Path
from typing import Any

import zenoh
from pydantic import TypeAdapter, ValidationError

from daemon.cli import OneLineParser, zenoh_reason
from protocol import messages as m
from protocol.config import ENDPOINT

OK, REFUSED, USAGE, UNREACHABLE, INTERRUPTED = 0, 1, 2, 3, 130
DEFAULT_CONNECT = "tcp/127.0.0.1:7447"


class Unreachable(RuntimeError):
    """No daemon answered."""


class Refused(RuntimeError):
    """The daemon answered with an error; ``reply`` is its answer."""

    def __init__(self, reply: m.Reply) -> None:
        super().__init__(reply.error or "refused")
        self.reply = reply


@contextmanager
def session(connect: list[str] | None, config_file: Path | None = None) -> Iterator[zenoh.Session]:
    """A client session to ``connect`` only (no scouting: we talk to whom we are told), or the one
    a zenoh JSON5 file describes (credentials, TLS), with ``connect`` on top if given."""
    if config_file is not None:
        try:
            config = zenoh.Config.from_json5(Path(config_file).read_text())
        except (OSError, zenoh.ZError) as err:
            raise Unreachable(f"cannot use the zenoh configuration {config_file}: {err}") from None
    else:
        config = zenoh.Config()
        config.insert_json5("mode", json.dumps("client"))
        config.insert_json5("scouting/multicast/enabled", "false")
        connect = connect or [DEFAULT_CONNECT]
    if connect:
        config.insert_json5("connect/endpoints", json.dumps(connect))
    try:
        s = zenoh.open(config)
    except zenoh.ZError as err:
        where = ", ".join(connect or ["the configured endpoints"])
        raise Unreachable(f"cannot reach {where}: {zenoh_reason(err)}; is contourd running there, and is "
                          "--connect its --listen endpoint?") from None
    try:
        yield s
    finally:
        s.close()


def endpoint(text: str) -> str:
    """A zenoh endpoint ``PROTOCOL/ADDRESS``, as ``--connect`` takes it (argparse type)."""
    if not ENDPOINT.fullmatch(text):
        raise argparse.ArgumentTypeError(f"{text!r} is no zenoh endpoint: write it as tcp/HOST:PORT, "
                                         "e.g. tcp/127.0.0.1:7447")
    return text


def robot_id(text: str) -> str:
    """One robot's id (argparse type): never a wildcard, which would reach every daemon in a fleet."""
    try:
        TypeAdapter(m.RobotId).validate_python(text)
    except ValidationError:
        raise argparse.ArgumentTypeError(f"{text!r} is no robot id: letters, digits, '-' and '_' only, 1 to 64 "
                                         "(no wildcards: one command reaches one robot; 'robots' lists them)") from None
    return text


def seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from None
    if not 0.0 < value < 1e6:
        raise argparse.ArgumentTypeError(f"must be a positive number of seconds, got {text}")
    return value


def request(s: zenoh.Session, robot: str, verb: str, body: dict[str, Any] | bytes | None = None,
            timeout: float = 5.0) -> m.Reply:
    """Send one command and return the daemon's reply; :class:`Refused` for an error reply."""
    payload = body if isinstance(body, bytes) else json.dumps(body or {}).encode()
    for reply in s.get(m.command_key(robot, verb), payload=payload, timeout=timeout):
        if reply.ok is not None:
            return m.Reply.model_validate_json(reply.ok.payload.to_bytes())
        raw = reply.err.payload.to_bytes()
        try:
            answer = m.Reply.model_validate_json(raw)
        except ValueError:  # not the daemon's answer: zenoh's own (a query that timed out)
            raise Unreachable(f"robot {robot!r} did not answer {verb!r}: zenoh says "
                              f"{raw.decode(errors='replace')!r}") from None
        raise Refused(answer)
    raise Unreachable(f"no reply from robot {robot!r} to {verb!r} within {timeout:g} s (is contourd running, "
                      "and is this the right --connect and --robot?)")


class Presence:
    """Whether a daemon's liveliness token is declared, as zenoh last said. The token goes when the
    daemon's session closes, or its link is lost for zenoh's lease; a daemon whose loop is busy with
    one long cycle keeps it."""

    def __init__(self, s: zenoh.Session, robot: str) -> None:
        self._alive = threading.Event()
        self.subscriber = s.liveliness().declare_subscriber(m.liveliness_key(robot), self._said, history=True)

    def _said(self, sample: zenoh.Sample) -> None:
        (self._alive.set if sample.kind == zenoh.SampleKind.PUT else self._alive.clear)()

    @property
    def alive(self) -> bool:
        return self._alive.is_set()


def robots(s: zenoh.Session, timeout: float = 2.0) -> list[str]:
    """The ids of every daemon whose liveliness token is visible."""
    found = []
    for reply in s.liveliness().get(f"{m.ROOT}/*", timeout=timeout):
        if reply.ok is not None:
            found.append(str(reply.ok.key_expr).split("/", 1)[1])
    return sorted(found)


VERBS = {
    "robots": "list the daemons alive",
    "status": "phase, contour quality, plane estimate and timing",
    "watch": "follow the state live",
    "init": "find the contour in the current view",
    "teach": "teach the current view as a template NAME (saved on the daemon)",
    "calibrate": "the three fixating translations: estimate the plane p, q, d (--hand-eye: the camera's mount)",
    "track": "hold the current view of the object",
    "move": "a joint-space move without vision",
    "position": "plan and servo to a template or a view",
    "stop": "end the running task; the arm holds still",
    "estop": "emergency stop: latched until reset",
    "reset": "leave lost, fault or estop (fault: once the drivers answer again)",
    "templates": "list the taught templates",
    "config": "read the daemon's configuration",
}
"""Every verb with the line ``--help`` gives it."""


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog="contourctl", description="Command a contourd daemon over zenoh.",
                                     epilog="exit status: 0 done, 1 refused, 2 bad usage, 3 unreachable, "
                                            "130 interrupted")
    parser.add_argument("--version", action="version", version=f"contourctl {version('contourservo')}")
    parser.add_argument("--connect", action="append", metavar="ENDPOINT", type=endpoint,
                        help=f"zenoh endpoint of the daemon or a router (default {DEFAULT_CONNECT})")
    parser.add_argument("--zenoh-config", type=Path, metavar="FILE",
                        help="a zenoh JSON5 client configuration (credentials, TLS), used as it is")
    parser.add_argument("--robot", default="robot", metavar="ID", type=robot_id, help="the robot id (default: robot)")
    parser.add_argument("--json", action="store_true", help="print the reply as JSON on stdout")
    parser.add_argument("--timeout", type=seconds, default=5.0, metavar="S", help="how long to wait for a reply")
    sub = parser.add_subparsers(dest="verb", required=True, metavar="VERB")
    verbs = {verb: sub.add_parser(verb, help=text, description=text[0].upper() + text[1:] + ".")
             for verb, text in VERBS.items()}
    verbs["watch"].add_argument("--count", type=int, help="stop after this many states")
    verbs["init"].add_argument("--template", metavar="NAME", help="lock on to this template's shape")
    verbs["teach"].add_argument("name", metavar="NAME", help="the template's name")
    for verb in ("init", "teach"):
        verbs[verb].add_argument("--box", metavar="X0,Y0,X1,Y1", help="where the object is in the image (pixels); "
                                 "default: the object at the image's centre")
    for verb in ("init", "teach", "calibrate"):
        verbs[verb].add_argument("--wait", action="store_true", help="return when it is done (back in idle)")
    verbs["calibrate"].add_argument("--hand-eye", action="store_true",
                                    help="turn the camera about its own x and y axes (up to 8 degrees and back) and "
                                         "correct the mount's rotation the daemon believes, until it restarts")
    verbs["move"].add_argument("to", nargs="?", metavar="NAME", help="a named configuration of the arm")
    verbs["move"].add_argument("--joints", metavar="Q,...", help="joint positions (rad), comma-separated")
    verbs["move"].add_argument("--wait", action="store_true", help="return when the move is done")
    verbs["position"].add_argument("goal", metavar="NAME|SPEC", help="a template's name or a view like d=0.5,slant=15")
    verbs["position"].add_argument("--duration", type=seconds, metavar="T", help="the plan's duration (s)")
    verbs["position"].add_argument("--wait", action="store_true", help="block until holding (0) or a failure (1)")
    verbs["config"].add_argument("action", choices=("get",))
    verbs["config"].add_argument("key", nargs="?", help="a dotted key, e.g. task.duration")
    return parser


def _body(args: argparse.Namespace, parser: argparse.ArgumentParser) -> dict[str, Any]:
    """The verb's request; a usage error (exit 2) before anything is sent if it cannot be one."""
    if args.verb in ("init", "teach"):
        body = {"template": args.template} if args.verb == "init" and args.template else {}
        if args.verb == "teach":
            body["name"] = args.name
        if args.box is not None:
            try:
                body["box"] = m.Box.parse(args.box).model_dump()
            except ValueError as err:
                parser.error(f"{args.verb} --box: {err}")
        return body
    if args.verb == "position":
        return {"goal": args.goal} | ({"duration": args.duration} if args.duration else {})
    if args.verb == "move":
        if args.to is None and args.joints is None:
            parser.error("move: give a configuration NAME or --joints Q,... ('status' lists the configurations)")
        if args.to is not None and args.joints is not None:
            parser.error("move: give a configuration NAME or --joints Q,..., not both")
        if args.joints is not None:
            try:
                return {"joints": [float(v) for v in args.joints.split(",")]}
            except ValueError:
                parser.error(f"move: --joints must be numbers (rad), comma-separated, got {args.joints!r}")
        return {"to": args.to}
    if args.verb == "config":
        return {"key": args.key} if args.key else {}
    if args.verb == "calibrate":
        return {"hand_eye": True} if args.hand_eye else {}
    return {}


def _print(args: argparse.Namespace, data: Any, text: str) -> None:
    print(json.dumps(data) if args.json else text)


def _summary(state: dict[str, Any]) -> str:
    """One line of a state: phase, task and progress, the contour's quality and shape error, the
    plane estimate, the cycle's timing."""
    t = state["timing"]
    parts = [f"phase {state['phase']}"]
    if state.get("task"):
        parts.append(f"task {state['task']}")
    if state.get("progress") is not None:
        parts.append(f"progress {100 * state['progress']:.0f}%")
    if state.get("quality") is not None:
        parts.append(f"contour quality {state['quality']:.2f}")
    elif state["phase"] not in ("teaching", "initializing"):
        parts.append("no contour tracked")
    if state.get("shape_error_px") is not None:
        parts.append(f"shape error {state['shape_error_px']:.3f} px")
    if state.get("plane"):
        p = state["plane"]
        parts.append(f"plane p {p['p']:+.3f} q {p['q']:+.3f} d {p['d']:.3f} m")
    parts.append(f"cycle {t['index']} ({1e3 * t['compute_s']:.1f} ms compute, {t['overruns']} overruns)")
    return ", ".join(parts)


def _follow(s: zenoh.Session, robot: str, size: int) -> tuple[queue.Queue[bytes], list[zenoh.Subscriber]]:
    """The robot's states and events as raw payloads in one queue (zenoh's thread only enqueues;
    a full queue drops, so a slow terminal never stalls zenoh)."""
    inbox: queue.Queue[bytes] = queue.Queue(maxsize=size)

    def keep(sample: zenoh.Sample) -> None:
        try:
            inbox.put_nowait(sample.payload.to_bytes())
        except queue.Full:
            pass

    return inbox, [s.declare_subscriber(m.state_key(robot), keep), s.declare_subscriber(m.event_key(robot), keep)]


def _watch(s: zenoh.Session, args: argparse.Namespace) -> int:
    """Print every state (JSON lines with ``--json``), until Ctrl-C or ``--count``: on a terminal one
    screen redrawn in place, into a pipe one line a state and one an event."""
    inbox, subscribers = _follow(s, args.robot, 100)
    screen = sys.stdout.isatty() and not args.json
    seen, last_event = 0, "-"
    try:
        while args.count is None or seen < args.count:
            try:
                raw = inbox.get(timeout=args.timeout)
            except queue.Empty:
                print(f"contourctl: no state from robot {args.robot!r} for {args.timeout:g} s", file=sys.stderr)
                return UNREACHABLE
            data = json.loads(raw)
            if "kind" in data:
                last_event = f"{data['kind']}: {data['message']} (t {data['t']:.1f} s)"
                if not screen:
                    print(json.dumps(data) if args.json else f"event {last_event}", flush=True)
                continue
            seen += 1
            if args.json:
                print(json.dumps(data), flush=True)
            elif not screen:
                print(f"state {_summary(data)}", flush=True)
            else:
                inv = data.get("invariants_measured")
                lines = [f"robot {data['robot_id']}  {_summary(data)}",
                         f"timing  period {1e3 * data['timing']['period_s']:.1f} ms  compute "
                         f"{1e3 * data['timing']['compute_s']:.1f} ms  late {1e3 * data['timing']['lateness_s']:.1f} ms",
                         "invariants measured (div curl def1 def2, 1/s) "
                         + ("-" if not inv else " ".join(f"{v:+.4f}" for v in inv)),
                         "joints (rad) " + " ".join(f"{v:+.3f}" for v in data["joint_positions"]),
                         "rates (rad/s) " + " ".join(f"{v:+.3f}" for v in data["commanded_velocities"]),
                         f"last event: {last_event}"]
                sys.stdout.write("\x1b[H\x1b[2J" + "\n".join(lines) + "\n")
                sys.stdout.flush()
    except KeyboardInterrupt:
        pass
    finally:
        for subscriber in subscribers:
            subscriber.undeclare()
    return OK


def _wait(s: zenoh.Session, args: argparse.Namespace, send: Any, success: tuple[str, ...],
          deadline_s: float = 3600.0) -> int:
    """Send the command, then follow state and events until the phase is one of ``success`` (0) or
    the task ends otherwise (1), printing progress on stderr once a second. Ctrl-C once the command
    was accepted stops the task (130): the arm must not go on with nobody watching."""
    inbox, subscribers = _follow(s, args.robot, 1000)
    presence = Presence(s, args.robot)
    try:
        reply = send()
        try:
            return _follow_task(args, inbox, reply, success, deadline_s, lambda: presence.alive)
        except KeyboardInterrupt:
            return _interrupted(s, args)
    finally:
        for subscriber in [*subscribers, presence.subscriber]:
            subscriber.undeclare()


def _interrupted(s: zenoh.Session, args: argparse.Namespace) -> int:
    """Ctrl-C while waiting on a task this contourctl started: stop it, so the arm does not go on alone."""
    try:
        stopped = request(s, args.robot, "stop", None, args.timeout)
    except (Refused, Unreachable, KeyboardInterrupt) as err:
        print(f"contourctl: interrupted, and the stop did not get through ({err or 'interrupted again'}); the "
              f"{args.verb} may still run: 'contourctl stop' or 'contourctl estop'", file=sys.stderr)
        return INTERRUPTED
    print(f"contourctl: interrupted: {args.verb} stopped, the arm holds still (phase {stopped.data.get('phase')})",
          file=sys.stderr)
    return INTERRUPTED


EVENT_GRACE_S = 1.0
"""How long ``--wait`` waits, once a state says the task is done, for the transition event that
says how (state and event travel on two keys, and either can arrive first)."""


def _transition_into(inbox: queue.Queue[bytes], phase: str, within: float) -> dict[str, Any] | None:
    """The next transition event into ``phase`` from ``inbox`` within ``within`` s, or None."""
    until = time.monotonic() + within
    while (left := until - time.monotonic()) > 0:
        try:
            data = json.loads(inbox.get(timeout=left))
        except queue.Empty:
            return None
        if data.get("kind") == "transition" and data["phase"] == phase:
            return data
    return None


def _follow_task(args: argparse.Namespace, inbox: queue.Queue[bytes], reply: m.Reply, success: tuple[str, ...],
                 deadline_s: float, is_alive: Callable[[], bool]) -> int:
    """Follow state and events after the command, until the task ends (see :func:`_wait`). A daemon
    that publishes nothing for ``--timeout`` is silent only if its liveliness token is gone too: one
    cycle can take longer (a raw frame over the paper's 38400-baud line takes 17 s)."""
    started, last_print = time.monotonic(), 0.0
    working = {p.value for p in m.Phase} - {"idle", "lost", "fault", "estop"}
    armed = False  # a sample from before the command may still arrive: judge only after a working phase
    while time.monotonic() - started < deadline_s:
        try:
            data = json.loads(inbox.get(timeout=args.timeout))
        except queue.Empty:
            if is_alive():
                continue
            print(f"contourctl: robot {args.robot!r} went silent (no state for {args.timeout:g} s and no "
                  "liveliness token): is contourd still running?", file=sys.stderr)
            return UNREACHABLE
        phase, is_event = data["phase"], "kind" in data
        if is_event and data["kind"] == "info":  # what a step found (a mount's rotation): said, not judged
            print(f"[{phase}] {data['message']}", file=sys.stderr)
            continue
        if is_event and data["kind"] not in ("transition", "fault"):
            continue
        if is_event:
            print(f"[{phase}] {data['message']}", file=sys.stderr)
            if data["kind"] == "fault":
                _print(args, {"reply": reply.model_dump(), "event": data}, f"failed: {data['message']}")
                return REFUSED
        if phase in working and phase not in success:
            armed = True
        elif armed and phase in success:
            if not is_event:  # the state came first: the transition saying why is on its way
                event = _transition_into(inbox, phase, min(EVENT_GRACE_S, args.timeout))
                if event is not None:
                    print(f"[{phase}] {event['message']}", file=sys.stderr)
                    data, is_event = event, True
            _print(args, {"reply": reply.model_dump(), ("event" if is_event else "state"): data},
                   data["message"] if is_event else _summary(data))
            return OK
        elif armed and phase not in working:
            _print(args, {"reply": reply.model_dump(), "state": data}, f"ended in {phase}")
            return REFUSED
        if not is_event and time.monotonic() - last_print > 1.0:
            last_print = time.monotonic()
            print(_summary(data), file=sys.stderr)
    print("contourctl: gave up waiting", file=sys.stderr)
    return REFUSED


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    body = _body(args, parser)
    zenoh.init_log_from_env_or("error")
    try:
        with session(args.connect, args.zenoh_config) as s:
            if args.verb == "robots":
                found = robots(s, args.timeout)
                _print(args, found, "\n".join(found) if found else "no robots")
                return OK if found else UNREACHABLE
            if args.verb == "watch":
                return _watch(s, args)
            if getattr(args, "wait", False):
                success = ("holding",) if args.verb == "position" else ("idle",)
                return _wait(s, args, lambda: request(s, args.robot, args.verb, body, args.timeout), success)
            reply = request(s, args.robot, args.verb, body, args.timeout)
            if args.verb == "status":
                text = _summary(reply.data["state"])
            elif args.verb == "templates":
                text = "\n".join(reply.data["templates"]) or "no templates"
            elif args.verb == "config":
                text = json.dumps(reply.data["value"], indent=2)
            else:
                text = ", ".join(f"{k} {v}" for k, v in reply.data.items()) or "ok"
            _print(args, reply.model_dump(), text)
            return OK
    except Refused as err:
        if args.json:
            print(json.dumps(err.reply.model_dump()))
        print(f"contourctl: {args.verb} refused: {err}", file=sys.stderr)
        return REFUSED
    except Unreachable as err:
        print(f"contourctl: {err}", file=sys.stderr)
        return UNREACHABLE
    except KeyboardInterrupt:
        print(f"contourctl: interrupted before {args.verb!r} was answered; 'contourctl status' tells whether it "
              "was applied", file=sys.stderr)
        return INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
