"""The devices at the emulated arm's tool flange: the xArm Gripper and a vacuum cup on the tool IO.

The SDK reaches both through the controller: the gripper is Modbus RTU slave 8 on the tool's RS485
bus (register 124 passes an RTU frame through; host id 9 is the tool bus), and the vacuum cup is
driven by tool digital outputs 0/1 and sensed on tool digital input 0 (registers 127/128 write and
read the tool board's 16-bit registers). Register addresses are XCONF.ServoConf's
(core/config/x_config.py) and the xArm Gripper user manual's.
"""

from __future__ import annotations

import struct

GRIPPER_SLAVE_ID = 8  # XCONF.GRIPPER_ID
TOOL_HOST_ID = 9  # XCONF.ROBOT_RS485_HOST_ID
CONTROL_BOX_HOST_ID = 11  # XCONF.CONTROL_BOX_RS485_HOST_ID

#: Baud rates by index, as the tool board stores them (core/wrapper/uxbus_cmd.py UxbusCmd.BAUDRATES).
BAUDRATES = (
    4800,
    9600,
    19200,
    38400,
    57600,
    115200,
    230400,
    460800,
    921600,
    1000000,
    1500000,
    2000000,
    2500000,
)
GRIPPER_BAUD_INDEX = BAUDRATES.index(2000000)  # the xArm Gripper's factory baud rate

# xArm Gripper registers.
G_STATUS = 0x0000  # 0 stopped, 1 moving
G_ERROR = 0x000F
G_ENABLE = 0x0100
G_MODE = 0x0101
G_RESET_ERROR = 0x0109
G_SPEED = 0x0303  # r/min
G_TARGET = 0x0700  # int32 over two registers, high word first
G_POSITION = 0x0702  # int32 over two registers
G_VERSION = (0x0801, 0x0802, 0x0803)
#: Gripper firmware reported at G_VERSION; below 3.4.3 the SDK waits on the position (x3/gripper.py).
GRIPPER_FIRMWARE = (3, 3, 0)

GRIPPER_MIN_POS = -10
GRIPPER_MAX_POS = 850
GRIPPER_STROKE_MM = 86.0  # the fingers' opening at GRIPPER_MAX_POS (UFACTORY's specification)
#: Position pulses per mm of opening between the fingers (the SDK's own figure is 9.88235).
GRIPPER_PULSES_PER_MM = GRIPPER_MAX_POS / GRIPPER_STROKE_MM
#: Pulses per second per r/min of the speed register: 1500 r/min closes 850 pulses in about 1.7 s.
GRIPPER_PULSES_PER_RPM_S = 1.0 / 3.0

# Tool board registers (host id 9).
T_BAUD = 0x0A0B  # read: baud index
T_BAUD_WRITE = 0x1A0B  # write: baud index, applied by a soft reboot
T_SOFT_REBOOT = 0x0607
T_MODBUS_TIMEOUT = 0x0A0E
T_DIGITAL_IN = 0x0A14
T_DIGITAL_OUT = 0x0A15  # write: high byte = which outputs, low byte = their values
T_ANALOG_IN = (0x0A16, 0x0A17)
T_OUTPUT_STATE = 0x0A18
TOOL_BOARD_FIRMWARE = (2, 4, 0)

#: How long the cup takes to build vacuum on an object once the pump runs (s, on the real arm).
VACUUM_RISE_S = 0.15


class XArmGripper:
    """The xArm Gripper's registers and its finger motion (position 0 closed .. 850 open).

    ``object_mm``: an object that thick across the fingers (0: nothing). Fingers closing past it
    stop at its width (:data:`GRIPPER_PULSES_PER_MM`) and stay there, stalled short of their
    target and not moving, as a real gripper's do on what it grasped: the position register reads
    the width and the status register 0 (stopped), so the SDK's wait on the position sees the
    fingers stop short and returns 0. Opening moves away from it as usual.
    """

    def __init__(self, time_scale: float = 1.0, object_mm: float = 0.0) -> None:
        """A powered, disabled gripper, fully open, speed 1500 r/min, ``object_mm`` between its fingers."""
        self.time_scale = time_scale
        self.enabled = False
        self.mode = 0
        self.speed = 1500
        self.position = float(GRIPPER_MAX_POS)
        self.target = float(GRIPPER_MAX_POS)
        self.error_code = 0
        self.object_mm = object_mm
        self._last: float | None = None

    @property
    def object_mm(self) -> float:
        """The object between the fingers, mm across them (0: nothing)."""
        return self._object_mm

    @object_mm.setter
    def object_mm(self, width: float) -> None:
        if not 0.0 <= width <= GRIPPER_STROKE_MM:
            raise ValueError(
                f"an object between the fingers is 0..{GRIPPER_STROKE_MM:g} mm across, not {width:g}"
            )
        self._object_mm = float(width)

    @property
    def stop_position(self) -> float:
        """Where the fingers stop on the way to their target: the object's width when they close onto it."""
        width = self._object_mm * GRIPPER_PULSES_PER_MM
        if self._object_mm > 0 and self.target < width <= self.position + 1e-6:
            return width
        return self.target

    @property
    def moving(self) -> bool:
        """Whether the fingers are travelling (towards the target, or the object in their way)."""
        return self.enabled and abs(self.stop_position - self.position) > 1e-6

    def tick(self, now: float) -> None:
        """Move the fingers towards where they stop for the time since the last tick."""
        if self._last is not None and self.moving:
            step = self.speed * GRIPPER_PULSES_PER_RPM_S * self.time_scale * (now - self._last)
            stop = self.stop_position
            delta = stop - self.position
            self.position = stop if abs(delta) <= step else self.position + step * (1 if delta > 0 else -1)
        self._last = now

    def power_off(self) -> None:
        """Tool power cut (emergency stop): the gripper stops and forgets its enable."""
        self.enabled = False
        self.target = self.position

    def read(self, address: int) -> int | None:
        """One 16-bit register, or None if the gripper has no register there."""
        if address == G_STATUS:
            return 1 if self.moving else 0
        if address == G_ERROR:
            return self.error_code
        if address == G_ENABLE:
            return int(self.enabled)
        if address == G_MODE:
            return self.mode
        if address == G_SPEED:
            return self.speed
        if address in (G_TARGET, G_TARGET + 1, G_POSITION, G_POSITION + 1):
            value = round(self.target if address < G_POSITION else self.position) & 0xFFFFFFFF
            return value >> 16 if address in (G_TARGET, G_POSITION) else value & 0xFFFF
        if address in G_VERSION:
            return GRIPPER_FIRMWARE[G_VERSION.index(address)]
        if address == G_RESET_ERROR:
            return 0
        return None

    def write(self, address: int, value: int) -> bool:
        """Write one 16-bit register (a 32-bit target takes both halves); False if there is none."""
        if address == G_ENABLE:
            self.enabled = bool(value) and self.error_code == 0
            if not self.enabled:
                self.target = self.position
        elif address == G_MODE:
            self.mode = value
        elif address == G_SPEED:
            self.speed = max(0, min(value, 5000))
        elif address == G_RESET_ERROR:
            if value:
                self.error_code = 0
        elif address in (G_TARGET, G_TARGET + 1):
            raw = round(self.target) & 0xFFFFFFFF
            raw = (value << 16 | raw & 0xFFFF) if address == G_TARGET else (raw & 0xFFFF0000 | value)
            self.set_target(struct.unpack(">i", struct.pack(">I", raw))[0])
        else:
            return address in G_VERSION or address in (G_STATUS, G_ERROR, G_POSITION, G_POSITION + 1)
        return True

    def set_target(self, pulses: int) -> None:
        """New finger target (clamped to the stroke); the fingers only move while enabled."""
        self.target = float(max(GRIPPER_MIN_POS, min(GRIPPER_MAX_POS, pulses)))

    def handle_rtu(self, pdu: bytes) -> bytes | None:
        """Answer a Modbus RTU request (slave id, function, ...; no CRC), None if not addressed to it."""
        if len(pdu) < 2 or pdu[0] != GRIPPER_SLAVE_ID:
            return None
        function = pdu[1]
        if function == 0x03 and len(pdu) >= 6:
            address, count = struct.unpack_from(">HH", pdu, 2)
            values = [self.read(address + i) for i in range(count)]
            if any(v is None for v in values):
                return bytes([GRIPPER_SLAVE_ID, 0x83, 0x02])
            return bytes([GRIPPER_SLAVE_ID, 0x03, 2 * count]) + struct.pack(f">{count}H", *values)
        if function == 0x10 and len(pdu) >= 7:
            address, count = struct.unpack_from(">HH", pdu, 2)
            data = pdu[7 : 7 + 2 * count]
            if len(data) < 2 * count:
                return bytes([GRIPPER_SLAVE_ID, 0x90, 0x03])
            if count == 2 and address == G_TARGET:  # one 32-bit write, not two half-writes
                self.set_target(struct.unpack(">i", data)[0])
            elif not all(self.write(address + i, v) for i, v in enumerate(struct.unpack(f">{count}H", data))):
                return bytes([GRIPPER_SLAVE_ID, 0x90, 0x02])
            return bytes([GRIPPER_SLAVE_ID, 0x10]) + struct.pack(">HH", address, count)
        if function == 0x06 and len(pdu) >= 6:
            address, value = struct.unpack_from(">HH", pdu, 2)
            if not self.write(address, value):
                return bytes([GRIPPER_SLAVE_ID, 0x86, 0x02])
            return bytes(pdu[:6])
        return bytes([GRIPPER_SLAVE_ID, function | 0x80, 0x01])


class ToolIO:
    """The tool board: its digital outputs and inputs, the vacuum cup on them, and the bus baud rate."""

    def __init__(self, time_scale: float = 1.0) -> None:
        """Outputs off, no vacuum, baud rate set for the xArm Gripper."""
        self.time_scale = time_scale
        self.outputs = 0  # bit n = tool digital output n
        self.baud_index = GRIPPER_BAUD_INDEX
        self._pending_baud: int | None = None
        self.modbus_timeout_ms = 10
        self.object_at_cup = True  # whether something is under the cup to suck on
        self._pump_since: float | None = None

    @property
    def vacuum_on(self) -> bool:
        """The pump runs: output 0 high and output 1 (release valve) low."""
        return bool(self.outputs & 0x01) and not self.outputs & 0x02

    def tick(self, now: float) -> None:
        """Track since when the pump runs (the vacuum sensor lags it)."""
        if self.vacuum_on and self._pump_since is None:
            self._pump_since = now
        elif not self.vacuum_on:
            self._pump_since = None

    def vacuum_held(self, now: float) -> bool:
        """The cup's sensor (tool input 0): vacuum built on an object."""
        return (
            self.vacuum_on
            and self.object_at_cup
            and self._pump_since is not None
            and (now - self._pump_since) * self.time_scale >= VACUUM_RISE_S
        )

    def set_output(self, index: int, on: bool) -> None:
        """Set tool digital output ``index`` (0-based)."""
        self.outputs = self.outputs | (1 << index) if on else self.outputs & ~(1 << index)

    def power_off(self) -> None:
        """Tool power cut: every output drops (the pump stops)."""
        self.outputs = 0

    def read(self, address: int, now: float) -> int:
        """A tool board register; ones the emulator does not model read 0."""
        if address == T_BAUD:
            return self.baud_index
        if address == T_MODBUS_TIMEOUT:
            return self.modbus_timeout_ms
        if address == T_DIGITAL_IN:
            return int(self.vacuum_held(now))
        if address == T_OUTPUT_STATE:
            return self.outputs
        if address in (0x0801, 0x0802, 0x0803):
            return TOOL_BOARD_FIRMWARE[address - 0x0801]
        return 0

    def write(self, address: int, value: int, now: float) -> None:
        """Write a tool board register (digital outputs, baud rate, soft reboot, timeout)."""
        if address == T_DIGITAL_OUT:
            mask, bits = (value >> 8) & 0xFF, value & 0xFF
            self.outputs = (self.outputs & ~mask) | (bits & mask)
        elif address in (T_BAUD_WRITE, T_BAUD) and 0 <= value < len(BAUDRATES):
            self._pending_baud = value
        elif address == T_SOFT_REBOOT and self._pending_baud is not None:
            self.baud_index, self._pending_baud = self._pending_baud, None
        elif address == T_MODBUS_TIMEOUT:
            self.modbus_timeout_ms = value
        self.tick(now)
