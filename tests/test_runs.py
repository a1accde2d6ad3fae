"""Whole runs on the simulated cell: end to end, faults, the status interface, resume, malformed trees."""

from __future__ import annotations

import hashlib
import json
from importlib import metadata

import pytest

from cell.runtime.cli import main
from cell.runtime.session import TreeCheckError, execute, plan_run
from cell.runtime.status import run_status
from optimizer.stores.sqlite import TrialStore
from optimizer.strategies.paperbot import MIN_OBSERVATIONS
from trees.registry import TASK_TREES

pytestmark = pytest.mark.slow(seconds=55)


def test_a_short_run_completes_and_status_reports_it(tmp_path, capsys):
    run = plan_run("airplane", trials=3, seed=1, optimizer="random", run_dir=tmp_path / "run")
    outcome = execute(run)
    assert outcome.state == "completed", outcome.reason
    status = run_status(run)
    assert status["state"] == "completed" and status["cell_kind"] == "simulated"
    assert (status["trials_planned"], status["trials_completed"], status["trials_failed"]) == (3, 3, 0)
    assert status["best"]["reward"] == max(t.reward for t in TrialStore(run.store_file).trials("completed"))
    assert set(status["best"]["design"]) == {
        "left_fold_mm",
        "left_fold_deg",
        "right_fold_mm",
        "right_fold_deg",
        "release_deg",
    }
    # a trial takes about the paper's 100 s of simulated time
    sim_per_trial = outcome.sim_s / 3
    assert 60.0 < sim_per_trial < 160.0, sim_per_trial

    assert main(["status", str(run.path), "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    for key in (
        "task",
        "optimizer",
        "seed",
        "state",
        "trials_planned",
        "trials_completed",
        "trials_failed",
        "best",
    ):
        assert key in printed
    assert printed["task"] == "airplane" and printed["optimizer"] == "random" and printed["seed"] == 1


def test_status_counts_the_wall_time_of_a_session_still_running(tmp_path, monkeypatch):
    import cell.runtime.status as status_module

    run = plan_run("airplane", trials=1, seed=1, optimizer="random", run_dir=tmp_path / "run")
    seen: list[dict] = []

    class FortyTwoSecondsIn:
        """The status module's clock: 42 s after the running session began."""

        @staticmethod
        def time() -> float:
            return run.read()["sessions"][-1]["started"] + 42.0

    def look(ctx, tick) -> None:
        if not seen:  # once, mid-run (the session is open: it records its wall time only as it ends)
            with monkeypatch.context() as patched:
                patched.setattr(status_module, "time", FortyTwoSecondsIn)
                seen.append(run_status(run))

    assert execute(run, on_tick=look).state == "completed"
    assert seen and seen[0]["state"] == "running"
    assert seen[0]["wall_s"] == pytest.approx(42.0)
    ended = run_status(run)  # ended: the session's own record
    assert ended["wall_s"] == run.read()["sessions"][-1]["wall_s"]


def test_run_json_records_configuration_tree_hash_and_version(tmp_path):
    run = plan_run("airplane", trials=1, seed=7, optimizer="random", run_dir=tmp_path / "run", faults="0.05")
    config = run.read()
    assert config["seed"] == 7 and config["trials_planned"] == 1
    assert config["cell"]["faults"]["misfeed"] == 0.05
    assert config["schema_version"] == 1
    assert config["paperbot_version"] == metadata.version("paperbot") != "unknown"
    # the run's own copy of its tree, byte for byte the shipped one, and its sha256 computed here
    assert config["tree_file"] == "tree.xml" and config["tree_source"].endswith("airplane.xml")
    copy = (run.path / "tree.xml").read_bytes()
    assert copy == TASK_TREES["airplane"].read_bytes()
    assert config["tree_sha256"] == hashlib.sha256(copy).hexdigest()
    # each session records the hash of the tree it ran (a resume refuses a changed copy:
    # tests/test_run_directory.py::test_a_resume_runs_the_tree_the_run_started_with)
    assert execute(run).state == "completed"
    (session,) = run.read()["sessions"]
    assert session["tree_sha256"] == hashlib.sha256(copy).hexdigest()
    assert session["tree_file"] == str(run.path / "tree.xml")


# The paper's strategy with a tiny surrogate: the same ask/fit/inverse-design path at a fraction of the
# cost (the paper's 4 x 512 network fitted 1000 steps per ask made the 100-trial run below take minutes).
CHEAP_PAPERBOT = {"fit_iterations": 20, "hidden_width": 8, "n_starts": 2, "design_steps": 3}


def test_every_fault_at_ten_percent_is_retried_or_recovered_and_never_a_reward(tmp_path):
    run = plan_run(
        "airplane", trials=100, seed=3, faults="0.1", run_dir=tmp_path / "run", max_consecutive_failures=10
    )
    assert run.read()["optimizer"] == "paperbot"  # the default, the paper's
    run.update(optimizer_options=CHEAP_PAPERBOT)  # read when the session builds its optimizer
    outcome = execute(run)
    assert outcome.state == "completed", outcome.reason
    store = TrialStore(run.store_file)
    completed = store.trials("completed")
    assert len(completed) == 100
    events = store.events()
    faults = [e["detail"]["kind"] for e in events if e["state"] == "fault"]
    for kind in ("misfeed", "fold_slip", "holder_miss", "camera_miss", "arm_error"):
        assert kind in faults, f"no {kind} fault happened"
    # every reward told is a measurement of a landing, taken after the trial's last fault
    for trial in completed:
        history = store.events(trial.trial)
        measured = [e for e in history if e["state"] == "measured"]
        assert measured and measured[-1]["detail"]["x_m"] == trial.reward
    retried = [t for t in completed if t.attempts > 1]
    assert retried, "no trial needed a rebuild at 10% faults"
    # the run's optimizer saw exactly the completed trials
    assert run_status(run)["trials_completed"] == 100
    branches = {t.proposal["branch"] for t in completed}
    assert branches == {"random", "greedy"}, branches  # the paper's epsilon-greedy inverse design ran


def test_a_malformed_tree_is_refused_with_file_and_line_before_anything_runs(tmp_path, capsys):
    bad = tmp_path / "bad.xml"
    source = TASK_TREES["airplane"].read_text()
    lines = source.splitlines()
    line_no = next(i for i, line in enumerate(lines, 1) if "<Fold " in line)
    bad.write_text(source.replace("<Fold ", "<Fodl ", 1))
    with pytest.raises(TreeCheckError):
        plan_run(str(bad), trials=1, run_dir=tmp_path / "never")
    assert not (tmp_path / "never").exists()
    assert main(["run", str(bad), "--trials", "1", "--run-dir", str(tmp_path / "never")]) == 2
    err = capsys.readouterr().err
    assert f"{bad}:{line_no}:" in err and "Fodl" in err
    assert main(["tree", "check", str(bad)]) == 2


def test_the_shipped_tree_checks_clean(capsys):
    assert main(["tree", "check", "airplane"]) == 0
    assert main(["tree", "show", "airplane"]) == 0
    assert "fold_left_wing" in capsys.readouterr().out


def test_unknown_optimizer_and_bad_trials_are_refused(tmp_path, capsys):
    assert main(["run", "airplane", "--optimizer", "magic", "--run-dir", str(tmp_path / "r")]) == 2
    assert "unknown optimizer 'magic'" in capsys.readouterr().err
    assert main(["run", "airplane", "--trials", "0", "--run-dir", str(tmp_path / "r")]) == 2
    assert not (tmp_path / "r").exists()


def test_optimizer_options_from_the_command_line_reach_the_strategy_and_run_json(tmp_path):
    run_dir = tmp_path / "r"
    options = ["--optimizer-option", "epsilon=1.0", "--optimizer-option", "fit_iterations=20"]
    assert main(["run", "airplane", "--trials", "4", "--run-dir", str(run_dir), "--quiet", *options]) == 0
    assert json.loads((run_dir / "run.json").read_text())["optimizer_options"] == {
        "epsilon": 1.0,
        "fit_iterations": 20,
    }
    # epsilon 1: the fourth ask, greedy by default (after three random ones), explores as well
    branches = [t.proposal.get("branch") for t in TrialStore(run_dir / "trials.sqlite").trials("completed")]
    assert branches == ["random"] * 4


@pytest.mark.parametrize(
    ("item", "message"),
    [
        (
            "patience=20",
            "optimizer 'paperbot' has no option 'patience'; its options: epsilon, fit_iterations",
        ),
        ("epsilon=2", "--optimizer-option epsilon=2: paperbot: epsilon must lie in [0, 1], got 2"),
        ("fit_iterations=many", '--optimizer-option fit_iterations="many": invalid literal for int()'),
        ("epsilon=fast", '--optimizer-option epsilon="fast": could not convert string to float'),
        ("n_starts=x", '--optimizer-option n_starts="x": a str is not a value this option takes'),
        ("warm_start=x.pt", "--optimizer-option warm_start: set it with --adapt-from"),
        ("epsilon", "--optimizer-option 'epsilon': expected KEY=VALUE"),
    ],
)
def test_a_bad_optimizer_option_is_refused_naming_it_before_anything_is_made(tmp_path, capsys, item, message):
    run_dir = tmp_path / "r"
    assert main(["run", "airplane", "--run-dir", str(run_dir), "--optimizer-option", item]) == 2
    assert message in capsys.readouterr().err
    assert not run_dir.exists()


def test_a_paperbot_run_saves_its_surrogate_and_adapt_from_starts_from_it(tmp_path):
    first = plan_run("airplane", trials=3, seed=2, run_dir=tmp_path / "first")
    assert first.read()["optimizer"] == "paperbot"  # the paper's method is the default
    assert execute(first).state == "completed"
    weights = first.path / "surrogate.pt"
    assert weights.is_file()

    # three trials with epsilon 0: the first two asks are random (MIN_OBSERVATIONS), the third greedy
    adapted = plan_run(
        "airplane",
        trials=MIN_OBSERVATIONS + 1,
        seed=3,
        run_dir=tmp_path / "adapted",
        adapt_from=first.path,
        optimizer_options={"epsilon": 0.0},
    )
    assert adapted.read()["optimizer_options"]["warm_start"] == str(weights.resolve())
    assert execute(adapted).state == "completed"
    store = TrialStore(adapted.store_file)
    proposals = [t.proposal for t in store.trials()]
    store.close()
    assert [p["branch"] for p in proposals] == ["random"] * MIN_OBSERVATIONS + ["greedy"]
    assert proposals[-1]["warm_start"] is True  # the greedy ask fitted from the first run's weights


def test_adapt_from_is_refused_without_saved_weights_or_for_another_strategy(tmp_path, capsys):
    plain = plan_run("airplane", trials=1, optimizer="random", run_dir=tmp_path / "plain")
    assert main(["run", "airplane", "--adapt-from", str(plain.path), "--run-dir", str(tmp_path / "a")]) == 2
    assert "no saved surrogate weights" in capsys.readouterr().err
    assert (
        main(
            [
                "run",
                "airplane",
                "--optimizer",
                "random",
                "--adapt-from",
                str(plain.path),
                "--run-dir",
                str(tmp_path / "b"),
            ]
        )
        == 2
    )
    assert "not for --optimizer random" in capsys.readouterr().err
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()
