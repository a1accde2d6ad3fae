"""``paperbot emulate grbl`` and ``paperbot emulate hx711``: firmware on the pty each prints, until SIGINT.

Each test starts the command as a subprocess, reads the one line it prints for the pty's path,
opens that pty with pyserial as a driver would, talks the firmware's protocol and checks the
answers; a SIGINT ends the emulator with exit code 0. The fault plans themselves are checked
without a subprocess: what each ``--faults`` item becomes in the firmware.
"""

from __future__ import annotations

import re
import subprocess
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import pytest
import serial

from cell.drivers.load_cells import LoadCellCalibration
from cell.drivers.serial_lines import LineAssembler
from cell.emulators.grbl import GrblFaultPlan
from cell.emulators.hx711 import HX711FaultPlan, HX711Firmware
from tests.emulator_process import REPO, EmulatorProcess
from tests.helpers import CLI, WAIT_S

pytestmark = pytest.mark.device_emulators

SAMPLE = re.compile(r"^(\d+),(-?\d+),(-?\d+)$")
NOISE = "\ufffd\ufffd\x00\ufffd\ufffd"  # the board's reset garbage, as the line assembler decodes it


class Emulator(EmulatorProcess):
    """A running ``paperbot emulate ...`` and the pty it announced (:attr:`port`)."""

    def __init__(self, args: list[str]) -> None:
        super().__init__(args)
        found = re.search(r" on (/dev/pts/\d+) ", self.announcement)
        assert found, self.announcement
        self.port = found.group(1)


@contextmanager
def emulator(*args: str) -> Iterator[Emulator]:
    emu = Emulator(list(args))
    try:
        yield emu
    finally:
        emu.kill()


class Port:
    """The host end of an emulator's pty: lines in (as the drivers assemble them), bytes out."""

    def __init__(self, path: str) -> None:
        self.serial = serial.serial_for_url(path, baudrate=115200, timeout=0.02)
        self._lines = LineAssembler()
        self._ready: list[str] = []

    def close(self) -> None:
        self.serial.close()

    def write(self, data: bytes) -> None:
        self.serial.write(data)

    def next_line(self) -> str:
        """The next non-empty line, without its end; AssertionError if none comes within WAIT_S."""
        deadline = time.monotonic() + WAIT_S
        while not self._ready:
            assert time.monotonic() < deadline, "no line from the emulator"
            data = self.serial.read(self.serial.in_waiting or 1)
            self._ready += [line for line in self._lines.feed(data) if line]
        return self._ready.pop(0)

    def read_until(self, done: Callable[[str], bool]) -> list[str]:
        """The lines up to and including the first that ``done`` accepts."""
        got = [self.next_line()]
        while not done(got[-1]):
            got.append(self.next_line())
        return got

    def send(self, line: str) -> list[str]:
        """Send a GRBL line; what came up to its ``ok`` or ``error:N``."""
        self.write(line.encode("ascii") + b"\n")
        return self.read_until(lambda text: text == "ok" or text.startswith("error:"))


@contextmanager
def opened(path: str) -> Iterator[Port]:
    port = Port(path)
    try:
        yield port
    finally:
        port.close()


def wake(port: Port) -> list[str]:
    """The driver's wake-up: GRBL boots on the first bytes (as on opening an Arduino) and prints its banner."""
    port.write(b"\r\n\r\n")
    return port.read_until(lambda text: text.startswith("Grbl "))


# -- paperbot emulate grbl ------------------------------------------------------------------------


def test_emulate_grbl_answers_on_the_pty_it_prints_and_stops_on_sigint():
    with emulator("grbl") as first, emulator("grbl") as second:
        assert first.announcement.startswith(f"GRBL 1.1h emulator on {first.port} (build info GRBLEMU")
        infos = []
        for emu in (first, second):
            with opened(emu.port) as port:
                assert wake(port) == ["Grbl 1.1h ['$' for help]"]
                port.write(b"?")  # realtime: a status report, no ok
                report = port.next_line()
                assert report.startswith("<Idle|MPos:0.000,0.000,0.000|FS:0,0"), report
                answer = port.send("$I")
                assert answer[1:] == ["[OPT:V,15,128]", "ok"], answer
                infos.append(answer[0])
        number = first.port.rsplit("/", 1)[1]
        assert infos[0] == f"[VER:1.1h.20190830:GRBLEMU{number:0>3}]"
        assert infos[0] != infos[1]  # each emulator reports its own build info
        assert first.interrupt() == 0
        assert second.interrupt() == 0


def test_emulate_grbl_plays_its_faults():
    with emulator("grbl", "--faults", "locked,error:33@2") as emu:
        assert "faults locked,error:33@2" in emu.announcement
        with opened(emu.port) as port:
            assert wake(port)[-1] == "Grbl 1.1h ['$' for help]"
            assert port.next_line() == "[MSG:'$H'|'$X' to unlock]"  # booted in the alarm lock
            assert port.send("G0 X1") == ["error:9"]  # line 1: locked
            assert port.send("G0 X1") == ["error:33"]  # line 2: the scripted error
            assert port.send("$X") == ["[MSG:Caution: Unlocked]", "ok"]
            assert port.send("G0 X1") == ["ok"]
        assert emu.interrupt() == 0


# -- paperbot emulate hx711 -----------------------------------------------------------------------


def samples(port: Port, n: int) -> list[tuple[int, int, int]]:
    """The next ``n`` sample lines as numbers (other lines skipped)."""
    got: list[tuple[int, int, int]] = []
    while len(got) < n:
        match = SAMPLE.match(port.next_line())
        if match:
            got.append((int(match[1]), int(match[2]), int(match[3])))
    return got


def test_emulate_hx711_prints_samples_at_80_hz_on_the_pty_it_prints_and_stops_on_sigint():
    with emulator("hx711") as emu:
        assert emu.announcement.startswith(f"HX711 load-cell board emulator on {emu.port} (80 Hz)")
        with opened(emu.port) as port:
            got = samples(port, 9)
        steps = {b[0] - a[0] for a, b in zip(got, got[1:], strict=False)}
        assert steps <= {12, 13}, got  # the board's clock: round(i * 1000 / 80) ms
        assert all(abs(left) < 200 and abs(right) < 200 for _, left, right in got)  # idle cells, zero offset
        assert emu.interrupt() == 0


def test_emulate_hx711_plays_its_faults():
    with emulator("hx711", "--faults", "rate:10,garbage=0.5") as emu:
        assert "(10 Hz); faults rate:10,garbage=0.5" in emu.announcement
        with opened(emu.port) as port:
            # line noise before a sample (not the reset garbage before the banner, if the open reset it)
            lines = port.read_until(
                lambda text: text.startswith(NOISE) and SAMPLE.match(text.removeprefix(NOISE))
            )
            got = samples(port, 3)
        assert SAMPLE.match(lines[-1].removeprefix(NOISE)), lines[-1]  # the spoiled line: a sample behind it
        assert all((millis - 1200) % 100 == 0 for millis, _, _ in got), got  # 10 Hz from boot at 1200 ms
        assert emu.interrupt() == 0


# -- bad --faults ----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("device", "spec", "reason"),
    [
        ("grbl", "error:99@3", "GRBL 1.1h has no error:99"),
        ("grbl", "smoke@3", "unknown fault kind 'smoke'"),
        ("hx711", "garbage@0", "samples are counted from 1"),
        ("hx711", "rate", "rate needs its hz"),
    ],
)
def test_a_bad_faults_value_is_one_line_and_exit_code_2(device, spec, reason):
    proc = subprocess.run(
        [*CLI, "emulate", device, "--faults", spec], capture_output=True, text=True, cwd=REPO
    )
    assert proc.returncode == 2
    assert proc.stdout == ""
    (line,) = proc.stderr.splitlines()
    assert line.startswith(f"paperbot: bad fault item {spec!r}: ") and reason in line, line


# -- the fault plans --------------------------------------------------------------------------------


def test_a_grbl_fault_plan_becomes_the_firmwares_own_options():
    plan = GrblFaultPlan.parse("error:33@12, alarm:2@20,slow:1.5@5,silent@40,unplug@50,locked")
    options = plan.firmware_options()
    assert options["errors"] == {12: 33} and options["alarms"] == {20: 2}
    assert options["slow_lines"] == {5: 1.5}
    assert options["silent_from_line"] == 40 and options["unplug_from_line"] == 50
    assert options["start_in_alarm"] is True
    assert plan.describe() == "error:33@12,alarm:2@20,slow:1.5@5,silent@40,unplug@50,locked"
    assert GrblFaultPlan.parse(None).describe() == "none"


def test_grbl_faults_by_chance_are_drawn_per_line_from_a_seed_and_leave_planned_lines_alone():
    plan = GrblFaultPlan.parse("error:33@3,error:20=0.2,slow:2=0.2")
    options = plan.firmware_options(seed=1)
    assert options["errors"][3] == 33
    drawn = set(options["errors"]) - {3}
    assert 0.15 < len([n for n in drawn if n <= 10_000]) / 10_000 < 0.25
    assert not drawn & set(options["slow_lines"])  # one fault per line, the first drawn
    assert options == plan.firmware_options(seed=1)
    assert options != plan.firmware_options(seed=2)


def test_an_hx711_fault_plan_scripts_its_faults_at_their_samples():
    plan = HX711FaultPlan.parse("garbage@3,silence:0.5@10,reboot@100,unplug@200,split,rate:10")
    options = plan.firmware_options()
    assert options["rate_hz"] == 10.0 and options["split_lines"] is True
    script = options["script"]
    actions = {n: script(n) for n in range(1, 300)}
    assert {n: a for n, a in actions.items() if a} == {
        3: ["garbage"],
        10: ["silence"],
        15: ["resume"],  # 0.5 s at 10 Hz
        100: ["reboot"],
        200: ["unplug"],
    }
    assert HX711FaultPlan.parse("silence@7").script()(7) == ["silence"]  # for good: no resume


def test_the_boards_script_plays_each_fault_at_its_sample():
    plan = HX711FaultPlan.parse("silence:0.1@5,reboot@20,unplug@30")
    board = HX711Firmware(LoadCellCalibration(42800.0, 43150.0), speedup=8.0, **plan.firmware_options())
    with board:
        board.wait_samples(1000, timeout_s=WAIT_S)  # returns once the cable is out, at sample 30
        printed = [sample.index for sample in board.sent]
    # samples 5-12 not printed (0.1 s at 80 Hz, the clock running on), the reset before 20, nothing from 30
    assert printed == [0, 1, 2, 3, *range(12, 19), *range(10)]
    assert board.boots == 2
