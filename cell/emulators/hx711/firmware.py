"""An emulated load-cell board: two HX711s read by a microcontroller printing ``millis,left,right``.

Use :class:`HX711Firmware` wherever a test or a dry run needs the gripper fixture's serial board
(``paperbot emulate hx711`` serves one: :mod:`cell.emulators.hx711.serve`): it prints
one line per sample on a pty at ``rate_hz`` (80, or 10 for a board whose RATE pin is low), the
forces of a profile in newtons turned into raw counts with a
:class:`~cell.drivers.load_cells.LoadCellCalibration`, the way the real firmware prints the
HX711's readings. It can misbehave on purpose: a boot banner after reset garbage, lines split
across writes, injected malformed lines, silence, a reboot mid-stream, a pulled cable; a
``script`` plays these by sample number (the faults of ``paperbot emulate hx711 --faults``).
The board has no identity to report: its firmware prints no serial number or ID line, only
the banner (a real board's identity is its USB serial number, which a pty has none of).

``millis`` is the emulated board's clock: ``boot_ms + round(i * 1000 / rate_hz)`` for sample
``i``. ``speedup`` makes the emulator print faster than that clock says (``speedup=8`` prints
an 80 Hz board's 240 samples in 0.375 s of wall time), for tests that are not about timing;
the driver judges rates from ``millis``, so it still sees an 80 Hz board. ``clock`` is the time
base that paces the printing (monotonic seconds, ``time.monotonic`` by default): a test that
passes a clock of its own decides how many samples are printed, one per slot of
``1 / (rate_hz * speedup)`` seconds of that clock, every slot printed however far it moved (on
the wall clock a board that fell more than 0.5 s behind, on a loaded machine, starts again
from now instead of printing a burst). Every sample printed
is logged in :attr:`HX711Firmware.sent`, so a test can compare what a driver recorded with what
the board sent, by ``millis``.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from cell.emulators.pty_device import PtyDevice

HX711_MIN = -(2**23)  #: the HX711's smallest count: its output is signed 24-bit (datasheet)
HX711_MAX = 2**23 - 1  #: its largest
MILLIS_WRAP = 2**32  #: the board's Arduino ``millis()`` is an unsigned 32-bit counter
TURN_S = 0.003  #: how often the firmware looks at a clock that is not the wall clock


class CellResponse(Protocol):
    """How the two cells turn force into counts: ``counts = offset + force * counts_per_newton``."""

    counts_per_newton_left: float
    counts_per_newton_right: float
    offset_left: float
    offset_right: float


@dataclass(frozen=True)
class LoadCells:
    """The two load cells of the board (a :class:`CellResponse`): what a person calibrating them would find."""

    counts_per_newton_left: float
    counts_per_newton_right: float
    offset_left: float = 0.0
    offset_right: float = 0.0


DEFAULT_BANNER = ("HX711 dual load cell v1.3", "gain 128, RATE=80Hz", "columns: millis,left,right")
RESET_GARBAGE = b"\xff\xfe\x00\xff\xf0"
#: What a ``script`` may have the board do before a sample: line noise that spoils that sample's
#: line (:data:`RESET_GARBAGE`), hang (its clock runs on), print again, reset, lose its cable.
SCRIPT_ACTIONS = ("garbage", "silence", "resume", "reboot", "unplug")


@dataclass(frozen=True)
class SentSample:
    """One sample line the emulated board printed."""

    index: int  #: sample number since (re)boot
    millis: int  #: the board time printed
    left_counts: int
    right_counts: int
    left_n: float  #: the force it stood for, before quantisation and noise
    right_n: float
    profile_index: int  #: which sample of the played profile, or -1 when idle


class HX711Firmware(PtyDevice):
    """The load-cell board on a pty; start it, point a driver at :attr:`port`, script its output."""

    def __init__(
        self,
        calibration: CellResponse,
        rate_hz: float = 80.0,
        *,
        speedup: float = 1.0,
        banner: Sequence[str] = DEFAULT_BANNER,
        garbage: bytes = RESET_GARBAGE,
        boot_ms: int = 1200,
        boot_delay_s: float = 0.0,
        split_lines: bool = False,
        noise_counts: float = 0.0,
        idle_n: tuple[float, float] = (0.0, 0.0),
        force_source: Callable[[], tuple[float, float]] | None = None,
        script: Callable[[int], Iterable[str]] | None = None,
        seed: int = 0,
        name: str = "hx711",
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        """A board whose cells read ``idle_n`` newtons until :meth:`play` gives them a profile.

        ``banner`` lines and ``garbage`` bytes are printed at boot before the first sample;
        ``boot_delay_s`` after :meth:`start` (so a driver that opens the port at once sees the
        boot, as a real board resets when the port opens).
        ``split_lines`` writes each line in two parts with a pause between (the split point
        moves from line to line). ``noise_counts`` is the standard deviation of white noise
        added to each count. ``force_source``, when given, is asked for the forces (N) of each
        sample while no profile plays, instead of ``idle_n``: the physics the cells stand under
        (a test ties it to a simulated pull test). ``script``, when given, is asked before each
        sample slot ``n`` (1-based, counted from :meth:`start` on, through reboots and silence)
        which of :data:`SCRIPT_ACTIONS` the board takes then, in order. ``clock``: the time
        base that paces the samples (the module's docstring), read once per turn of the
        firmware's thread, ``{name}-firmware``.
        """
        super().__init__(name)
        if rate_hz <= 0 or speedup <= 0:
            raise ValueError("rate_hz and speedup must be positive")
        self.calibration = calibration
        self.rate_hz = rate_hz
        self.speedup = speedup
        self.banner = tuple(banner)
        self.garbage = garbage
        self.boot_ms = boot_ms
        self.boot_delay_s = boot_delay_s
        self.split_lines = split_lines
        self.noise_counts = noise_counts
        self.idle_n = idle_n
        self.force_source = force_source
        self.script = script
        self._clock = clock
        self.sent: deque[SentSample] = deque(maxlen=200_000)  #: every sample printed, oldest first
        self.boots = 0  #: times the board booted (start, :meth:`reboot`)
        self._rng = np.random.default_rng(seed)
        self._lock = threading.Lock()
        self._printed = threading.Condition(self._lock)
        self._profile: tuple[np.ndarray, np.ndarray] | None = None
        self._profile_start = 0
        self._injections: list[bytes | Callable[[int], bytes]] = []
        self._silent = False
        self._reboot = False
        self._index = 0
        self._last_millis = boot_ms

    # -- scripting ----------------------------------------------------------------------------

    def play(self, left_n: Sequence[float] | np.ndarray, right_n: Sequence[float] | np.ndarray) -> None:
        """From the next sample on, print this force profile (N), then go back to ``idle_n``."""
        left, right = np.asarray(left_n, dtype=float), np.asarray(right_n, dtype=float)
        if left.shape != right.shape or left.ndim != 1:
            raise ValueError("left and right profiles must be one-dimensional and of one length")
        with self._lock:
            self._profile = (left, right)
            self._profile_start = self._index

    @property
    def playing(self) -> bool:
        """True while a profile is being printed."""
        with self._lock:
            return self._profile is not None

    def inject(self, data: bytes | Callable[[int], bytes]) -> None:
        """Print ``data`` before the next sample (or ``data(last_millis)``, for lines that refer to the time)."""
        with self._lock:
            self._injections.append(data)

    def silence(self) -> None:
        """Stop printing (the board hangs; its clock runs on)."""
        with self._lock:
            self._silent = True

    def resume(self) -> None:
        """Print again after :meth:`silence`."""
        with self._lock:
            self._silent = False

    def reboot(self) -> None:
        """Reset the board: garbage, banner, and its clock starts again from ``boot_ms``."""
        with self._lock:
            self._reboot = True

    def wait_samples(self, n: int, timeout_s: float = 5.0) -> None:
        """Block until ``n`` more samples have been printed."""
        with self._printed:
            target = self._index + n
            if not self._printed.wait_for(
                lambda: self._index >= target or self._stopping.is_set(), timeout_s
            ):
                raise TimeoutError(f"{self.name}: {n} samples not printed within {timeout_s:g} s")

    def sent_from(self, millis: int, count: int) -> list[SentSample]:
        """The ``count`` samples printed from board time ``millis`` on (since the last boot)."""
        with self._lock:
            samples = list(self.sent)
        start = next(i for i in range(len(samples) - 1, -1, -1) if samples[i].millis == millis)
        return samples[start : start + count]

    # -- firmware -----------------------------------------------------------------------------

    def _boot(self) -> None:
        self.boots += 1
        self._index = 0
        boot = self.garbage + b"".join(line.encode("ascii") + b"\r\n" for line in self.banner)
        if boot:
            self.write(boot)

    def _run(self) -> None:
        if self._stopping.wait(self.boot_delay_s):
            return
        with self._lock:
            self._boot()
        period = 1.0 / (self.rate_hz * self.speedup)
        wall_clock = self._clock is time.monotonic
        next_t = self._clock()
        slot = 0
        while not self._stopping.is_set():
            delay = next_t - self._clock()
            # a clock of the test's own moves only when it says: look again every few ms
            if delay > 0 and self._stopping.wait(delay if wall_clock else min(delay, TURN_S)):
                return
            if delay > 0 and not wall_clock:
                continue
            next_t += period
            if wall_clock and time.monotonic() - next_t > 0.5:  # far behind (a loaded machine): no burst
                next_t = time.monotonic()
            slot += 1
            with self._lock:
                if self.script is not None:
                    self._act(self.script(slot))
                    if self._closed:  # unplugged: whoever waits for samples gives up
                        self._printed.notify_all()
                        return
                if self._reboot:
                    self._reboot = False
                    self._boot()
                injections, self._injections = self._injections, []
                for item in injections:
                    self.write(item(self._last_millis) if callable(item) else item)
                line, sample = self._next_sample()
                self._index += 1
                if sample is not None:
                    self.sent.append(sample)
                    self._last_millis = sample.millis
                self._printed.notify_all()
            if line is None:
                continue
            if self.split_lines:
                cut = 1 + sample.index % (len(line) - 1) if sample is not None else 1
                self.write(line[:cut])
                self._stopping.wait(min(0.002, 0.4 * period))
                self.write(line[cut:])
            else:
                self.write(line)

    def _act(self, actions: Iterable[str]) -> None:
        """Take the script's actions before a sample (lock held)."""
        for action in actions:
            if action == "garbage":
                self._injections.append(RESET_GARBAGE)
            elif action in ("silence", "resume"):
                self._silent = action == "silence"
            elif action == "reboot":
                self._reboot = True
            elif action == "unplug":
                self.unplug()
            else:
                raise ValueError(f"unknown script action {action!r}; known: {', '.join(SCRIPT_ACTIONS)}")

    def _next_sample(self) -> tuple[bytes | None, SentSample | None]:
        millis = (self.boot_ms + round(self._index * 1000.0 / self.rate_hz)) % MILLIS_WRAP
        left_n, right_n = self.idle_n if self.force_source is None else self.force_source()
        k = -1
        if self._profile is not None:
            k = self._index - self._profile_start
            if k < self._profile[0].size:
                left_n, right_n = float(self._profile[0][k]), float(self._profile[1][k])
            else:
                self._profile, k = None, -1
        if self._silent:
            return None, None
        c = self.calibration
        raw = np.array(
            [
                left_n * c.counts_per_newton_left + c.offset_left,
                right_n * c.counts_per_newton_right + c.offset_right,
            ]
        )
        if self.noise_counts > 0:
            raw = raw + self.noise_counts * self._rng.standard_normal(2)
        left, right = (int(v) for v in np.clip(np.rint(raw), HX711_MIN, HX711_MAX))
        sample = SentSample(self._index, millis, left, right, left_n, right_n, k)
        return f"{millis},{left},{right}\r\n".encode("ascii"), sample
