"""A fingerprint of what the tree loader and the runner do, to show a refactor changed nothing.

Run it on the code before a change with ``--save``, and on the code after with ``--compare``::

    python tests/benchmarks/behaviour_unchanged.py --save /tmp/fingerprint_before.json
    ... refactor ...
    python tests/benchmarks/behaviour_unchanged.py --compare /tmp/fingerprint_before.json

Without either it prints the fingerprint (JSON) to stdout. ``--compare`` prints each part that
differs and exits 1 if any does.

The fingerprint has two parts:

``runs``
    Short runs of the simulated cell through the public session API (``plan_run`` then
    ``execute``): the airplane tree for 4 trials and the gripper tree for 3, the random strategy,
    a fixed seed and every fault at 15% (``faults="0.15"``) so that retries and recoveries
    happen. For each run: every trial of its store as (trial, state, attempts, design, reward,
    reason), and the sequence of (node, from, to) of the ``"event": "status"`` lines of its
    ``ticks.jsonl``. Tick numbers, wall and simulated times and feedback messages (a Timeout's
    says how long it waited) are left out: the tree ticks on while the simulated clock waits for
    the camera pipeline, so they vary from machine to machine and from run to run. So does one
    more part, left out too (:func:`status_changes`): whether ProposeDesign waits a tick for the
    optimizer's worker thread, and so in which tick the nodes enclosing it are logged as
    starting to run.

``tree_checks``
    What :func:`trees.loader.check_tree` and :func:`trees.loader.load_tree` say about each
    shipped tree and about a few thousand mutants of it, made by editing its text in place (so
    that line numbers stay meaningful): every attribute deleted or given a bad value, a bad
    blackboard reference or a key; every leaf renamed with a typo, deleted or duplicated. For
    each mutant: the ``file:line: message`` of every problem ``check_tree`` lists (the file
    shown by its name alone), and the first line of what ``load_tree`` raises or, when it
    builds, the dotted names of the built tree.

The runs take about a minute; ``--no-runs`` skips them (the tree checks take seconds).

``--timing`` prints instead how long ``load_tree`` and ``check_tree`` take on each shipped tree
(the median of 20 calls each, after one warm-up call), to show that a change made neither slower.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import re
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import py_trees

from cell.runtime.session import execute, plan_run
from optimizer.stores.sqlite import TrialStore
from trees.errors import TreeError
from trees.loader import check_tree, load_tree
from trees.registry import TASK_TREES, skill_nodes

RUNS = (("airplane", 4), ("gripper", 3))
SEED = 5
FAULTS = "0.15"

_ATTRIBUTE = re.compile(r' ([A-Za-z_][\w:.-]*)="([^"]*)"')
_LEAF = re.compile(r"<([A-Za-z_]\w*)((?: [^<>]*?)?)/>")
_BAD_VALUES = ("", "zz", "-1", "{bad", "{key}")
_WAITS_FOR_THE_OPTIMIZER = {"ProposeDesign"}


def run_fingerprint(task: str, trials: int, work: Path) -> dict[str, Any]:
    """The trials and status changes of one run of ``task`` on the simulated cell."""
    py_trees.blackboard.Blackboard.clear()  # runs in one process share py_trees' blackboard
    run = plan_run(
        task, trials=trials, optimizer="random", seed=SEED, faults=FAULTS, run_dir=work / f"{task}-run"
    )
    outcome = execute(run)
    store = TrialStore(run.store_file, readonly=True)
    try:
        trial_rows = [[t.trial, t.state, t.attempts, t.design, t.reward, t.reason] for t in store.trials()]
    finally:
        store.close()
    with run.tick_log_file.open() as log:
        records = [record for record in map(json.loads, log) if record.get("event") == "status"]
    return {"state": outcome.state, "trials": trial_rows, "statuses": status_changes(records)}


def status_changes(records: list[dict[str, Any]]) -> list[list[str]]:
    """(node, from, to) of each status line, less the part that depends on the optimizer thread's speed.

    ProposeDesign returns RUNNING while the optimizer's worker thread has not answered yet, and
    whether it has by the first tick that asks is a race with wall time. So a ProposeDesign's
    passage through RUNNING is collapsed into one change (``INVALID -> RUNNING -> SUCCESS``
    becomes ``INVALID -> SUCCESS``), and the ``INVALID -> RUNNING`` lines of the nodes enclosing
    a ProposeDesign (logged in the tick it first waits, or else later) are left out.
    """
    waiting = {record["node"] for record in records if record["behaviour"] in _WAITS_FOR_THE_OPTIMIZER}
    enclosing = {node.rsplit(".", depth)[0] for node in waiting for depth in range(1, node.count(".") + 1)}
    changes = []
    entered_running: dict[str, str] = {}  # a waiting node in RUNNING -> the status it came from
    for record in records:
        node, before, after = record["node"], record["from"], record["to"]
        if node in enclosing and (before, after) == ("INVALID", "RUNNING"):
            continue
        if node in waiting and after == "RUNNING":
            entered_running[node] = before
            continue
        if node in entered_running and before == "RUNNING":
            before = entered_running.pop(node)
        changes.append([node, before, after])
    return changes


def _mutants(text: str) -> list[tuple[str, str]]:
    """``(label, text)`` of each in-place edit of a tree file's text (line numbers unchanged)."""
    found = []
    for match in _ATTRIBUTE.finditer(text):
        start, end = match.span()
        found.append((f"{match.start()}:drop {match.group(1)}", text[:start] + text[end:]))
        for value in _BAD_VALUES:
            edited = f' {match.group(1)}="{value}"'
            found.append((f"{match.start()}:{match.group(1)}={value}", text[:start] + edited + text[end:]))
    for match in _LEAF.finditer(text):
        start, end = match.span()
        tag = match.group(1)
        typo = tag[:-2] + tag[-1] + tag[-2] if len(tag) > 2 else tag + "x"
        found.append((f"{start}:rename {tag}", text[:start] + f"<{typo}{match.group(2)}/>" + text[end:]))
        found.append((f"{start}:delete {tag}", text[:start] + text[end:]))
        found.append((f"{start}:duplicate {tag}", text[:end] + " " + match.group(0) + text[end:]))
    return found


def _shown(error: Exception, path: Path) -> str:
    """An exception's first line, the file shown by its name; other than a TreeError, with its type."""
    text = str(error).replace(str(path), path.name).splitlines()[0] if str(error) else ""
    return text if isinstance(error, TreeError) else f"{type(error).__name__}: {text}"


def _outcome(path: Path, registry: dict[str, type]) -> dict[str, Any]:
    """What check_tree lists and what load_tree does for one file (paths shown by file name).

    An exception other than a TreeError (a bug of the loader) is recorded too, by type and text.
    """
    try:
        problems: Any = [str(p).replace(str(path), path.name) for p in check_tree(path, registry)]
    except Exception as error:
        problems = _shown(error, path)
    py_trees.blackboard.Blackboard.clear()
    try:
        root = load_tree(path, registry)
        loaded: Any = [node.name for node in root.iterate()]
    except Exception as error:
        loaded = _shown(error, path)
    return {"check": problems, "load": loaded}


def tree_checks_fingerprint(work: Path) -> dict[str, Any]:
    """check_tree and load_tree on each shipped tree and its mutants; a digest per tree, and its outcomes."""
    registry = skill_nodes()
    result: dict[str, Any] = {}
    for task, source in sorted(TASK_TREES.items()):
        text = source.read_text()
        path = work / source.name
        outcomes = {}
        for label, mutant in [("original", text), *_mutants(text)]:
            path.write_text(mutant)
            outcomes[label] = _outcome(path, registry)
        digest = hashlib.sha256(json.dumps(outcomes, sort_keys=True).encode()).hexdigest()
        result[task] = {"mutants": len(outcomes), "sha256": digest, "outcomes": outcomes}
    return result


def fingerprint(with_runs: bool) -> dict[str, Any]:
    """The whole fingerprint (runs left out with ``with_runs=False``)."""
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        result: dict[str, Any] = {"tree_checks": tree_checks_fingerprint(work)}
        if with_runs:
            result["runs"] = {task: run_fingerprint(task, trials, work) for task, trials in RUNS}
    return result


def timings(repeats: int = 20) -> dict[str, dict[str, float]]:
    """Median milliseconds of load_tree and check_tree on each shipped tree (one warm-up call first)."""
    registry = skill_nodes()
    result = {}
    for task, path in sorted(TASK_TREES.items()):
        medians = {}
        for name, call in (("load_tree", load_tree), ("check_tree", check_tree)):
            call(path, registry)
            seconds = []
            for _ in range(repeats):
                py_trees.blackboard.Blackboard.clear()
                started = time.perf_counter()
                call(path, registry)
                seconds.append(time.perf_counter() - started)
            medians[name] = round(statistics.median(seconds) * 1000, 2)
        result[task] = medians
    return result


def differences(before: Any, after: Any, where: str = "") -> list[str]:
    """Where two fingerprints differ: each differing leaf (of lists of unequal length, the first)."""
    if isinstance(before, dict) and isinstance(after, dict):
        found = []
        for key in sorted(set(before) | set(after)):
            if key not in before or key not in after:
                found.append(f"{where}/{key}: only {'after' if key in after else 'before'}")
            else:
                found.extend(differences(before[key], after[key], f"{where}/{key}"))
        return found
    if isinstance(before, list) and isinstance(after, list) and len(before) == len(after):
        found = []
        for index, (old, new) in enumerate(zip(before, after, strict=True)):
            found.extend(differences(old, new, f"{where}[{index}]"))
        return found
    if isinstance(before, list) and isinstance(after, list):
        first = next(
            (i for i, (old, new) in enumerate(zip(before, after, strict=False)) if old != new),
            min(len(before), len(after)),
        )
        return [
            f"{where}: {len(before)} items before, {len(after)} after; first difference at [{first}]: "
            f"before {before[first : first + 1]!r}, after {after[first : first + 1]!r}"
        ]
    return [] if before == after else [f"{where}: before {before!r}, after {after!r}"]


def main(argv: list[str] | None = None) -> int:
    """Print, save or compare the fingerprint."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    action = parser.add_mutually_exclusive_group()
    action.add_argument("--save", type=Path, help="write the fingerprint to this JSON file")
    action.add_argument("--compare", type=Path, help="compare with a fingerprint saved by --save")
    action.add_argument("--timing", action="store_true", help="time load_tree and check_tree instead")
    parser.add_argument("--no-runs", action="store_true", help="only the tree checks (seconds, not a minute)")
    args = parser.parse_args(argv)
    if args.timing:
        for task, medians in timings().items():
            print(task, ", ".join(f"{name} {ms:.2f} ms" for name, ms in medians.items()), "(median of 20)")
        return 0
    current = fingerprint(with_runs=not args.no_runs)
    if args.save:
        args.save.write_text(json.dumps(current, indent=1, sort_keys=True) + "\n")
        summary = {task: part["sha256"] for task, part in current["tree_checks"].items()}
        print(f"saved {args.save}: tree checks {summary}")
        return 0
    if args.compare:
        saved = json.loads(args.compare.read_text())
        if args.no_runs:
            saved.pop("runs", None)
        found = differences(saved, json.loads(json.dumps(current)))
        for line in found[:50]:
            print(line)
        if len(found) > 50:
            print(f"... and {len(found) - 50} more")
        parts = sorted({line.split("/")[1].split(":")[0].split("[")[0] for line in found})
        print(f"DIFFERENT: {', '.join(parts)}" if found else f"identical: {', '.join(sorted(current))}")
        return 1 if found else 0
    print(json.dumps(current, indent=1, sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
