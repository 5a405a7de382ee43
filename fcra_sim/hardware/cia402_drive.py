"""A CiA 402 drive in profile velocity mode, as the twin's motors present themselves on the
bus: the device (:class:`~fcra_sim.hardware.cia301_device.Cia301Device`) plus the drive.

- The state machine on the controlword 0x6040 (CiA 402 transitions 2-16; fault reset on the
  rising edge of bit 7), shown in the statusword 0x6041: bits 0-6, bit 9 (remote), bit 10
  (target reached). SWITCH ON DISABLED from power-on.
- Quick stop as 0x605A says: 0 disable the drive function; 1-4 stop, then SWITCH ON
  DISABLED; 5-8 stop and stay in QUICK STOP ACTIVE, from where enable operation resumes
  (transition 16). A quick-stop command in QUICK STOP ACTIVE changes nothing.
- Halt (controlword bit 8): the motor stops and holds while the bit is set.
- Modes of operation 0x6060: 0 (none) or 3 (profile velocity), shown in 0x6061. Target
  velocity 0x60FF is kept whenever written; the motor follows it in OPERATION ENABLED,
  profile velocity, no halt. Another mode aborts 0x06090030, and so does a value outside
  the EDS's limits (fcra_drive.eds: 0x605A 0-8, 0x6007 0-3, 0x6083-0x6085 at least 1).
- When the master is lost (heartbeat consumer time-out, NMT STOPPED, reset communication):
  0x6007 (0 nothing, 1 fault 0x8130, 2 disable voltage, 3 quick stop).
- Drive-side events (what the drive decides itself): :meth:`VelocityDrive.set_quick_stop_input`
  (its quick-stop input, e.g. an emergency-stop chain: quick stop as 0x605A says, and no
  enable while the input is active), :meth:`VelocityDrive.fault` (EMCY, 0x603F, FAULT),
  :meth:`VelocityDrive.set_undervoltage` (the DC link drops: EMCY 0x3220, SWITCH ON
  DISABLED, statusword bit 4 clear, no switch-on until the voltage is back).

The motor itself is the twin's: it follows its demand (:attr:`VelocityDrive.demand`) at once,
one control period per SYNC, so every stop ramp (0x6084, 0x6085) is over by the next SYNC;
the ramps are stored, not modelled. Measured values (0x6064, 0x606C) are set by the owner
of the motor (:meth:`VelocityDrive.measure`).
"""

from __future__ import annotations

from collections.abc import Callable

from canopen.objectdictionary import ObjectDictionary
from canopen.sdo import SdoAbortedError

from fcra_sim.hardware import od
from fcra_sim.hardware.cia301_device import (
    ABORT_RANGE,
    EMCY_HEARTBEAT,
    ERROR_COMMUNICATION,
    Cia301Device,
    DeviceBus,
)

STATE_BITS = {
    od.SWITCH_ON_DISABLED: 0x0050,
    od.READY_TO_SWITCH_ON: 0x0031,
    od.SWITCHED_ON: 0x0033,
    od.OPERATION_ENABLED: 0x0037,
    od.QUICK_STOP_ACTIVE: 0x0017,
    od.FAULT_REACTION_ACTIVE: 0x001F,
    od.FAULT: 0x0018,
}
"""Statusword bits 0-6 of each state (bit 4: voltage enabled, bit 5: quick stop off)."""
SW_VOLTAGE_ENABLED = 0x0010
SW_REMOTE = 0x0200
SW_TARGET_REACHED = 0x0400
CW_HALT = 0x0100

QUICK_STOP_HOLDS = range(5, 9)
"""0x605A: 0 disable the drive function, 1-4 stop then SWITCH ON DISABLED, 5-8 stop and
stay in QUICK STOP ACTIVE."""
MODES = (0, od.PROFILE_VELOCITY_MODE)
"""0x6060: no mode, profile velocity."""
EMCY_UNDERVOLTAGE = 0x3220
EMCY_COMMUNICATION = 0x8100
"""EMCY codes: DC link under-voltage; communication (NMT stopped, reset communication)."""
ERROR_CURRENT, ERROR_VOLTAGE = 0x02, 0x04
"""Error register (0x1001) bits."""
TORQUE_ON = (od.OPERATION_ENABLED, od.QUICK_STOP_ACTIVE, od.FAULT_REACTION_ACTIVE)


class VelocityDrive(Cia301Device):
    """Drive ``node_id`` of ``motor`` on ``bus`` (see the module docstring).

    Args:
        on_target: called with (bus time s, 0x60FF value) for every target velocity the
            drive receives: an RPDO's frame timestamp, None for an SDO (now).

    Attributes:
        state: the CiA 402 state.
        position, velocity: the measured 0x6064 (counts) and 0x606C (velocity units).
    """

    def __init__(
        self,
        bus: DeviceBus,
        node_id: int,
        dictionary: ObjectDictionary,
        motor: int,
        on_target: Callable[[float | None, int], None] | None = None,
    ):
        self.motor = motor
        self.on_target = on_target
        self.quick_stop_input = False
        self.undervoltage = False
        self.position = 0
        self.velocity = 0
        self._initial()
        super().__init__(bus, node_id, dictionary)

    def _initial(self) -> None:
        """The drive as after power-on: SWITCH ON DISABLED, no fault."""
        self.state = od.SWITCH_ON_DISABLED
        self.controlword = 0
        self.fault_code = 0

    # -- what the motor does ------------------------------------------------------------
    @property
    def target(self) -> int:
        """0x60FF as last written, velocity units."""
        return self.stored(od.TARGET_VELOCITY.index)

    @property
    def mode(self) -> int:
        return self.stored(od.MODES_OF_OPERATION.index)

    @property
    def halted(self) -> bool:
        return bool(self.controlword & CW_HALT)

    @property
    def demand(self) -> int:
        """The velocity the motor runs at now, velocity units: the target in OPERATION
        ENABLED, profile velocity and no halt; else 0 (stopped, held or coasting)."""
        running = self.state == od.OPERATION_ENABLED and not self.halted
        return self.target if running and self.mode == od.PROFILE_VELOCITY_MODE else 0

    @property
    def enabled(self) -> bool:
        """OPERATION ENABLED: the drive runs its motor (the twin moves)."""
        return self.state == od.OPERATION_ENABLED

    def measure(self, position: int, velocity: int) -> None:
        """The motor's measured position (counts) and velocity (velocity units)."""
        self.position, self.velocity = position, velocity

    def statusword(self) -> int:
        """0x6041 now."""
        status = STATE_BITS[self.state] | SW_REMOTE
        if self.undervoltage:
            status &= ~SW_VOLTAGE_ENABLED
        if self.state in (od.OPERATION_ENABLED, od.QUICK_STOP_ACTIVE):
            status |= SW_TARGET_REACHED  # the motor is at its demand by the next SYNC
        return status

    # -- the device's hooks -------------------------------------------------------------
    def read(self, index: int, subindex: int) -> int | None:
        if subindex:
            return None
        if index == od.STATUSWORD.index:
            return self.statusword()
        if index == od.MODES_OF_OPERATION_DISPLAY.index:
            return self.mode if self.mode == od.PROFILE_VELOCITY_MODE else 0
        if index == od.ERROR_CODE.index:
            return self.fault_code
        if index == od.POSITION_ACTUAL.index:
            return self.position
        if index == od.VELOCITY_ACTUAL.index:
            return self.velocity if self.demand else 0  # a stopped motor stands still at once
        return None

    def check_write(self, index: int, subindex: int, value: int | bytes) -> None:
        if index == od.MODES_OF_OPERATION.index and value not in MODES:
            raise SdoAbortedError(ABORT_RANGE)

    def written(self, index: int, subindex: int, value: int | bytes) -> None:
        if index == od.CONTROLWORD.index:
            self._on_controlword(int(value))
        elif index == od.TARGET_VELOCITY.index and self.on_target is not None:
            self.on_target(self.rx_time, int(value))
        self.publish()

    def reset_application(self) -> None:
        """The drive back to SWITCH ON DISABLED, no fault (the motor's encoder keeps
        counting)."""
        self._initial()

    def on_communication_lost(self, why: str) -> None:
        option = self.stored(od.ABORT_CONNECTION_OPTION.index)
        if option == od.ABORT_FAULT:
            code = EMCY_HEARTBEAT if why == "heartbeat" else EMCY_COMMUNICATION
            self._fault(code, ERROR_COMMUNICATION)
        elif option == od.ABORT_DISABLE_VOLTAGE:
            self._enter(od.SWITCH_ON_DISABLED)
        elif option == od.ABORT_QUICK_STOP and self.state == od.OPERATION_ENABLED:
            self._quick_stop()

    # -- drive-side events --------------------------------------------------------------
    def set_quick_stop_input(self, active: bool) -> None:
        """The drive's quick-stop input: active, the drive quick-stops (as 0x605A says)
        and will not be enabled; released, the master's next command counts again."""
        with self.lock:
            self.quick_stop_input = active
            if active and self.state == od.OPERATION_ENABLED:
                self._quick_stop()
            elif active and self.state in (od.READY_TO_SWITCH_ON, od.SWITCHED_ON):
                self._enter(od.SWITCH_ON_DISABLED)

    def fault(self, code: int = 0x2310, bits: int = ERROR_CURRENT) -> None:
        """A fault of the drive's own (default 0x2310: continuous over-current): EMCY,
        0x603F, the motor stops, FAULT."""
        with self.lock:
            self._fault(code, bits)

    def set_undervoltage(self, active: bool) -> None:
        """The DC link voltage drops (``active``): EMCY 0x3220, the power stage goes off
        (SWITCH ON DISABLED) and cannot switch on until the voltage is back."""
        with self.lock:
            self.undervoltage = active
            if active:
                self.raise_error("undervoltage", EMCY_UNDERVOLTAGE, ERROR_VOLTAGE)
                if self.state not in (od.FAULT, od.FAULT_REACTION_ACTIVE):
                    self._enter(od.SWITCH_ON_DISABLED)
            else:
                self.clear_error("undervoltage")
            self.publish()

    # -- the state machine --------------------------------------------------------------
    def _enter(self, state: str) -> None:
        """Go to ``state``; the statusword TPDOs of each state passed go out."""
        if state != self.state:
            self.state = state
            self.publish()

    def _quick_stop(self) -> None:
        """Transition 11 and the reaction 0x605A asks for (the twin's motor stops at once)."""
        option = self.stored(od.QUICK_STOP_OPTION.index)
        if option != 0:
            self._enter(od.QUICK_STOP_ACTIVE)
        if option not in QUICK_STOP_HOLDS:
            self._enter(od.SWITCH_ON_DISABLED)

    def _fault(self, code: int, bits: int) -> None:
        self.fault_code = code
        self.raise_error("fault", code, bits)
        if self.state in TORQUE_ON:
            self._enter(od.FAULT_REACTION_ACTIVE)  # the motor stops at once
        self._enter(od.FAULT)

    def _on_controlword(self, cw: int) -> None:
        rising = cw & ~self.controlword
        self.controlword = cw
        s = self.state
        if s in (od.FAULT, od.FAULT_REACTION_ACTIVE):
            if s == od.FAULT and rising & od.CW_FAULT_RESET:  # transition 15
                self.fault_code = 0
                self.clear_error("fault")
                self._enter(od.SWITCH_ON_DISABLED)
            return
        if cw & od.CW_FAULT_RESET:
            return
        if self.quick_stop_input:
            cw &= ~0x0004  # the input acts as a quick-stop command
        if cw & 0x0002 == 0:  # disable voltage: 7, 9, 10, 12
            self._enter(od.SWITCH_ON_DISABLED)
        elif cw & 0x0004 == 0:  # quick stop: 7, 10, 11 (none in QUICK STOP ACTIVE)
            if s == od.OPERATION_ENABLED:
                self._quick_stop()
            elif s in (od.READY_TO_SWITCH_ON, od.SWITCHED_ON):
                self._enter(od.SWITCH_ON_DISABLED)
        elif cw & 0x000F == 0x0006:  # shutdown: 2, 6, 8
            if s in (od.SWITCH_ON_DISABLED, od.SWITCHED_ON, od.OPERATION_ENABLED):
                self._enter(od.READY_TO_SWITCH_ON)
        elif self.undervoltage:
            return  # no power stage to switch on
        elif cw & 0x000F == 0x0007:  # switch on: 3; disable operation: 5
            if s in (od.READY_TO_SWITCH_ON, od.OPERATION_ENABLED):
                self._enter(od.SWITCHED_ON)
        elif cw & 0x000F == 0x000F:  # enable operation: 3 + 4, 4, 16
            if s == od.READY_TO_SWITCH_ON:
                self._enter(od.SWITCHED_ON)
                self._enter(od.OPERATION_ENABLED)
            elif s == od.SWITCHED_ON:
                self._enter(od.OPERATION_ENABLED)
            elif s == od.QUICK_STOP_ACTIVE:
                if self.stored(od.QUICK_STOP_OPTION.index) in QUICK_STOP_HOLDS:
                    self._enter(od.OPERATION_ENABLED)
