"""``paperbot report``: plots and summary of real (simulated-cell) run directories, in every state a run can be in."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from cell.runtime.report import MARKDOWN_FILE, PLOT_FILES, write_report
from cell.runtime.report_data import landing_outlines, runway_layout, tick_log_faults
from cell.runtime.rundir import RunDirectory
from cell.runtime.session import execute, plan_run
from cell.signals.grip_force import grip_force
from optimizer.stores.sqlite import IN_PROGRESS, TrialStore
from skills.pull_testing import TRACES_FILE
from tests.helpers import finished_run

pytestmark = pytest.mark.slow(seconds=70)

REPO = Path(__file__).resolve().parents[1]


def _trials(run: RunDirectory):
    store = TrialStore(run.store_file, readonly=True)
    try:
        return store.trials(), store.events()
    finally:
        store.close()


@pytest.fixture(scope="module")
def airplane_run(tmp_path_factory) -> RunDirectory:
    """Three airplane trials: folds slip and cameras miss often enough."""
    run, _ = finished_run(
        tmp_path_factory.mktemp("airplane") / "run", "airplane", 3, faults="fold_slip=0.5,camera_miss=0.3"
    )
    return run


@pytest.fixture(scope="module")
def gripper_run(tmp_path_factory) -> RunDirectory:
    run, _ = finished_run(tmp_path_factory.mktemp("gripper") / "run", "gripper", 3)
    return run


def assert_drawn_png(path: Path) -> None:
    """A real PNG of a readable size with something drawn on it (not one flat colour)."""
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", path
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    assert image is not None, path
    height, width = image.shape[:2]
    assert height >= 300 and width >= 400, (path, image.shape)
    background = image[2, 2].astype(int)  # the corner: the figure's face
    drawn = np.any(np.abs(image.astype(int) - background) > 40, axis=2)
    assert drawn.mean() > 0.01, (path, drawn.mean())
    colours = (image[..., 0].astype(np.int32) << 16) | (image[..., 1].astype(np.int32) << 8) | image[..., 2]
    assert np.unique(colours).size > 8, path  # lines, text, antialiasing: not a flat blank


def table_rows(markdown: str) -> dict[int, list[str]]:
    """The rows of report.md's trial table, by trial number: the cells after the trial column."""
    rows = {}
    for line in markdown.splitlines():
        match = re.match(r"^\| (\d+) \|(.*)\|$", line)
        if match:
            rows[int(match.group(1))] = [cell.strip() for cell in match.group(2).split(" | ")]
    return rows


def check_report(report, run: RunDirectory, expected: set[str]) -> str:
    """The figures are those expected, each a drawn PNG referenced by report.md; every trial has its row."""
    assert set(report.images) == expected
    markdown = report.markdown.read_text()
    for name, path in report.images.items():
        assert path.name == PLOT_FILES[name]
        assert_drawn_png(path)
        assert f"]({path.name})" in markdown
        assert report.captions[name] and report.captions[name] in markdown
    for name in set(PLOT_FILES) - expected:
        assert not (report.markdown.parent / PLOT_FILES[name]).exists()
        assert f"]({PLOT_FILES[name]})" not in markdown
    assert len(report.lines()) == 1 + len(report.images)
    trials, _ = _trials(run)
    rows = table_rows(markdown)
    assert sorted(rows) == [t.trial for t in trials]
    for t in trials:
        state, attempts, reward = rows[t.trial][:3]
        assert (state, int(attempts)) == (t.state, t.attempts)
        if t.reward is None:
            assert reward == "-"
        else:
            assert float(reward) == pytest.approx(t.reward, rel=1e-5)
    return markdown


def test_airplane_report_draws_every_figure_and_a_row_per_trial(airplane_run, tmp_path):
    trials, events = _trials(airplane_run)
    assert {"completed", "failed"} <= {t.state for t in trials}, "the fixture's run needs a failed trial"
    report = write_report(airplane_run, tmp_path / "out")
    markdown = check_report(
        report, airplane_run, {"reward", "landings", "failures", "trial_time", "best_design"}
    )
    best = max((t for t in trials if t.state == "completed"), key=lambda t: t.reward)
    assert f"best       trial {best.trial}: {best.reward:.3f}" in markdown  # what `paperbot status` says
    assert "Cell **sim**" in markdown and "strategy **random**" in markdown
    failed = next(t for t in trials if t.state == "failed")
    assert failed.reason.replace("|", "\\|") in markdown
    completed = sum(t.state == "completed" for t in trials)
    assert f"Blob outlines for {completed} of {completed} landings" in markdown
    assert "Simulated seconds" in markdown
    store_faults = sum(e["state"] == "fault" for e in events)
    assert store_faults > 0 and sum(tick_log_faults(airplane_run.tick_log_file).values()) >= store_faults


def test_landing_blobs_from_the_masks_land_on_the_stored_landing_points(airplane_run, tmp_path):
    layout = runway_layout(airplane_run.read())
    trials, _ = _trials(airplane_run)
    for t in (t for t in trials if t.state == "completed"):
        landing = (t.measurement["x_m"], t.measurement["y_m"])
        polygons, nearest, missing = landing_outlines(
            airplane_run.path / "trials" / f"{t.trial:04d}", layout, landing
        )
        assert polygons and missing is None
        assert nearest is not None and nearest < 0.01  # the mask's blob is where the pipeline measured it
        inside = [cv2.pointPolygonTest(p.astype(np.float32), landing, False) >= 0 for p in polygons]
        assert any(inside), t.trial
    # without its saved frames and masks a landing is drawn as its point, and the report says so
    copy = RunDirectory(Path(shutil.copytree(airplane_run.path, tmp_path / "copy")))
    first = next(t.trial for t in trials if t.state == "completed")
    for mask in (copy.path / "trials" / f"{first:04d}").glob("landing_*"):
        mask.unlink()
    markdown = write_report(copy, tmp_path / "out").markdown.read_text()
    assert f"Landing point only (no blob drawn) for trial(s) {first} (" in markdown


def test_gripper_run_saves_the_traces_whose_peak_is_the_reward(gripper_run, tmp_path):
    trials, _ = _trials(gripper_run)
    completed = [t for t in trials if t.state == "completed"]
    assert len(completed) == 3
    for t in completed:
        path = gripper_run.path / "trials" / f"{t.trial:04d}" / TRACES_FILE
        assert path.read_text().splitlines()[0] == "t_s,left_n,right_n"
        table = np.loadtxt(path, delimiter=",", skiprows=1)
        assert table.shape == (240, 3)
        assert np.all(np.diff(table[:, 0]) > 0)
        assert grip_force(table[:, 1], table[:, 2]).force_n == t.reward  # the very samples measured
    report = write_report(gripper_run, tmp_path / "out")
    markdown = check_report(report, gripper_run, {"reward", "force_traces", "trial_time", "best_design"})
    ranked = sorted(completed, key=lambda t: t.reward)
    assert (
        f"the best trial ({ranked[-1].trial}) and the typical (median reward) trial ({ranked[1].trial})"
        in (markdown)
    )
    assert "saved traces give" not in markdown  # they agree with the store


def test_a_gripper_run_without_trace_files_says_so(gripper_run, tmp_path):
    copy = RunDirectory(Path(shutil.copytree(gripper_run.path, tmp_path / "copy")))
    for traces in copy.path.glob(f"trials/*/{TRACES_FILE}"):
        traces.unlink()
    report = write_report(copy, tmp_path / "out")
    markdown = check_report(report, copy, {"reward", "trial_time", "best_design"})
    assert "No force traces to plot" in markdown
    assert f"no {TRACES_FILE} saved with it" in markdown


def test_a_run_of_one_gripper_trial(tmp_path):
    run, _ = finished_run(tmp_path / "run", "gripper", 1, seed=4)
    report = write_report(run, tmp_path / "out")
    markdown = check_report(report, run, {"reward", "force_traces", "trial_time", "best_design"})
    assert "it is both the best and the typical one" in markdown


def test_a_run_whose_every_trial_failed_still_reports(tmp_path, airplane_run):
    run, _ = finished_run(
        tmp_path / "run", "airplane", 2, faults="camera_miss=1", seed=3, max_consecutive_failures=2
    )
    trials, events = _trials(run)
    assert trials and all(t.state == "failed" for t in trials)
    out = tmp_path / "out"
    write_report(airplane_run, out)  # an earlier report in the same folder: its stale figures must go
    report = write_report(run, out)
    markdown = check_report(report, run, {"reward", "failures", "trial_time"})
    assert "No trial has completed yet" in markdown
    assert "no best design" in markdown and "No landing has been measured yet" in markdown
    assert "state      aborted" in markdown
    store_faults = sum(e["state"] == "fault" and e["detail"]["kind"] == "camera_miss" for e in events)
    assert store_faults >= 2 * 3  # each trial: every measurement retried, every build retried
    assert tick_log_faults(run.tick_log_file)["camera_miss"] == store_faults


def test_a_run_not_started_yet_reports_its_status(tmp_path):
    run = plan_run("airplane", trials=5, optimizer="random", seed=0, run_dir=tmp_path / "run")
    report = write_report(run, tmp_path / "out")
    assert report.images == {}
    markdown = report.markdown.read_text()
    assert "state      paused (not started)" in markdown
    assert "No trials yet." in markdown and "no reward to plot" in markdown
    run.store_file.unlink()  # killed before the store was made: still a run that has not started
    assert "No trials yet." in write_report(run, tmp_path / "out2").markdown.read_text()


def test_a_damaged_store_is_a_sentence_not_a_traceback(gripper_run, tmp_path):
    copy = RunDirectory(Path(shutil.copytree(gripper_run.path, tmp_path / "copy")))
    for extra in copy.path.glob("trials.sqlite-*"):
        extra.unlink()
    copy.store_file.write_bytes(gripper_run.store_file.read_bytes()[:2048])  # torn: a disk that failed
    report = write_report(copy, tmp_path / "out")
    assert report.images == {}
    markdown = report.markdown.read_text()
    assert "cannot be read, so nothing is drawn" in markdown and "damaged" in markdown
    assert "The trials cannot be listed" in markdown


def test_a_report_made_while_the_run_runs(tmp_path):
    run = plan_run("airplane", trials=2, optimizer="random", seed=5, run_dir=tmp_path / "run")
    made = []

    def report_mid_trial(ctx, tick: int) -> None:
        current = ctx.store.in_progress()
        if not made and current is not None and current.trial == 2 and current.state == "building":
            made.append(write_report(RunDirectory.open(run.path), tmp_path / "out"))

    assert execute(run, on_tick=report_mid_trial).state == "completed"
    (report,) = made
    markdown = report.markdown.read_text()
    assert "state      running" in markdown
    assert "in progress trial 2 (building" in markdown
    rows = table_rows(markdown)
    assert rows[1][0] == "completed" and rows[2][0] in IN_PROGRESS and rows[2][2] == "-"
    assert "in progress (building)" in rows[2][-1]
    assert {"reward", "landings", "trial_time", "best_design"} == set(report.images)
    for path in report.images.values():
        assert_drawn_png(path)


def test_the_report_needs_no_display(airplane_run, tmp_path):
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "MPLBACKEND", "WAYLAND_DISPLAY")}
    code = (
        "import json, sys; from pathlib import Path\n"
        "from cell.runtime.rundir import RunDirectory\n"
        "from cell.runtime.report import write_report\n"
        f"report = write_report(RunDirectory.open({str(airplane_run.path)!r}), Path({str(tmp_path / 'out')!r}))\n"
        "assert 'matplotlib.pyplot' not in sys.modules\n"
        "print(json.dumps([str(p) for p in report.files]))\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stderr
    files = [Path(p) for p in json.loads(done.stdout.splitlines()[-1])]
    assert files[0].name == MARKDOWN_FILE and len(files) == 6
    for path in files[1:]:
        assert_drawn_png(path)


def test_paperbot_report_out_writes_the_files_and_names_each_and_reads_only_without_it(
    airplane_run, tmp_path
):
    def listing() -> list[str]:
        # without SQLite's -wal and -shm: a reader of a WAL database makes them if they are not
        # there (SQLite's own shared-memory index and an empty log), and only a writer removes them
        return sorted(p.name for p in airplane_run.path.iterdir() if not p.name.endswith(("-wal", "-shm")))

    before, trials_before = listing(), _trials(airplane_run)
    plain = subprocess.run(
        [sys.executable, "-m", "cell.runtime.cli", "report", str(airplane_run.path)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert plain.returncode == 0 and "report.md" not in plain.stdout
    out = tmp_path / "night"
    result = subprocess.run(
        [sys.executable, "-m", "cell.runtime.cli", "report", str(airplane_run.path), "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 0, result.stderr
    listed = [line.split("  ")[0] for line in result.stdout.splitlines() if line.startswith(str(out))]
    assert listed[0] == str(out / "report.md") and len(listed) >= 5
    for name in listed:
        assert Path(name).is_file()
    assert listing() == before  # the run directory is only read
    assert _trials(airplane_run) == trials_before  # and so is its store
