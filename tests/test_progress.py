"""What ``paperbot run`` shows while it works: a live display on a terminal, one line a trial otherwise."""

from __future__ import annotations

import io
import re
import subprocess

from rich.console import Console

from cell.runtime.progress import BenchProgress, RunProgress
from cell.runtime.session import execute, plan_run
from tests.helpers import CLI


def test_without_a_terminal_each_finished_trial_is_one_plain_line(tmp_path):
    result = subprocess.run(
        CLI
        + ["run", "airplane", "--trials", "3", "--optimizer", "random", "--faults", "0.15"]
        + ["--seed", "3", "--run-dir", str(tmp_path / "run")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 0, result.stderr
    lines = [line for line in result.stderr.splitlines() if line.startswith("trial ")]
    assert [line.split(":")[0] for line in lines] == ["trial 1", "trial 2", "trial 3"]
    pattern = r"trial \d: ([\d.]+ m|failed \(.*\))  \(\d/3 completed, \d failed, best [\d.]+ m, (no faults|\d+ faults? \(.*\))(, ETA \d:\d\d:\d\d)?\)"
    assert all(re.fullmatch(pattern, line) for line in lines), lines
    assert "ETA" not in lines[0] and lines[-1].endswith(", ETA 0:00:00)")  # no estimate from one trial
    assert "\x1b[" not in result.stderr  # no terminal codes in a journal
    assert lines[-1].startswith("trial 3:") and "(3/3 completed" in lines[-1]


def test_on_a_terminal_the_live_display_shows_trials_best_faults_eta_and_the_running_skill(tmp_path):
    run = plan_run(
        "airplane",
        trials=3,
        optimizer="random",
        seed=3,
        faults="0.15",
        sim_speed=100,
        run_dir=tmp_path / "run",
    )
    screen = io.StringIO()
    progress = RunProgress(3, console=Console(file=screen, force_terminal=True, width=200), task="airplane")
    try:
        outcome = execute(run, on_tick=progress, on_tree=progress.watch)
    finally:
        progress.close()
    assert outcome.state == "completed"
    shown = re.sub(r"\x1b\[[0-9;?]*[A-Za-z]", "", screen.getvalue())
    assert "3/3" in shown and re.search(r"best [\d.]+ m, ", shown) and "ETA 0:00:" in shown
    assert re.search(r"\d+ faults? \((fold_slip|misfeed|holder_miss|camera_miss|arm_error) \d", shown), shown[
        -500:
    ]
    assert re.search(
        r"trial \d  (load_paper|fold_\w+_wing|press_\w+_crease|attach_holder|throw_plane|measure_landing): ",
        shown,
    )
    assert progress.eta_s() == 0.0  # nothing left


def test_the_bench_shows_its_runs_the_same_way():
    record = {"optimizer": "random", "space": "airplane5", "seed": 2, "best_so_far": [1.0, 2.5]}
    plain = io.StringIO()
    BenchProgress(4, stream=plain)(record, 1, 4)
    assert plain.getvalue() == "[1/4]   random airplane5 seed 2: best 2.50 m\n"
    screen = io.StringIO()
    live = BenchProgress(4, console=Console(file=screen, force_terminal=True, width=160))
    live(record, 3, 4)
    live.close()
    assert "3/4" in screen.getvalue() and "last: random airplane5 seed 2: best 2.50 m" in screen.getvalue()
