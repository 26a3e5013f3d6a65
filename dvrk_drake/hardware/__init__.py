"""dVRK hardware interface: sawSocketStreamer wire format, transports, CRTK client, fake dVRK.

Public sources: docs/sources.md, "dVRK interface". Nothing here binds beyond loopback unless an
address is configured.
"""

from dvrk_drake.hardware.crtk import CrtkArm, MoveHandle, arm_kind, read_commands
from dvrk_drake.hardware.transport import (
    DEFAULT_BIND_ADDRESS,
    ReadCommand,
    RosbridgeTransport,
    Sample,
    SocketStreamerTransport,
)
from dvrk_drake.hardware.wire import MAX_DATAGRAM_BYTES, WireError

__all__ = [
    "CrtkArm",
    "MoveHandle",
    "arm_kind",
    "read_commands",
    "DEFAULT_BIND_ADDRESS",
    "ReadCommand",
    "RosbridgeTransport",
    "Sample",
    "SocketStreamerTransport",
    "MAX_DATAGRAM_BYTES",
    "WireError",
]
