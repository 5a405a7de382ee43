"""Opening the python-can bus of a hardware config.

A CAN controller never receives its own frames; python-can's ``udp_multicast`` interface
(the bus that joins processes here) does, through multicast loopback. :func:`open_bus`
wraps such an interface so a node does not hear itself: every frame it sends carries a
token in ``Message.channel`` (packed by udp_multicast) and frames with its own token are
dropped on receipt.
"""

from __future__ import annotations

import uuid
from typing import Any

import can

from fcra_sim.hardware.hw_config import BusConfig

ECHOING_INTERFACES = frozenset({"udp_multicast"})


class _NoEchoBus(can.BusABC):
    """``inner`` without the frames this process sent on it."""

    def __init__(self, inner: can.BusABC):
        self.inner = inner
        self._token = f"fcra-{uuid.uuid4().hex}"
        super().__init__(channel=inner.channel_info)
        self.channel_info = inner.channel_info

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        msg.channel = self._token
        self.inner.send(msg, timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        msg = self.inner.recv(timeout)
        if msg is not None and msg.channel == self._token:
            return None, False
        return msg, False

    def shutdown(self) -> None:
        super().shutdown()
        self.inner.shutdown()


def open_bus(bus: BusConfig) -> can.BusABC:
    """The python-can bus of ``bus`` (interface, channel, bitrate, options); never echoes."""
    kwargs: dict[str, Any] = {"bitrate": bus.bitrate, **bus.options}
    inner = can.Bus(interface=bus.interface, channel=bus.channel, **kwargs)
    return _NoEchoBus(inner) if bus.interface in ECHOING_INTERFACES else inner
