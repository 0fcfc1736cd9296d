"""The robot bridge: the socket protocol between a learner and a robot controller.

- :mod:`vcskill.bridge.protocol` — protocol version 1: line-delimited JSON over TCP, strict
  decoding, request validation, typed errors (the spec is ``docs/protocol.md``);
- :mod:`vcskill.bridge.backend` — :class:`RobotBackend`, what the transport drives;
  :mod:`vcskill.bridge.impedance` — :class:`ImpedanceRobot` (read state and wrench, command
  reference and stiffness, hold, move to a start: what a controller implements) and
  :class:`ImpedanceBackend`, the task's episodes on top of one;
- :mod:`vcskill.bridge.server` — :class:`BridgeServer`, the transport in front of a backend
  (threads, the learner slot, dispatch), with :mod:`~vcskill.bridge.config` (its limits),
  :mod:`~vcskill.bridge.connection` (one socket: sending under backpressure, closing),
  :mod:`~vcskill.bridge.access` (token, budgets, refusal log) and :mod:`~vcskill.bridge.guard`
  (the robot's safety: clipping, watchdog, holds, backend faults); and :class:`SimServer`, the
  MuJoCo backend (:mod:`~vcskill.bridge.sim`) behind it (``vcskill serve-sim``);
- :mod:`vcskill.bridge.announce` — the task and limits the robot announces in its hello;
- :mod:`vcskill.bridge.client` — :class:`RemotePegInHoleEnv`, the Gymnasium env that drives a robot
  over the protocol (``gymnasium.make("vcskill/PegInHole2D-v0", robot="tcp://host:port")``).

The paper's PC talks to the robot controller over a socket every 500 ms (§IV.A).
"""

from vcskill.bridge.protocol import (
    PROTOCOL_VERSION,
    BridgeError,
    ProtocolError,
    RemoteError,
    RemoteValueError,
    RobotAuthError,
    RobotBusyError,
    RobotChangedError,
    RobotConnectionError,
    RobotTimeoutError,
)

__all__ = [
    "PROTOCOL_VERSION",
    "BridgeError",
    "ProtocolError",
    "RemoteError",
    "RemoteValueError",
    "RobotAuthError",
    "RobotBusyError",
    "RobotChangedError",
    "RobotConnectionError",
    "RobotTimeoutError",
    "RemotePegInHoleEnv",
    "BridgeServer",
    "ImpedanceBackend",
    "ImpedanceRobot",
    "RobotBackend",
    "RobotState",
    "SimServer",
]


def __getattr__(name):  # the server and the client import MuJoCo and Gymnasium: load them on first use
    if name in ("SimServer", "BridgeServer"):
        from vcskill.bridge import server

        return getattr(server, name)
    if name in ("RobotBackend", "RobotState"):
        from vcskill.bridge import backend

        return getattr(backend, name)
    if name in ("ImpedanceBackend", "ImpedanceRobot"):
        from vcskill.bridge import impedance

        return getattr(impedance, name)
    if name == "RemotePegInHoleEnv":
        from vcskill.bridge.client import RemotePegInHoleEnv

        return RemotePegInHoleEnv
    raise AttributeError(f"module 'vcskill.bridge' has no attribute {name!r}")
