"""The robot bridge: the socket protocol between a learner and a robot controller.

- :mod:`vcskill.bridge.protocol` — protocol version 1: line-delimited JSON over TCP, strict
  decoding, request validation, typed errors (the spec is ``docs/protocol.md``);
- :mod:`vcskill.bridge.server` — :class:`SimServer`, the MuJoCo robot behind the protocol
  (``vcskill serve-sim``): action limits, LPPR, watchdog, one learner, token;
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
    "RobotConnectionError",
    "RobotTimeoutError",
    "RemotePegInHoleEnv",
    "SimServer",
]


def __getattr__(name):  # the server and the client import MuJoCo and Gymnasium: load them on first use
    if name == "SimServer":
        from vcskill.bridge.server import SimServer

        return SimServer
    if name == "RemotePegInHoleEnv":
        from vcskill.bridge.client import RemotePegInHoleEnv

        return RemotePegInHoleEnv
    raise AttributeError(f"module 'vcskill.bridge' has no attribute {name!r}")
