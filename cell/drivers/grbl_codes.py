"""GRBL 1.1's reply codes: the short names and meanings of its ``error:N`` and ``ALARM:N`` answers.

Two modules name GRBL's codes: the G-code check (:mod:`cell.drivers.grbl_gcode`) names the
``error:N`` GRBL would answer a line it refuses with, and the driver
(:mod:`cell.drivers.grbl_cutter`) describes each ``error:N`` and ``ALARM:N`` GRBL does answer in
the fault a person reads. The tables live here, apart from both, so that both say the same.
"""

from __future__ import annotations

from collections.abc import Mapping

ERROR_NAMES: Mapping[int, str] = {
    1: "expected command letter",
    2: "bad number format",
    3: "invalid statement",
    4: "negative value",
    5: "setting disabled",
    6: "value < 3 usec",
    7: "EEPROM read fail",
    8: "not idle",
    9: "G-code lock",
    10: "homing not enabled",
    11: "line overflow",
    12: "step rate > 30kHz",
    13: "check door",
    14: "line length exceeded",
    15: "travel exceeded",
    16: "invalid jog command",
    17: "setting disabled (laser)",
    20: "unsupported command",
    21: "modal group violation",
    22: "undefined feed rate",
    23: "command value not integer",
    24: "axis command conflict",
    25: "word repeated",
    26: "no axis words",
    27: "invalid line number",
    28: "value word missing",
    29: "unsupported coordinate system",
    30: "G53 invalid motion mode",
    31: "axis words exist",
    32: "no axis words in plane",
    33: "invalid target",
    34: "arc radius error",
    35: "no offsets in plane",
    36: "unused words",
    37: "G43 dynamic axis error",
    38: "max value exceeded",
}  #: short names of GRBL 1.1's ``error:N`` codes

ERROR_MEANINGS: Mapping[int, str] = {
    1: "G-code words consist of a letter and a value. Letter was not found.",
    2: "Missing the expected G-code word value or numeric value format is not valid.",
    3: "Grbl '$' system command was not recognized or supported.",
    4: "Negative value received for an expected positive value.",
    5: "Homing cycle failure. Homing is not enabled via settings.",
    6: "Minimum step pulse time must be greater than 3usec.",
    7: "An EEPROM read failed. Auto-restoring affected EEPROM to default values.",
    8: "Grbl '$' command cannot be used unless Grbl is IDLE. Ensures smooth operation during a job.",
    9: "G-code commands are locked out during alarm or jog state.",
    10: "Soft limits cannot be enabled without homing also enabled.",
    11: "Max characters per line exceeded. Received command line was not executed.",
    12: "Grbl '$' setting value cause the step rate to exceed the maximum supported.",
    13: "Safety door detected as opened and door state initiated.",
    14: "Build info or startup line exceeded EEPROM line length limit. Line not stored.",
    15: "Jog target exceeds machine travel. Jog command has been ignored.",
    16: "Jog command has no '=' or contains prohibited g-code.",
    17: "Laser mode requires PWM output.",
    20: "Unsupported or invalid g-code command found in block.",
    21: "More than one g-code command from same modal group found in block.",
    22: "Feed rate has not yet been set or is undefined.",
    23: "G-code command in block requires an integer value.",
    24: "More than one g-code command that requires axis words found in block.",
    25: "Repeated g-code word found in block.",
    26: "No axis words found in block for g-code command or current modal state which requires them.",
    27: "Line number value is invalid.",
    28: "G-code command is missing a required value word.",
    29: "G59.x work coordinate systems are not supported.",
    30: "G53 only allowed with G0 and G1 motion modes.",
    31: "Axis words found in block when no command or current modal state uses them.",
    32: "G2 and G3 arcs require at least one in-plane axis word.",
    33: "Motion command target is invalid.",
    34: "Arc radius value is invalid.",
    35: "G2 and G3 arcs require at least one in-plane offset word.",
    36: "Unused value words found in block.",
    37: "G43.1 dynamic tool length offset is not assigned to configured tool length axis.",
    38: "Tool number greater than max supported value.",
}  #: GRBL 1.1's ``error:N`` codes (grbl's doc/csv/error_codes_en_US.csv)

ALARM_NAMES: Mapping[int, str] = {
    1: "hard limit",
    2: "soft limit",
    3: "abort during cycle",
    4: "probe fail",
    5: "probe fail",
    6: "homing fail",
    7: "homing fail",
    8: "homing fail",
    9: "homing fail",
    10: "homing fail",
}  #: short names of GRBL 1.1's ``ALARM:N`` codes

ALARM_MEANINGS: Mapping[int, str] = {
    1: "Hard limit has been triggered. Machine position is likely lost due to sudden halt. Re-homing is highly recommended.",
    2: "Soft limit alarm. G-code motion target exceeds machine travel. Machine position retained. Alarm may be safely unlocked.",
    3: "Reset while in motion. Machine position is likely lost due to sudden halt. Re-homing is highly recommended.",
    4: "Probe fail. Probe is not in the expected initial state before starting probe cycle.",
    5: "Probe fail. Probe did not contact the workpiece within the programmed travel for G38.2 and G38.4.",
    6: "Homing fail. The active homing cycle was reset.",
    7: "Homing fail. Safety door was opened during homing cycle.",
    8: "Homing fail. Pull off travel failed to clear limit switch.",
    9: "Homing fail. Could not find limit switch within search distances.",
    10: "Homing fail. Second dual axis limit switch failed to trigger within configured search distance.",
}  #: GRBL 1.1's ``ALARM:N`` codes (grbl's doc/csv/alarm_codes_en_US.csv)

POSITION_LOST_ALARMS = frozenset({1, 3, 6, 7, 8, 9, 10})  #: alarms after which GRBL advises re-homing
