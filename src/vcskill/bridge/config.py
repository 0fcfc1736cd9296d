"""TransportConfig: the limits of the bridge's transport (docs/protocol.md §1, §5.6, §7)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from vcskill.bridge.access import check_token
from vcskill.bridge.protocol import DEFAULT_PORT, DEFAULT_WATCHDOG_S, MAX_MESSAGE_BYTES


@dataclass(frozen=True)
class TransportConfig:
    """The transport's address, token and limits, validated; every time in seconds."""

    host: str = "127.0.0.1"
    port: int = DEFAULT_PORT
    token: str | None = None
    timeout: float = DEFAULT_WATCHDOG_S
    """The watchdog period."""
    idle_timeout: float = 300.0
    """A learner that sends nothing this long is closed (the robot armed or not)."""
    slot_grace: float = 10.0
    """A learner that sends nothing this long while the robot is not armed loses its slot."""
    handshake_timeout: float = 2.0
    message_timeout: float = 5.0
    """Time to finish a started line, and to deliver a reply."""
    max_message_bytes: int = MAX_MESSAGE_BYTES
    max_hello_bytes: int = 4096
    """What a connection may send before a successful hello (all its lines together)."""
    max_failed_per_s: int = 20
    """A host whose connections overran ``max_hello_bytes`` this many times in the last second has
    its new connections closed on arrival (no thread, nothing parsed) until its rate drops."""
    max_connections: int = 8

    def __post_init__(self):
        for name in ("timeout", "idle_timeout", "slot_grace", "handshake_timeout", "message_timeout"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number of seconds, got {value!r}")
        if not (isinstance(self.port, int) and 0 <= self.port <= 65535):
            raise ValueError(f"port must be an integer in [0, 65535], got {self.port!r}")
        if not (isinstance(self.max_message_bytes, int) and 256 <= self.max_message_bytes <= 1 << 24):
            raise ValueError(f"max_message_bytes must be an integer in [256, 16 MiB], got {self.max_message_bytes!r}")
        if not (isinstance(self.max_hello_bytes, int) and 256 <= self.max_hello_bytes <= self.max_message_bytes):
            raise ValueError(f"max_hello_bytes must be an integer in [256, max_message_bytes], "
                             f"got {self.max_hello_bytes!r}")
        if not (isinstance(self.max_failed_per_s, int) and self.max_failed_per_s >= 1):
            raise ValueError(f"max_failed_per_s must be an integer >= 1, got {self.max_failed_per_s!r}")
        if not (isinstance(self.max_connections, int) and 2 <= self.max_connections <= 1024):
            raise ValueError(f"max_connections must be an integer in [2, 1024] (the learner plus at least one "
                             f"connection saying hello), got {self.max_connections!r}")
        check_token(self.token, self.host)
