"""What a journal (stderr not a terminal) shows of a run: a line as each skill starts and ends.

On a real cell a trial takes minutes of wall time; the journal says what the cell is doing
meanwhile, one line per skill start and end, and the xArm SDK's own log goes to the run's tick
log (``sdk_log`` events) instead of the terminal. On the simulated cell the skill lines are off
unless asked for (they would be thousands a minute).
"""

from __future__ import annotations

import io
import json
import logging
import re
import subprocess
from types import SimpleNamespace

import py_trees
import pytest
from py_trees.common import Status
from rich.console import Console

from cell.drivers.xarm_sdk_import import SdkLogRoute, quiet_sdk_import
from cell.runtime.progress import RunProgress, SkillLines
from skills.base import Skill
from tests.helpers import CLI
from tests.test_real_cell import TIME_SCALE, quick_cell

# -- the skill lines of a small tree, without devices ---------------------------------------------


class Steps(Skill):
    """RUNNING for ``ticks`` ticks, then ``outcome`` with ``message``."""

    ACTION = "stepping"

    def __init__(self, name: str, ticks: int, outcome: Status = Status.SUCCESS, message: str = "") -> None:
        super().__init__(name)
        self.ticks, self.outcome, self.message = ticks, outcome, message

    def initialise(self) -> None:
        self.left = self.ticks

    def update(self) -> Status:
        if self.left > 0:
            self.left -= 1
            self.feedback_message = f"{self.ACTION}: {self.left} to go"
            return Status.RUNNING
        self.feedback_message = self.message or f"{self.ACTION}: done"
        return self.outcome


class Check(Skill):
    """A condition: never a line of its own."""

    BT_KIND = "Condition"

    def update(self) -> Status:
        return Status.SUCCESS


def small_tree() -> py_trees.behaviour.Behaviour:
    root = py_trees.composites.Sequence("run.trial", memory=True)
    root.add_children(
        [
            Check("run.trial.remaining"),
            Steps("run.trial.fold_left_wing", ticks=3),
            Steps("run.trial.measure_landing", ticks=1, message="landed at 1.75 m"),
            Steps("run.trial.think_ahead", ticks=0, message="no trial left to think about"),
            Steps(
                "run.trial.fold_right_wing",
                ticks=2,
                outcome=Status.FAILURE,
                message="fold_slip: folder: slipped",
            ),
        ]
    )
    return root


def tick_until_done(
    root: py_trees.behaviour.Behaviour, lines: SkillLines, trial_at: dict[int, int]
) -> list[str]:
    """Tick once a second of a made-up clock; ``trial_at[t]``: the trial under way from second t."""
    shown: list[str] = []
    trial = None
    for second in range(1, 30):
        trial = trial_at.get(second, trial)
        root.tick_once()
        shown += lines.changes(float(second), trial)
        if root.status != Status.RUNNING:
            return shown
    raise AssertionError(f"the tree did not finish: {shown}")


def test_skill_lines_tell_each_start_and_end_with_its_time_and_feedback():
    root = small_tree()
    lines = SkillLines(root)
    assert [node.name.rsplit(".", 1)[-1] for node in lines.skills] == [
        "fold_left_wing",
        "measure_landing",
        "think_ahead",
        "fold_right_wing",
    ]  # no condition, no composite
    shown = tick_until_done(root, lines, {1: 7, 5: 8})
    assert shown == [
        "trial 7: fold_left_wing started",
        "trial 7: fold_left_wing done in 3.0 s",  # its generic "stepping: done" is not repeated
        "trial 7: measure_landing started",
        "trial 7: measure_landing done in 1.0 s: landed at 1.75 m",  # the trial it started in
        "trial 8: think_ahead done in 0.0 s: no trial left to think about",  # within one tick: its end only
        "trial 8: fold_right_wing started",
        "trial 8: fold_right_wing failed after 2.0 s: fold_slip: folder: slipped",
    ]
    assert lines.changes(30.0, 8) == []  # nothing changed since


def test_a_skill_halted_while_running_and_started_again_has_its_lines():
    root = small_tree()
    lines = SkillLines(root)
    root.tick_once()
    root.tick_once()
    assert lines.changes(0.0, None) == ["between trials: fold_left_wing started"]
    root.stop(Status.INVALID)  # a timeout above it, or the run stopping
    assert lines.changes(1.5, 1) == ["between trials: fold_left_wing halted after 1.5 s"]
    root.tick_once()
    root.tick_once()
    assert lines.changes(2.0, 1) == ["trial 1: fold_left_wing started"]


def _context(simulated: bool, current_trial: int | None = 1) -> SimpleNamespace:
    """What RunProgress reads of a run context, for a run with no trial recorded yet."""
    return SimpleNamespace(
        clock=SimpleNamespace(simulated=simulated, now=lambda: 5.0),
        current_trial=current_trial,
        trials_recorded=0,
        store_worker=SimpleNamespace(view=SimpleNamespace(counts={"completed": 0, "failed": 0})),
        optimizer=SimpleNamespace(best=lambda: None),
        stats={"faults": {}},
    )


@pytest.mark.parametrize(
    ("simulated", "asked", "shown"),
    [(False, None, True), (True, None, False), (True, True, True), (False, False, False)],
)
def test_skill_lines_are_on_by_default_on_the_wall_clock_only(simulated, asked, shown):
    stream = io.StringIO()
    progress = RunProgress(1, stream=stream, skill_lines=asked)
    root = small_tree()
    progress.watch(root)
    root.tick_once()
    progress(_context(simulated), 1)
    progress.close()
    assert stream.getvalue() == ("trial 1: fold_left_wing started\n" if shown else "")


def test_asked_for_on_a_terminal_the_skill_lines_print_above_the_live_display():
    screen = io.StringIO()
    progress = RunProgress(1, console=Console(file=screen, force_terminal=True, width=120), skill_lines=True)
    root = small_tree()
    progress.watch(root)
    root.tick_once()
    progress(_context(simulated=True), 1)
    progress.close()
    assert "trial 1: fold_left_wing started" in screen.getvalue()
    quiet = io.StringIO()
    by_default = RunProgress(1, console=Console(file=quiet, force_terminal=True, width=120))
    root = small_tree()
    by_default.watch(root)
    root.tick_once()
    by_default(_context(simulated=False), 1)
    by_default.close()
    assert "started" not in quiet.getvalue()  # the live display shows the running skill instead


# -- the xArm SDK's log during a session -------------------------------------------------------------


def test_a_route_keeps_the_sdks_log_off_its_stream_and_gives_its_handlers_back():
    with quiet_sdk_import():
        from xarm.core.utils import log as sdk_log
    loggers = (sdk_log.logger, sdk_log.origin_logger)
    before = [(list(logger.handlers), logger.propagate) for logger in loggers]
    with SdkLogRoute() as route:
        assert all(
            not set(logger.handlers) & set(handlers)
            for logger, (handlers, _) in zip(loggers, before, strict=True)
        )
        assert not any(logger.propagate for logger in loggers)
        sdk_log.logger.error("report thread is break, connected=%s", False)
        sdk_log.origin_logger.info("[motion_enable], xArm is not ready to move")
        sdk_log.logger.info("below the SDK's own level: dropped as the SDK drops it")
        taken = route.drain()
    assert [(r.levelname, r.getMessage()) for r in taken] == [
        ("ERROR", "report thread is break, connected=False"),
        ("INFO", "[motion_enable], xArm is not ready to move"),
    ]
    assert route.drain() == []
    assert [(list(logger.handlers), logger.propagate) for logger in loggers] == before
    assert sdk_log.logger.level == logging.WARNING


# -- a run on two emulated xArms, its stderr a pipe -------------------------------------------------


def test_a_real_cell_run_in_a_journal_shows_each_skill_and_keeps_the_sdks_log_in_the_tick_log(
    tmp_path, xarm_emulator
):
    folder = xarm_emulator(faults="drop@12", time_scale=TIME_SCALE)  # the SDK logs the lost socket
    presser = xarm_emulator(time_scale=TIME_SCALE)
    cell_file = quick_cell(tmp_path, folder.host, presser.host)
    run_dir = tmp_path / "run"
    result = subprocess.run(
        CLI
        + ["run", "airplane", "--cell", str(cell_file), "--trials", "1", "--optimizer", "random"]
        + ["--run-dir", str(run_dir)],
        capture_output=True,  # stderr a pipe, as a journal is
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr
    lines = result.stderr.splitlines()
    assert "between trials: home_arms_at_start started" in lines
    assert "trial 1: fold_left_wing started" in lines
    assert any(re.fullmatch(r"trial 1: fold_left_wing done in \d+\.\d s", line) for line in lines), lines
    assert any(
        re.fullmatch(r"trial 1: measure_landing done in \d+\.\d s: landed at .+", line) for line in lines
    )
    failed = [
        line for line in lines if re.match(r"trial 1: \w+ failed after \d+\.\d s: connection_lost: ", line)
    ]
    assert failed, lines  # the dropped connection, as the tree saw it
    assert any(
        line.startswith("trial 1: ") and "(1/1 completed" in line for line in lines
    )  # the trial's line
    assert "[SDK]" not in result.stderr and "[SDK]" not in result.stdout
    assert "xArm is not ready to move" not in result.stderr + result.stdout
    records = [
        json.loads(line) for line in (run_dir / "ticks.jsonl").read_text().splitlines() if line.strip()
    ]
    sdk = [r for r in records if r["event"] == "sdk_log"]
    errors = [r for r in sdk if r["level"] == "ERROR" and r["logger"] == "xarm.core.utils.log"]
    assert errors, sdk  # what the SDK said of the lost socket, kept with the tick it came at
    assert all(
        isinstance(r["tick"], int) and r["message"] and re.fullmatch(r"\w+\.py:\d+", r["source"]) for r in sdk
    )
    assert any(r["trial"] == 1 for r in errors)
