"""The run directory's soundness, tried as a careless night would try it, with figures.

One script on purpose (over 600 lines): the seven parts share the run-making and checking helpers,
and the campaign is run and read as one report.

Seven parts, each counting what it tried and what held:

1. kill -9 at random moments: simulated runs with faults, killed after random gaps and resumed
   until they end; each must hold every planned trial exactly once (proposed once, completed
   once), no trial built more often than the tree allows, and equal, trial for trial (design,
   outcome, reward, attempts), the uninterrupted run of its seed.
2. concurrent resumes: several ``paperbot resume`` of one run started at once; exactly one may
   drive the cell, the others refuse with one line naming the holder, and the run completes.
3. a full disk: runs on a small tmpfs whose free space is cut to a few sizes, so the disk fills
   at different moments (tick log, store, run.json); each must exit 1 with "no space left" (or,
   too full to open the store at all, refuse with one line before starting), and resume once
   space is freed, every trial exactly once. Needs root (mount); else skipped.
4. damaged stores and run files: a completed run damaged in one way each (store truncated,
   emptied, replaced by garbage or deleted; run.json deleted, torn, missing a field, of a wrong
   type, from a newer schema; the tree copy edited or deleted; the tick log torn); resume must
   refuse with one line and change nothing, or (a torn log) go on.
5. bad inputs: options and files that must each give one line (exit 2) and create nothing.
6. fuzzed tree and cell files: mutations of the shipped trees and cell files (bytes flipped,
   lines dropped or repeated, tags and attribute values replaced, the file cut short, nesting,
   entities, junk values, duplicate keys...); ``tree check``/``cell check`` and ``run`` must
   agree, a refusal is one line (exit 2) with nothing created, and no input gives a traceback.
7. signals at start-up: SIGINT or SIGTERM at a random moment of a run's first seconds; before
   the run starts, one line, exit 130 or 143 and nothing left; after, a paused run that resume
   completes with every trial exactly once.

    python tests/benchmarks/soundness_campaign.py [--kill-runs 8] [--fuzz 300] [--seed 0]

Exits 1 if anything did not hold. ``--quick`` runs each part small (what the test suite runs).
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import io
import json
import os
import random
import shutil
import signal
import sqlite3
import subprocess
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # the repository, for tests.helpers

from cell.runtime.cli import main as paperbot  # noqa: E402
from cell.runtime.session import execute, plan_run  # noqa: E402
from optimizer.stores.sqlite import TrialStore  # noqa: E402
from tests.helpers import AIRPLANE_SIM_CELL_YAML, ALIAS_BOMB_YAML, CLI  # noqa: E402
from trees.registry import TASK_TREES  # noqa: E402

EXAMPLE_CELL = Path(__file__).resolve().parents[2] / "cell" / "examples" / "two-xarms.yaml"
SIM_CELL_YAML = """\
name: sim-airplane
tick_hz: 10
devices:
  folder: {type: sim_arm}
  presser: {type: sim_arm}
  feeder: {type: sim_feeder}
  holders: {type: sim_holder_rack, count: 200}
  cameras: {type: sim_cameras}
"""

GOOD_CELL_YAML = AIRPLANE_SIM_CELL_YAML  # FOLDER: where one bad setting of the folding arm goes


@dataclass
class Part:
    """What one part of the campaign tried, and what did not hold."""

    name: str
    tried: int = 0
    figures: dict[str, int | float | str] = field(default_factory=dict)
    problems: list[str] = field(default_factory=list)
    skipped: str | None = None

    def fail(self, what: str) -> None:
        self.problems.append(what)


# -- helpers ---------------------------------------------------------------------------------------


def start(args: list[str], cwd: Path) -> subprocess.Popen:
    return subprocess.Popen(CLI + args, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def in_process(args: list[str]) -> tuple[int, str]:
    """``paperbot ARGS`` in this process: (exit code, stderr); a traceback is exit code -1."""
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            code = paperbot(args)
        except SystemExit as exc:  # argparse's usage errors
            code = int(exc.code or 0)
        except BaseException as exc:  # noqa: BLE001 - a traceback is what this campaign looks for
            return -1, f"{type(exc).__name__}: {exc}"
    return code, err.getvalue()


def one_line(code: int, stderr: str) -> bool:
    """A refusal as the product promises it: exit 2, one line (argparse's usage line allowed) naming the cause."""
    lines = [line for line in stderr.strip().splitlines() if not line.startswith("usage:")]
    lines = [line for line in lines if not line.startswith(" ")]  # argparse's wrapped usage
    return code == 2 and len(lines) == 1 and lines[0].startswith("paperbot") and "Traceback" not in stderr


def file_errors(code: int, stderr: str, path: Path) -> bool:
    """A checker's refusal: exit 2, no traceback, and every line names the file (one per problem)."""
    lines = stderr.strip().splitlines()
    named = all(line.startswith(("paperbot", str(path))) or line.startswith(" ") for line in lines)
    return code == 2 and bool(lines) and named and "Traceback" not in stderr


def tree_digest(path: Path) -> str:
    """A digest of every file under ``path`` (names and bytes): 'nothing changed' is an equal digest."""
    digest = hashlib.sha256()
    if not path.exists():
        return "absent"
    for item in sorted(p for p in path.rglob("*") if p.is_file() and p.name != "lock"):
        if item.name.endswith("-shm") or (item.name.endswith("-wal") and item.stat().st_size == 0):
            continue  # SQLite's WAL index and empty log, which any reader of a WAL store creates
        digest.update(str(item.relative_to(path)).encode())
        digest.update(item.read_bytes())
    return digest.hexdigest()


def outcomes(store_file: Path) -> list[tuple]:
    store = TrialStore(store_file, readonly=True)
    try:
        return [(t.trial, t.state, t.design, t.reward, t.attempts) for t in store.trials()]
    finally:
        store.close()


def exactly_once(store_file: Path, planned: int) -> list[str]:
    """What is wrong with a finished run's trials (lost, duplicated, re-run, over-built)."""
    problems = []
    store = TrialStore(store_file, readonly=True)
    try:
        completed = store.trials("completed")
        if len(completed) != planned:
            problems.append(f"{len(completed)} of {planned} trials completed")
        for trial in store.trials():
            states = [e["state"] for e in store.events(trial.trial)]
            if states.count("proposed") != 1:
                problems.append(f"trial {trial.trial} proposed {states.count('proposed')} times")
            if states.count("completed") + states.count("failed") != 1:
                problems.append(f"trial {trial.trial} ended {states.count('completed')} times")
            if trial.attempts > 3:
                problems.append(f"trial {trial.trial} built {trial.attempts} times (the tree allows 3)")
        if store.in_progress() is not None:
            problems.append("a trial is still in progress")
    finally:
        store.close()
    return problems


# -- 1. kill -9 at random moments ----------------------------------------------------------------


def _session_began(proc: subprocess.Popen, tick_log: Path, size: int, timeout_s: float = 120.0) -> bool:
    """Wait until the session ``proc`` logged past ``size`` bytes of the tick log (False if it ended first)."""
    deadline = time.monotonic() + timeout_s
    while proc.poll() is None and time.monotonic() < deadline:
        if tick_log.exists() and tick_log.stat().st_size > size:
            return True
        time.sleep(0.005)
    return proc.poll() is None


def kill_campaign(part: Part, root: Path, runs: int, rng: random.Random) -> None:
    kills = 0
    trials_checked = 0
    for number in range(runs):
        seed = rng.randrange(1000)
        trials = rng.choice((8, 10, 12))
        faults = f"misfeed=0.1,fold_slip={rng.choice((0.05, 0.1, 0.2))},holder_miss=0.1,camera_miss=0.1"
        run_dir = root / f"kill{number}"
        run_cmd = ["run", "airplane", "--trials", str(trials), "--seed", str(seed), "--faults", faults]
        run_cmd += ["--optimizer", "random", "--run-dir", str(run_dir), "--sim-speed", "1000", "--quiet"]
        run_cmd += ["--max-failures", "20"]
        tick_log = run_dir / "ticks.jsonl"
        logged = 0
        proc = start(run_cmd, root)
        for _ in range(40):
            # a random moment of the session's own progress, counted from its first tick log line:
            # an interpreter's start takes 0.5 s on a quiet machine and several on a loaded one, where
            # a gap counted from the start would kill most sessions before they opened the run
            began = _session_began(proc, tick_log, logged)
            try:
                proc.wait(timeout=rng.uniform(0.0, 2.0) if began else None)
                break
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
                kills += 1
                resume = ["resume", str(run_dir), "--quiet"]
                logged = tick_log.stat().st_size if tick_log.exists() else 0
                proc = start(resume if (run_dir / "run.json").exists() else run_cmd, root)
        _, err = proc.communicate(timeout=300)
        part.tried += 1
        if proc.returncode != 0:
            part.fail(f"run {number} (seed {seed}) ended with exit {proc.returncode}: {err.strip()[-200:]}")
            continue
        for problem in exactly_once(run_dir / "trials.sqlite", trials):
            part.fail(f"run {number} (seed {seed}): {problem}")
        calm = plan_run(
            "airplane",
            trials=trials,
            seed=seed,
            optimizer="random",
            faults=faults,
            max_consecutive_failures=20,
            run_dir=root / f"calm{number}",
        )
        execute(calm)
        killed, uninterrupted = outcomes(run_dir / "trials.sqlite"), outcomes(calm.store_file)
        trials_checked += len(killed)
        for a, b in zip(killed, uninterrupted, strict=False):
            if a != b:
                part.fail(f"run {number} (seed {seed}): trial {a[0]} differs from the uninterrupted run")
                break
        if len(killed) != len(uninterrupted):
            part.fail(f"run {number}: {len(killed)} trials against {len(uninterrupted)} uninterrupted")
    part.figures.update(runs=runs, kills=kills, trials_compared=trials_checked)


# -- 2. concurrent resumes --------------------------------------------------------------------------


def concurrent_campaign(part: Part, root: Path, rounds: int, racers: int) -> None:
    refused_one_line = 0
    for number in range(rounds):
        run = plan_run("airplane", trials=8, seed=number, optimizer="random", run_dir=root / f"race{number}")
        procs = [start(["resume", str(run.path)], root) for _ in range(racers)]
        results = [(p.wait(timeout=300), *p.communicate()) for p in procs]
        part.tried += racers
        # a racer that found the lock free only after the winner had finished drove nothing either
        late = [code for code, _, err in results if code == 0 and "nothing to resume" in err]
        drove = [code for code, _, err in results if code == 0 and "nothing to resume" not in err]
        refused = [(code, err) for code, _, err in results if code != 0]
        part.figures["found_it_finished"] = part.figures.get("found_it_finished", 0) + len(late)
        if len(drove) != 1:
            part.fail(f"round {number}: {len(drove)} resumes drove the cell")
        for code, err in refused:
            if one_line(code, err) and "in use by" in err:
                refused_one_line += 1
            else:
                part.fail(f"round {number}: a loser exited {code}: {err.strip()[-200:]}")
        for problem in exactly_once(run.store_file, 8):
            part.fail(f"round {number}: {problem}")
    part.figures.update(rounds=rounds, resumes=rounds * racers, refused_with_one_line=refused_one_line)


# -- 3. a full disk -----------------------------------------------------------------------------------


def full_disk_campaign(part: Part, root: Path, cuts: list[int]) -> None:
    mount_point = root / "small"
    mount_point.mkdir()
    mounted = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=4m", "tmpfs", str(mount_point)], capture_output=True, text=True
    )
    if mounted.returncode != 0:
        part.skipped = f"cannot mount a small tmpfs: {mounted.stderr.strip()}"
        return
    clean_exits = resumed = refused_before_start = 0
    try:
        for number, left in enumerate(cuts):
            run = plan_run(
                "airplane", trials=4, seed=number, optimizer="random", run_dir=mount_point / f"r{number}"
            )
            filler = mount_point / "filler"
            filler.write_bytes(b"\0" * max(0, shutil.disk_usage(mount_point).free - left))
            result = subprocess.run(
                CLI + ["resume", str(run.path), "--quiet"], capture_output=True, text=True
            )
            part.tried += 1
            last = result.stderr.strip().splitlines()[-1] if result.stderr.strip() else ""
            if result.returncode == 0:
                pass  # the space left was enough for the whole run: nothing to check but the trials
            elif (
                result.returncode == 1
                and "Traceback" not in result.stderr
                and ("No space left on device" in last or "disk is full" in last)
            ):
                clean_exits += 1
            elif one_line(result.returncode, result.stderr) and "no space left on device" in last:
                refused_before_start += 1  # too full to open the store at all: refused, nothing started
            else:
                part.fail(f"{left} bytes left: exit {result.returncode}: {result.stderr.strip()[-300:]}")
            filler.unlink()
            again = subprocess.run(CLI + ["resume", str(run.path), "--quiet"], capture_output=True, text=True)
            if again.returncode == 0:
                resumed += 1
            else:
                part.fail(
                    f"{left} bytes left: resume after freeing space exited {again.returncode}: {again.stderr[-300:]}"
                )
            for problem in exactly_once(run.store_file, 4):
                part.fail(f"{left} bytes left: {problem}")
            shutil.rmtree(run.path)
    finally:
        subprocess.run(["umount", "-l", str(mount_point)], capture_output=True)
    part.figures.update(
        disk_fills=len(cuts),
        failed_cleanly_exit_1=clean_exits,
        refused_before_starting=refused_before_start,
        resumed_to_the_end=resumed,
    )


# -- 4. damaged stores and run files --------------------------------------------------------------


def _edit_json(path: Path, change: Callable[[dict], None]) -> None:
    data = json.loads(path.read_text())
    change(data)
    path.write_text(json.dumps(data))


def _half_store(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def _drop_table(path: Path) -> None:
    db = sqlite3.connect(path)
    db.execute("DROP TABLE events")
    db.commit()
    db.close()


READ_BY_STATUS = {"run.json naming an unknown space", "tree copy edited", "tree copy deleted"}
"""Damage that status and report, which read only run.json and the store, rightly read past."""

DAMAGES: dict[str, Callable[[Path], None]] = {
    "store deleted": lambda d: (d / "trials.sqlite").unlink(),
    "store emptied": lambda d: (d / "trials.sqlite").write_bytes(b""),
    "store cut in half": lambda d: _half_store(d / "trials.sqlite"),
    "store replaced by garbage": lambda d: (d / "trials.sqlite").write_bytes(os.urandom(8192)),
    "store without its events table": lambda d: _drop_table(d / "trials.sqlite"),
    "run.json deleted": lambda d: (d / "run.json").unlink(),
    "run.json torn": lambda d: (d / "run.json").write_text((d / "run.json").read_text()[:50]),
    "run.json not an object": lambda d: (d / "run.json").write_text("[1, 2, 3]"),
    "run.json without its seed": lambda d: _edit_json(d / "run.json", lambda j: j.pop("seed")),
    "run.json with a text seed": lambda d: _edit_json(d / "run.json", lambda j: j.update(seed="x")),
    "run.json without its cell": lambda d: _edit_json(d / "run.json", lambda j: j.pop("cell")),
    "run.json with a bad cell": lambda d: _edit_json(d / "run.json", lambda j: j["cell"].update(tick_hz=-1)),
    "run.json from a newer schema": lambda d: _edit_json(
        d / "run.json", lambda j: j.update(schema_version=99)
    ),
    "run.json naming an unknown space": lambda d: _edit_json(
        d / "run.json", lambda j: j.update(space="nope")
    ),
    "tree copy edited": lambda d: (d / "tree.xml").write_text(
        (d / "tree.xml").read_text().replace('"3"', '"9"')
    ),
    "tree copy deleted": lambda d: (d / "tree.xml").unlink(),
    "directory is a file": lambda d: (shutil.rmtree(d), d.write_text("not a run")),
}


def damage_campaign(part: Part, root: Path) -> None:
    pristine = plan_run("airplane", trials=3, seed=1, optimizer="random", run_dir=root / "pristine")

    def stop_after_one_trial(ctx: object, tick: int) -> None:
        if ctx.trials_recorded >= 1:  # type: ignore[attr-defined]
            os.kill(os.getpid(), signal.SIGINT)  # paused after its first trial: a resume has work to do

    execute(pristine, on_tick=stop_after_one_trial)
    refused = 0
    for what, damage in DAMAGES.items():
        target = root / "damaged" / what.replace(" ", "_")
        shutil.copytree(pristine.path, target)
        damage(target)
        before = tree_digest(target) if target.is_dir() else target.read_bytes()
        for command in ("resume", "status", "report"):
            code, err = in_process([command, str(target)] + (["--quiet"] if command == "resume" else []))
            part.tried += 1
            if what in READ_BY_STATUS and command != "resume":
                if code != 0:
                    part.fail(f"{what}: {command} could not read the run: exit {code}: {err.strip()[-200:]}")
                continue
            if one_line(code, err):
                refused += 1
            else:
                part.fail(f"{what}: {command} exited {code}: {err.strip()[-200:]}")
        after = tree_digest(target) if target.is_dir() else target.read_bytes()
        if after != before:
            part.fail(f"{what}: the directory changed although every command refused it")
    # a torn tick log is not damage: the next session starts a fresh line and goes on
    torn = root / "damaged" / "torn_log"
    shutil.copytree(pristine.path, torn)
    with (torn / "ticks.jsonl").open("ab") as f:
        f.write(b'{"event": "status", "tick": 12')
    code, err = in_process(["resume", str(torn), "--quiet"])
    part.tried += 1
    if code != 0 or exactly_once(torn / "trials.sqlite", 3):
        part.fail(f"a torn tick log: resume exited {code}: {err.strip()[-200:]}")
    part.figures.update(damages=len(DAMAGES) + 1, refused_with_one_line=refused)


# -- 5. bad inputs --------------------------------------------------------------------------------


def bad_input_campaign(part: Part, root: Path) -> None:
    tree = root / "trees"
    tree.mkdir()
    deep = tree / "deep.xml"
    deep.write_text(
        '<root BTCPP_format="4"><BehaviorTree ID="T">'
        + "<Sequence>" * 10_000
        + "<AlwaysSuccess/>"
        + "</Sequence>" * 10_000
        + "</BehaviorTree></root>"
    )
    entity = tree / "entity.xml"
    entity.write_text(
        '<?xml version="1.0"?><!DOCTYPE root [<!ENTITY e SYSTEM "file:///etc/passwd">]>'
        + TASK_TREES["airplane"].read_text().split("?>", 1)[1].replace('name="airplane_run"', 'name="&e;"')
    )
    cells = root / "cells"
    cells.mkdir()
    (cells / "task_list.yaml").write_text("task: [gripper]\n" + SIM_CELL_YAML)
    (cells / "binary.yaml").write_bytes(os.urandom(300))
    (cells / "dup.yaml").write_text(SIM_CELL_YAML + "tick_hz: 20\n")
    (cells / "empty.yaml").write_text("")
    for name, extra in (  # one thing wrong in a cell file that is otherwise good
        ("inverted_workspace", ", workspace: {x: [700, -700]}"),
        ("nan_speed", ", speed_mm_s: .nan"),
        ("nan_in_workspace", ", workspace: {z: [-5, .nan]}"),
    ):
        (cells / f"{name}.yaml").write_text(GOOD_CELL_YAML.replace("FOLDER", extra))
    (cells / "alias_bomb.yaml").write_text(ALIAS_BOMB_YAML + GOOD_CELL_YAML.replace("FOLDER", ""))
    a_file = root / "notes.txt"
    a_file.write_text("notes")
    cases: list[list[str]] = [
        ["--seed", "-1"],
        ["--seed", "abc"],
        ["--trials", "abc"],
        ["--trials", "0"],
        ["--trials", "-5"],
        ["--max-failures", "0"],
        ["--max-failures", "-1"],
        ["--sim-speed", "nan"],
        ["--sim-speed", "-1"],
        ["--sim-speed", "inf"],
        ["--faults", "2.0"],
        ["--faults", ""],
        ["--faults", "nan"],
        ["--faults", "misfeed=0.1,nosuch=0.2"],
        ["--faults", "misfeed="],
        ["--optimizer", "nosuch"],
        ["--space", "gripper"],
        ["--space", "nosuch"],
        ["--object-size", "5"],
        ["--adapt-from", str(root / "nowhere")],
        ["--design-from", str(root / "nowhere")],
        ["--optimizer", "fixed"],
        ["--run-dir", str(a_file)],
        ["--cell", str(cells / "task_list.yaml")],
        ["--cell", str(cells / "binary.yaml")],
        ["--cell", str(cells / "dup.yaml")],
        ["--cell", str(cells / "empty.yaml")],
        ["--cell", str(root / "no_such_cell.yaml")],
        ["--cell", str(cells / "inverted_workspace.yaml")],
        ["--cell", str(cells / "nan_speed.yaml")],
        ["--cell", str(cells / "nan_in_workspace.yaml")],
        ["--cell", str(cells / "alias_bomb.yaml")],
    ]
    nothing_created = 0
    for number, options in enumerate(cases):
        run_dir = root / f"bad{number}"
        args = ["run", "airplane", "--trials", "1", "--quiet"]
        if "--run-dir" not in options:
            args += ["--run-dir", str(run_dir)]
        code, err = in_process(args + options)
        part.tried += 1
        if not one_line(code, err):
            part.fail(f"run {' '.join(options)}: exit {code}: {err.strip()[-200:]}")
        if run_dir.exists() or a_file.read_text() != "notes":
            part.fail(f"run {' '.join(options)}: left {run_dir.name} behind")
        else:
            nothing_created += 1
    for bad_tree in (deep, entity, tree / "missing.xml"):
        for args in (
            ["tree", "check", str(bad_tree)],
            ["run", str(bad_tree), "--run-dir", str(root / "never")],
        ):
            code, err = in_process(args)
            part.tried += 1
            if not one_line(code, err) or (root / "never").exists():
                part.fail(f"{' '.join(args[:2])} {bad_tree.name}: exit {code}: {err.strip()[-200:]}")
            else:
                nothing_created += 1
    for args in (["status", str(a_file)], ["log", str(root / "nowhere")], ["report", str(tree)]):
        code, err = in_process(args)
        part.tried += 1
        if not one_line(code, err):
            part.fail(f"{' '.join(args)}: exit {code}: {err.strip()[-200:]}")
        else:
            nothing_created += 1
    part.figures.update(inputs=part.tried, one_line_and_nothing_created=nothing_created)


# -- 7. signals at start-up ---------------------------------------------------------------------------


def startup_signal_campaign(part: Part, root: Path, rounds: int, rng: random.Random) -> None:
    """SIGINT or SIGTERM at a random moment of a run's first seconds (imports, checks, first ticks).

    Before the run has started: one line, exit 128 + the signal, nothing left behind. After it
    started: a paused run (exit 130) that ``paperbot resume`` completes, every trial exactly once.
    Never a traceback. A signal in the interpreter's own start-up, before any of paperbot's code
    has run, or in its shutdown, after the run ended, has Python's default effect (the process
    ends by the signal): counted apart; the first must leave nothing behind, the second a
    completed run with every trial exactly once. (The "run directory:" line that ``run`` prints
    once the run is planned is not counted as a second line.)
    """
    before = started = too_early = after_the_end = 0
    for number in range(rounds):
        signum = rng.choice([signal.SIGINT, signal.SIGTERM])
        delay = rng.uniform(0.0, 8.0)
        run_dir = root / f"r{number}" / "run"
        args = ["run", "airplane", "--trials", "2", "--optimizer", "random", "--seed", str(number)]
        proc = start([*args, "--run-dir", str(run_dir), "--quiet"], cwd=root)
        time.sleep(delay)  # the moment is the campaign's random draw, not a wait for an event
        proc.send_signal(signum)
        _out, err = proc.communicate(timeout=300)
        part.tried += 1
        what = f"{signal.Signals(signum).name} after {delay:.2f} s"
        if "Traceback" in err:
            part.fail(f"{what}: a traceback: {err.strip()[-200:]}")
            continue
        if proc.returncode in (0, -signum) and (run_dir / "run.json").exists():  # done before it came
            wrong = exactly_once(run_dir / "trials.sqlite", 2)
            if wrong:
                part.fail(f"{what}: exit {proc.returncode}: {wrong}")
            elif proc.returncode == -signum:
                after_the_end += 1
            continue
        if not (run_dir / "run.json").exists():
            lines = [line for line in err.strip().splitlines() if not line.startswith("run directory: ")]
            if proc.returncode == -signum and not err.strip() and not (root / f"r{number}").exists():
                too_early += 1  # no paperbot code had run yet: nothing could be said or made
            elif proc.returncode == 128 + signum and len(lines) == 1 and not (root / f"r{number}").exists():
                before += 1
            else:
                part.fail(
                    f"{what}: exit {proc.returncode}, left {sorted(p.name for p in root.glob(f'r{number}/*'))}: {err.strip()[-200:]}"
                )
            continue
        resumed = subprocess.run(
            CLI + ["resume", str(run_dir), "--quiet"], capture_output=True, text=True, timeout=300
        )
        wrong = exactly_once(run_dir / "trials.sqlite", 2)
        if proc.returncode != 130 or resumed.returncode != 0 or wrong:
            part.fail(
                f"{what}: exit {proc.returncode}, resume {resumed.returncode}: {wrong or resumed.stderr.strip()[-200:]}"
            )
        else:
            started += 1
    part.figures.update(
        before_the_run_one_line_nothing_left=before,
        started_then_paused_and_resumed=started,
        in_the_interpreters_start_up_nothing_left=too_early,
        in_the_interpreters_shutdown_run_completed=after_the_end,
    )


# -- 6. fuzzed tree and cell files ---------------------------------------------------------------------


JUNK_VALUES = [
    "",
    "-1",
    "0",
    "abc",
    "1e999",
    "nan",
    "99999999999999999999",
    "{undefined}",
    "3.5",
    "é",
    "<",
    "&",
]


def mutate_tree(text: str, rng: random.Random) -> str:
    lines = text.splitlines()
    kind = rng.randrange(9)
    if kind == 0:  # a byte flipped
        data = bytearray(text.encode())
        data[rng.randrange(len(data))] = rng.randrange(256)
        return data.decode("utf-8", errors="replace")
    if kind == 1:  # a line dropped
        del lines[rng.randrange(len(lines))]
    elif kind == 2:  # a line repeated
        i = rng.randrange(len(lines))
        lines.insert(i, lines[i])
    elif kind == 3:  # cut short
        return text[: rng.randrange(len(text))]
    elif kind == 4:  # an attribute value replaced
        candidates = [i for i, line in enumerate(lines) if '="' in line]
        i = rng.choice(candidates)
        head, _, rest = lines[i].partition('="')
        _, _, tail = rest.partition('"')
        lines[i] = f'{head}="{rng.choice(JUNK_VALUES)}"{tail}'
    elif kind == 5:  # a tag renamed
        candidates = [
            i for i, line in enumerate(lines) if line.strip().startswith("<") and "<!--" not in line
        ]
        i = rng.choice(candidates)
        tag = rng.choice(
            ["Sequence", "Fallback", "Fodl", "Timeout", "RetryUntilSuccessful", "Fold", "Repeat", "Parallel"]
        )
        stripped = lines[i].lstrip()
        closing = stripped.startswith("</")
        name_end = min(j for j in (stripped.find(" "), stripped.find(">"), stripped.find("/>")) if j > 0)
        lines[i] = (
            lines[i][: len(lines[i]) - len(stripped)] + ("</" if closing else "<") + tag + stripped[name_end:]
        )
    elif kind == 6:  # an attribute dropped
        candidates = [i for i, line in enumerate(lines) if '="' in line and "<root" not in line]
        i = rng.choice(candidates)
        head, _, rest = lines[i].partition(" ")
        name, _, rest = rest.partition('="')
        _, _, tail = rest.partition('"')
        lines[i] = head + tail
    elif kind == 7:  # an unknown attribute added
        candidates = [i for i, line in enumerate(lines) if line.strip().startswith("<") and "name=" in line]
        i = rng.choice(candidates)
        lines[i] = lines[i].replace(
            " name=", f' {rng.choice(["colour", "msec", "num_attempts", "x"])}="1" name=', 1
        )
    else:  # a node wrapped in many decorators
        candidates = [
            i for i, line in enumerate(lines) if line.strip().startswith("<") and line.strip().endswith("/>")
        ]
        i = rng.choice(candidates)
        depth = rng.choice((3, 150, 250))
        lines[i] = "<Inverter>" * depth + lines[i] + "</Inverter>" * depth
    return "\n".join(lines) + "\n"


def mutate_cell(text: str, rng: random.Random) -> str:
    lines = text.splitlines()
    kind = rng.randrange(7)
    if kind == 0:
        data = bytearray(text.encode())
        data[rng.randrange(len(data))] = rng.randrange(256)
        return data.decode("utf-8", errors="replace")
    if kind == 1:
        del lines[rng.randrange(len(lines))]
    elif kind == 2:
        i = rng.randrange(len(lines))
        lines.insert(i, lines[i])
    elif kind == 3:
        return text[: rng.randrange(len(text))]
    elif kind == 4:  # a value replaced by junk
        candidates = [i for i, line in enumerate(lines) if ": " in line and not line.lstrip().startswith("#")]
        i = rng.choice(candidates)
        key, _, _ = lines[i].partition(": ")
        junk = rng.choice(
            ["-1", "0", "null", "[]", "{}", "abc", "1e999", "[1, 2]", "999.0.0.1", "yes", "'127.0.0.1'"]
        )
        lines[i] = f"{key}: {junk}"
    elif kind == 5:  # an unknown key
        lines.insert(rng.randrange(1, len(lines)), "    colour: red")
    else:  # a tab in the indentation
        i = rng.randrange(len(lines))
        lines[i] = "\t" + lines[i].lstrip()
    return "\n".join(lines) + "\n"


def _run_one_trial(part: Part, tree: Path, run_dir: Path) -> str:
    """Run an accepted mutant for one trial: it may end any way the product names, never in a traceback."""
    command = ["run", str(tree), "--trials", "1", "--optimizer", "random", "--sim-speed", "1000"]
    command += ["--quiet", "--run-dir", str(run_dir)]
    try:
        result = subprocess.run(CLI + command, capture_output=True, text=True, timeout=60)
    except subprocess.TimeoutExpired:
        return "ran past 60 s (the edit loops)"
    shutil.rmtree(run_dir, ignore_errors=True)
    last = result.stderr.strip().splitlines()[-1] if result.stderr.strip() else ""
    if result.returncode == 1 and "Traceback" not in result.stderr and last.startswith("failed: "):
        return "ran, failed cleanly with the reason"  # e.g. a tree that measures before it builds
    if "Traceback" in result.stderr or result.returncode not in (0, 3):
        part.fail(f"tree {tree.name} ran and exited {result.returncode}: {result.stderr.strip()[-300:]}")
        return "ran and crashed"
    return "ran, completed" if result.returncode == 0 else "ran, aborted by the tree"


def fuzz_campaign(part: Part, root: Path, count: int, rng: random.Random, run_accepted: int = 0) -> None:
    folder = root / "fuzz"
    folder.mkdir()
    verdicts: Counter[str] = Counter()
    sources = [TASK_TREES["airplane"].read_text(), TASK_TREES["gripper"].read_text()]
    for number in range(count):
        tree = folder / f"tree{number}.xml"
        tree.write_text(mutate_tree(rng.choice(sources), rng))
        check_code, check_err = in_process(["tree", "check", str(tree)])
        run_dir = folder / f"tree_run{number}"
        plan_ok, plan_err = _plans(
            lambda t=tree, d=run_dir: plan_run(str(t), trials=1, optimizer="random", run_dir=d)
        )
        part.tried += 1
        verdicts["trees accepted" if check_code == 0 else "trees refused"] += 1
        _judge(part, f"tree {tree.name}", tree, (check_code, check_err), (plan_ok, plan_err), run_dir)
        if check_code == 0 and verdicts["accepted trees run"] < run_accepted:
            verdicts["accepted trees run"] += 1
            verdicts[_run_one_trial(part, tree, folder / f"ran{number}")] += 1
    cell_sources = [SIM_CELL_YAML, EXAMPLE_CELL.read_text()]
    for number in range(count):
        cell = folder / f"cell{number}.yaml"
        cell.write_text(mutate_cell(rng.choice(cell_sources), rng))
        check_code, check_err = in_process(["cell", "check", str(cell)])
        run_dir = folder / f"cell_run{number}"
        plan_ok, plan_err = _plans(
            lambda c=cell, d=run_dir: plan_run(
                "airplane", cell=str(c), trials=1, optimizer="random", run_dir=d
            )
        )
        part.tried += 1
        verdicts["cells accepted" if check_code == 0 else "cells refused"] += 1
        _judge(part, f"cell {cell.name}", cell, (check_code, check_err), (plan_ok, plan_err), run_dir)
    part.figures.update(dict(verdicts))


def _plans(plan: Callable[[], object]) -> tuple[bool | None, str]:
    """Whether ``run`` accepts the input (True), refuses it with a product error (False), or crashes (None)."""
    try:
        plan()
    except (ValueError, OSError) as exc:  # the product's errors are ValueErrors (TreeError, PlanError...)
        return False, f"{type(exc).__name__}: {exc}"
    except Exception as exc:  # noqa: BLE001 - a traceback
        return None, f"{type(exc).__name__}: {exc}"
    return True, ""


def _judge(
    part: Part,
    what: str,
    path: Path,
    check: tuple[int, str],
    plan: tuple[bool | None, str],
    run_dir: Path,
) -> None:
    (check_code, check_err), (plan_ok, plan_err) = check, plan
    if check_code not in (0, 2) or (check_code == 2 and not file_errors(check_code, check_err, path)):
        part.fail(f"{what}: check exited {check_code}: {check_err.strip()[-200:]}")
    if plan_ok is None:
        part.fail(f"{what}: run crashed: {plan_err[-200:]}")
    elif plan_ok != (check_code == 0):
        part.fail(
            f"{what}: check {'accepted' if check_code == 0 else 'refused'} it, run {'accepted' if plan_ok else 'refused'} it ({plan_err[-150:] or check_err.strip()[-150:]})"
        )
    if plan_ok is False and run_dir.exists():
        part.fail(f"{what}: run refused it but left {run_dir.name} behind")
    shutil.rmtree(run_dir, ignore_errors=True)


# -- the campaign ---------------------------------------------------------------------------------


def run_campaign(kill_runs: int, fuzz: int, seed: int, quick: bool, only: str | None = None) -> list[Part]:
    rng = random.Random(seed)
    parts = []
    with tempfile.TemporaryDirectory(prefix="paperbot-soundness-") as tmp:
        root = Path(tmp)
        for name, job in (
            ("kill -9 at random moments", lambda p, r: kill_campaign(p, r, kill_runs, rng)),
            (
                "concurrent resumes",
                lambda p, r: concurrent_campaign(p, r, rounds=1 if quick else 4, racers=4),
            ),
            (
                "a full disk",
                lambda p, r: full_disk_campaign(
                    p, r, [60_000] if quick else [20_000, 60_000, 120_000, 250_000, 500_000]
                ),
            ),
            ("damaged stores and run files", damage_campaign),
            ("bad inputs", bad_input_campaign),
            ("fuzzed tree and cell files", lambda p, r: fuzz_campaign(p, r, fuzz, rng, 2 if quick else 25)),
            ("signals at start-up", lambda p, r: startup_signal_campaign(p, r, 2 if quick else 20, rng)),
        ):
            if only is not None and only not in name:
                continue
            part = Part(name)
            folder = root / name.replace(" ", "_")
            folder.mkdir()
            started = time.monotonic()
            job(part, folder)
            part.figures["seconds"] = round(time.monotonic() - started, 1)
            parts.append(part)
            print(report_line(part), flush=True)
    return parts


def report_line(part: Part) -> str:
    if part.skipped:
        return f"{part.name:<30} skipped: {part.skipped}"
    figures = ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in part.figures.items())
    verdict = "held" if not part.problems else f"{len(part.problems)} DID NOT HOLD"
    return f"{part.name:<30} {part.tried:>5} tried  {verdict:<16} {figures}"


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--kill-runs", type=int, default=8, help="runs killed at random moments (default 8)")
    parser.add_argument(
        "--fuzz", type=int, default=300, help="fuzzed trees and as many cell files (default 300)"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--quick", action="store_true", help="each part small (as the test suite runs it)")
    parser.add_argument("--only", default=None, help="only the parts whose name holds this (e.g. 'disk')")
    args = parser.parse_args()
    kill_runs, fuzz = (1, 30) if args.quick else (args.kill_runs, args.fuzz)
    parts = run_campaign(kill_runs, fuzz, args.seed, args.quick, args.only)
    problems = [(p.name, problem) for p in parts for problem in p.problems]
    for name, problem in problems:
        print(f"  {name}: {problem}")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
