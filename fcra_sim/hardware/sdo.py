"""Confirmed SDO reads and writes to the arm's nodes, with errors that say what failed.

Every error names the node (``drive node 7 (motor 6)``, ``joint-encoder board (node 10)``),
the object and the value: an SDO abort gives the abort code's meaning
(:func:`fcra_sim.hardware.od.abort_meaning`); a node that does not answer at all gets a hint
at power, wiring, node id and bitrate; an object the node's EDS lacks names the EDS.
"""

from __future__ import annotations

from pathlib import Path

import canopen
from canopen.objectdictionary import ODVariable
from canopen.sdo import SdoAbortedError, SdoCommunicationError

from fcra_sim.arm import ArmError
from fcra_sim.hardware import od
from fcra_sim.hardware.hw_config import HwConfig


class SdoAccess:
    """SDO to the drives and the joint-encoder board of ``hw`` (one config, many sessions)."""

    def __init__(self, hw: HwConfig):
        self.hw = hw

    def name(self, node_id: int) -> str:
        """The node as messages name it: the board, or a drive with its motor index."""
        if node_id == self.hw.joint_encoders.node_id:
            return f"joint-encoder board (node {node_id})"
        return f"drive node {node_id} (motor {self.hw.drives.node_ids.index(node_id)})"

    def eds(self, node_id: int) -> Path:
        """The EDS file of the node."""
        if node_id == self.hw.joint_encoders.node_id:
            return self.hw.joint_encoders.eds
        return self.hw.drives.eds

    def error(self, node_id: int, action: str, e: Exception) -> ArmError:
        """The error of a failed SDO ``action`` (an abort, or no answer)."""
        if isinstance(e, SdoAbortedError):
            return ArmError(f"CanArm: {self.name(node_id)} refused {action}: {od.abort_meaning(e)}")
        return ArmError(
            f"CanArm: {self.name(node_id)} does not answer SDO ({action}: {e} within "
            f"bus.sdo_timeout = {self.hw.bus.sdo_timeout} s); check "
            f"power, wiring, node id and bitrate ({self.hw.source})"
        )

    def _var(self, node: canopen.RemoteNode, entry: od.Entry):
        try:
            if isinstance(node.object_dictionary[entry.index], ODVariable):
                return node.sdo[entry.index]
            return node.sdo[entry.index][entry.subindex]
        except KeyError:
            raise ArmError(
                f"CanArm: the EDS of {self.name(node.id)} ({self.eds(node.id)}) has no "
                f"{entry}; the arm needs it ({self.hw.source})"
            ) from None

    def get(self, node: canopen.RemoteNode, entry: od.Entry) -> int:
        """Read ``entry`` of ``node``."""
        var = self._var(node, entry)
        try:
            return var.raw
        except (SdoCommunicationError, SdoAbortedError) as e:
            raise self.error(node.id, f"reading {entry}", e) from e

    def set(self, node: canopen.RemoteNode, entry: od.Entry, value: int) -> None:
        """Write ``entry`` of ``node``."""
        var = self._var(node, entry)
        try:
            var.raw = value
        except (SdoCommunicationError, SdoAbortedError) as e:
            raise self.error(node.id, f"writing {entry} = {value}", e) from e

    def set_checked(self, node: canopen.RemoteNode, entry: od.Entry, value: int) -> None:
        """Write ``entry`` and read it back."""
        self.set(node, entry, value)
        back = self.get(node, entry)
        if back != value:
            raise ArmError(
                f"CanArm: {self.name(node.id)} reads back {entry} = {back} after the PC "
                f"wrote {value}"
            )

    def fault_reason(self, node: canopen.RemoteNode) -> str:
        """The drive's error code (0x603F) and error register (0x1001), for a message."""
        try:
            code = self.get(node, od.ERROR_CODE)
            register = self.get(node, od.ERROR_REGISTER)
        except ArmError as e:
            return f"unknown ({e})"
        return od.describe_error(code, register)
