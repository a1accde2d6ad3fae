"""The runner's own cost per tick on this machine: tree traversal plus tick logging, devices excluded.

Runs the airplane tree on the simulated cell for a few trials, twice in this process: once with
the tick log writing ticks.jsonl (as every run does) and once with logging replaced by a no-op
(the baseline), and prints the cost per tick of each and their ratio. Time spent inside the
devices (commands and polls of the simulated devices, and their physics) is measured by a
timing proxy around each device and subtracted, so the figures are the runner's own.

    python tests/benchmarks/tick_cost.py [--trials 5] [--seed 0] [--xarm-trials 1]

It also measures what driving real arms costs the tick thread: the same tree on the example
real cell file (``cell/examples/two-xarms.yaml``: two xArms through the xArm SDK, here on two
controller emulators on loopback, with quick arms and peripherals) against the simulated cell,
both in this process. The device time per tick there is the xArm driver's: submitting a command
to the arm's worker thread and polling its handle (the SDK's network calls run in the worker,
off the tick). Needs root (the emulator binds port 502); ``--xarm-trials 0`` skips it.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path
from typing import Any

from cell.factory import build_airplane_cell
from cell.runtime.runner import Runner
from cell.runtime.ticklog import TickLog
from cell.tasks import load_cell_config
from optimizer import make_optimizer
from optimizer.spaces import get_space
from optimizer.stores.sqlite import TrialStore
from skills.context import SkillContext
from trees.loader import load_tree
from trees.registry import TASK_TREES, skill_nodes


class DeviceTimer:
    """Accumulates the wall time spent in device calls."""

    def __init__(self) -> None:
        self.seconds = 0.0
        self.calls = 0
        self.by_kind: dict[str, list[float]] = {}  # "poll" / "command": [seconds, calls]

    def timed(self, fn: Any, kind: str = "command") -> Any:
        def call(*args: Any, **kwargs: Any) -> Any:
            self.calls += 1
            start = time.perf_counter()
            try:
                result = fn(*args, **kwargs)
            finally:
                spent = time.perf_counter() - start
                self.seconds += spent
                bucket = self.by_kind.setdefault(kind, [0.0, 0])
                bucket[0] += spent
                bucket[1] += 1
            return TimedHandle(result, self) if hasattr(result, "poll") else result

        return call


class TimedHandle:
    """A command handle whose polls count as device time."""

    def __init__(self, handle: Any, timer: DeviceTimer) -> None:
        self._handle, self._timer = handle, timer

    def poll(self) -> Any:
        return self._timer.timed(self._handle.poll, "poll")()

    def cancel(self) -> None:
        self._timer.timed(self._handle.cancel)()

    def __getattr__(self, name: str) -> Any:
        return getattr(self._handle, name)


class TimedDevice:
    """A device whose method calls count as device time."""

    def __init__(self, device: Any, timer: DeviceTimer) -> None:
        self._device, self._timer = device, timer

    def __getattr__(self, name: str) -> Any:
        attr = getattr(self._device, name)
        return self._timer.timed(attr) if callable(attr) else attr


class NullTickLog(TickLog):
    """The baseline: same interface, writes nothing."""

    def __init__(self) -> None:  # noqa: D107 - no file
        self.lines = 0

    def event(self, event: str, **fields: Any) -> None:  # noqa: D102
        pass

    def attach(self, root: Any, trial: Any) -> None:  # noqa: D102
        pass

    def tick(self, tick: int, root: Any, sim_time: float) -> int:  # noqa: D102
        root.tick_once()
        return 0

    def close(self) -> None:  # noqa: D102
        pass


def measure(
    trials: int, seed: int, with_log: bool, workdir: Path, cell_spec: str = "sim"
) -> dict[str, float]:
    config = load_cell_config(cell_spec)
    cell, _ = build_airplane_cell(config, seed=seed)
    cell.open()
    timer = DeviceTimer()
    for role in ("folder", "presser", "feeder", "holders", "cameras"):
        setattr(cell, role, TimedDevice(getattr(cell, role), timer))
    space = get_space("airplane5")
    store = TrialStore(workdir / f"trials-{with_log}.sqlite")
    ctx = SkillContext(cell, make_optimizer("random", space, seed=seed), space, "airplane5", store, trials)
    root = load_tree(TASK_TREES["airplane"], skill_nodes(), context=ctx)
    log = TickLog(workdir / f"ticks-{with_log}.jsonl", 0) if with_log else NullTickLog()
    runner = Runner(root, ctx, log, tick_period_s=1.0 / config.tick_hz)
    try:
        outcome = runner.run()
        device_s, device_calls = timer.seconds, timer.calls  # before closing: a disconnect is not a tick
        by_kind = {kind: tuple(v) for kind, v in timer.by_kind.items()}
    finally:
        cell.close()
    ctx.thinker.shutdown(wait=True)
    store.close()
    log.close()
    assert outcome.state == "completed", outcome.reason
    own = outcome.tick_overhead_s - device_s
    return {
        "ticks": outcome.ticks,
        "per_tick_us": own / outcome.ticks * 1e6,
        "device_us": device_s / outcome.ticks * 1e6,
        "lines": log.lines,
        "device_calls": device_calls,
        "device_us_per_call": device_s / max(device_calls, 1) * 1e6,
        "poll_us": by_kind.get("poll", (0.0, 1))[0] / max(by_kind.get("poll", (0.0, 1))[1], 1) * 1e6,
        "polls": by_kind.get("poll", (0.0, 0))[1],
        "command_us": by_kind.get("command", (0.0, 1))[0] / max(by_kind.get("command", (0.0, 1))[1], 1) * 1e6,
        "commands": by_kind.get("command", (0.0, 0))[1],
    }


def quick_xarm_cell(workdir: Path, hosts: tuple[str, str]) -> Path:
    """The example real cell file on the emulators' addresses, with quick arms and peripherals."""
    import yaml

    example = Path(__file__).resolve().parents[2] / "cell" / "examples" / "two-xarms.yaml"
    data = yaml.safe_load(example.read_text())
    data["tick_hz"] = 50
    # 300 mm/s, as the tests' quick cell: at 600 the presser's line down to the table would need
    # 154 deg/s of J3, over the safety guard's singularity margin (144 deg/s), and is refused
    for role, host in zip(("folder", "presser"), hosts, strict=True):
        data["devices"][role].update(host=host, speed_mm_s=300, acceleration_mm_s2=20000)
    data["devices"]["feeder"]["feed_s"] = 0.3
    data["devices"]["cameras"].update(background_s=0.1, locate_s=0.1)
    path = workdir / "two-xarms-quick.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def measure_xarm(trials: int, seed: int, workdir: Path) -> dict[str, float]:
    """The runner and device cost per tick on the example real cell, both arms on emulators."""
    from cell.emulators.xarm import XArmEmulator

    emulators = [XArmEmulator(host, time_scale=4.0).start() for host in ("127.0.0.201", "127.0.0.202")]
    try:
        cell_file = quick_xarm_cell(workdir, (emulators[0].host, emulators[1].host))
        return measure(trials, seed, True, workdir, str(cell_file))
    finally:
        for emulator in emulators:
            emulator.stop()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument(
        "--xarm-trials", type=int, default=1, help="trials on the emulated xArm cell (0: skip; needs root)"
    )
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        results: dict[bool, list[dict[str, float]]] = {True: [], False: []}
        for r in range(args.repeats):
            for with_log in (False, True):
                work = Path(tmp) / f"{r}"
                work.mkdir(exist_ok=True)
                results[with_log].append(measure(args.trials, args.seed, with_log, work))
    best = {k: min(v, key=lambda m: m["per_tick_us"]) for k, v in results.items()}
    base, logged = best[False], best[True]
    print(f"airplane tree, {args.trials} trials, {logged['ticks']} ticks, best of {args.repeats}")
    print(f"  runner, no tick log (baseline): {base['per_tick_us']:8.1f} us/tick")
    print(
        f"  runner, with tick log         : {logged['per_tick_us']:8.1f} us/tick "
        f"({logged['lines']} lines, {logged['lines'] / logged['ticks']:.2f} per tick)"
    )
    print(f"  ratio with/without log        : {logged['per_tick_us'] / base['per_tick_us']:8.2f}")
    print(f"  devices (excluded above)      : {logged['device_us']:8.1f} us/tick")
    print(
        f"  at the 10 Hz tick period the runner uses {logged['per_tick_us'] / 1e5 * 100:.3f}% of each period"
    )
    if args.xarm_trials <= 0:
        return
    with tempfile.TemporaryDirectory() as tmp:
        real = measure_xarm(args.xarm_trials, args.seed, Path(tmp))
    print(
        f"example real cell (two xArms on emulators), {args.xarm_trials} trial(s), {real['ticks']} ticks at 50 Hz"
    )
    print(f"  runner, with tick log         : {real['per_tick_us']:8.1f} us/tick")
    print(
        f"  devices (xArm driver polls)   : {real['device_us']:8.1f} us/tick, "
        f"{real['device_us_per_call']:.1f} us per call ({real['device_calls']} calls)"
    )
    print(
        f"  simulated devices, same tree  : {logged['device_us']:8.1f} us/tick, "
        f"{logged['device_us_per_call']:.1f} us per call; ratio per call "
        f"{real['device_us_per_call'] / logged['device_us_per_call']:.2f}"
    )
    for label, m in (("xArm cell", real), ("simulated", logged)):
        print(
            f"  {label:<10} handle poll {m['poll_us']:7.1f} us ({m['polls']} polls); command incl. safety "
            f"check {m['command_us']:7.1f} us ({m['commands']} commands)"
        )
    print(
        f"  ratio xArm/simulated: poll {real['poll_us'] / logged['poll_us']:.2f}, "
        f"command {real['command_us'] / logged['command_us']:.2f}"
    )


if __name__ == "__main__":
    main()
