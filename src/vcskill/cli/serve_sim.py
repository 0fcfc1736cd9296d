"""Serve the MuJoCo peg-in-hole robot over the vcskill robot socket protocol (docs/protocol.md).

A learner connects with `vcskill train --robot tcp://HOST:PORT` or
`gymnasium.make("vcskill/PegInHole2D-v0", robot="tcp://HOST:PORT")`. `--env vcskill/PegInHole3D-v0` (or
RoundPegInHole3D-v0) serves a 3D cell on six DOFs; its hello's task carries the DOFs, and the learner
takes its spaces from it (`vcskill train --robot URL --env vcskill/PegInHole3D-v0`). The server clips actions to
the limits of eq. (3), applies LPPR on overload, and holds the robot (x_d <- x) when no command
arrives within --timeout seconds. One learner at a time; connections that have not said hello
share --max-connections - 1 slots (a new one evicts the oldest), so they cannot lock it out.

Safe by default: it binds to 127.0.0.1. Binding to any other address is refused unless a token
of at least 16 characters (8 different) is set (--token, or $VCSKILL_ROBOT_TOKEN, which keeps it
out of the process list); the learner then passes the same token. The token authenticates, it
does not encrypt: outside a trusted network, tunnel the port (e.g. ssh -L).

SIGTERM (a service manager's stop) and SIGINT (Ctrl-C) both stop it cleanly: the robot holds
(x_d <- x), a connected learner gets `shutting_down` (where its socket accepts it), the process
exits with status 0 within about a second, even when a learner has stopped reading.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import os
import signal
import sys
import threading
import time
import tomllib
from pathlib import Path

from vcskill.bridge.protocol import DEFAULT_PORT, DEFAULT_WATCHDOG_S, MAX_MESSAGE_BYTES, TOKEN_ENV_VAR
from vcskill.env import ON_OVERLOAD_MODES
from vcskill.errors import UsageError
from vcskill.task import TaskConfig


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--host", default="127.0.0.1",
                        help="address to bind (default 127.0.0.1; anything else requires a token)")
    parser.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"TCP port (default {DEFAULT_PORT}; 0 = any)")
    parser.add_argument("--token", default=None,
                        help=f"shared secret the learner must send in its hello (default ${TOKEN_ENV_VAR})")
    parser.add_argument("--timeout", type=float, default=DEFAULT_WATCHDOG_S,
                        help=f"watchdog: hold the robot after this many seconds without a command "
                             f"(default {DEFAULT_WATCHDOG_S:g})")
    parser.add_argument("--idle-timeout", type=float, default=300.0,
                        help="close a learner's connection after this many seconds without a request (default 300)")
    parser.add_argument("--slot-grace", type=float, default=10.0,
                        help="a learner that sends nothing this many seconds while the robot holds loses its slot, "
                             "so a frozen learner cannot block the robot (default 10)")
    parser.add_argument("--handshake-timeout", type=float, default=2.0,
                        help="close a connection that has not said hello after this many seconds (default 2)")
    parser.add_argument("--max-connections", type=int, default=8,
                        help="concurrent connections: the learner plus this minus one not yet authenticated; "
                             "a new one evicts the oldest of those (default 8)")
    parser.add_argument("--on-overload", choices=ON_OVERLOAD_MODES, default="recover",
                        help="what follows an overload: end the episode and recover on reset, or continue "
                             "with LPPR in the next step (default recover)")
    parser.add_argument("--task", type=Path, default=None, metavar="TOML",
                        help="TOML file of TaskConfig fields (geometry, limits, friction ...); default: the paper's")
    parser.add_argument("--stall-escape-after", type=int, default=None, metavar="N",
                        help="the robot's stall escape: push after N stalled steps inside the hole, 0 off "
                             "(default: --task's value, else --env's: 3 for the square peg, 0 otherwise; --preset "
                             "cell and robust learners expect 3)")
    parser.add_argument("--env", metavar="ID", default=None,
                        help="serve a registered vcskill env's cell (e.g. vcskill/PegInHole3D-v0: six DOFs), "
                             "over --task")
    parser.add_argument("--max-message-bytes", type=int, default=MAX_MESSAGE_BYTES,
                        help=f"longest accepted request line (default {MAX_MESSAGE_BYTES})")
    parser.add_argument("--max-hello-bytes", type=int, default=4096,
                        help="bytes a connection may send before a successful hello (default 4096)")
    parser.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"],
                        help="logging verbosity (default INFO)")


def load_task(path: Path | None) -> TaskConfig:
    if path is None:
        return TaskConfig()
    try:
        values = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"--task {path}: not valid TOML: {exc}") from None
    return TaskConfig.from_dict(values.get("task", values))


def served_task(args: argparse.Namespace) -> TaskConfig:
    """The simulated robot's task: --task (default: the paper's cell, or --env's cell without --task) with
    the DOFs of --env, its stall escape replaced by --stall-escape-after when given."""
    task = None if args.task is None else load_task(args.task)
    if getattr(args, "env", None):
        from vcskill.registration import env_task

        try:
            task = env_task(args.env, task)
        except ValueError as exc:
            raise UsageError(f"--env: {exc}") from None
    task = task or TaskConfig()
    escape = getattr(args, "stall_escape_after", None)
    if escape is not None:  # a negative N: ConfigError, a UsageError
        task = dataclasses.replace(task, stall_escape_after=escape)
    return task


STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT)
_POLL_S = 0.1  # how often the main thread looks for a stop signal


def _catch_stop_signals(received: list) -> dict:
    """Record SIGTERM and SIGINT in ``received`` (SIGINT even when the shell ignored it, as for
    ``cmd &``); returns the previous handlers. The handler only appends: it takes no lock, so it
    cannot deadlock with the code it interrupts. Only the main thread may set handlers."""
    if threading.current_thread() is not threading.main_thread():
        return {}
    return {sig: signal.signal(sig, lambda signum, frame: received.append(signum)) for sig in STOP_SIGNALS}


def run(args: argparse.Namespace) -> int:
    from vcskill.bridge.server import SimServer

    logging.basicConfig(level=args.log_level, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    token = args.token if args.token is not None else os.environ.get(TOKEN_ENV_VAR) or None
    task = served_task(args)
    try:
        server = SimServer(
            host=args.host, port=args.port, token=token, timeout=args.timeout, idle_timeout=args.idle_timeout,
            slot_grace=args.slot_grace, handshake_timeout=args.handshake_timeout,
            max_message_bytes=args.max_message_bytes, max_hello_bytes=args.max_hello_bytes,
            max_connections=args.max_connections, task=task, on_overload=args.on_overload,
        )
    except ValueError as exc:  # refused options (a non-loopback bind without a strong token, a bad task)
        raise UsageError(str(exc)) from None
    received: list[int] = []
    previous = _catch_stop_signals(received)
    try:
        try:
            server.start()
        except OSError as exc:
            print(f"vcskill serve-sim: error: cannot listen on {args.host}:{args.port}: {exc.strerror or exc}",
                  file=sys.stderr)
            return 1
        print(f"vcskill serve-sim: serving the simulated robot on {server.url} "
              f"(watchdog {args.timeout:g} s{', token required' if token else ''}); Ctrl-C or SIGTERM to stop",
              flush=True)
        while not received:
            time.sleep(_POLL_S)
        why = signal.Signals(received[0]).name
    except KeyboardInterrupt:  # no handlers outside the main thread
        why = "SIGINT"
    finally:
        server.shutdown()  # idempotent: holds the robot, tells the learner shutting_down, closes
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    print(f"vcskill serve-sim: stopped by {why}; the robot holds (x_d <- x)", file=sys.stderr)
    return 0
