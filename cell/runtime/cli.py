"""The ``paperbot`` command line.

Every command exits non-zero with a one-line reason on error (bad tree, bad cell file, unknown
optimizer...). ``paperbot --help`` and ``paperbot COMMAND --help`` document each option.
"""

from __future__ import annotations

# first, before the slow imports: a stop signal while they load is one line (the command only)
from cell.runtime import startup_signals

# isort: split
import argparse
import json
import shutil
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from cell.runtime import cli_parser
from cell.runtime.rundir import (
    RUN_FILE,
    RunDirectory,
    RunDirError,
    RunStartingError,
    clear_starting,
    first_missing,
    mark_starting,
)
from cell.runtime.status import format_status, run_status, starting_status
from cell.runtime.terminal import output_may_go
from optimizer.stores.rules import StoreError, TrialStoreBase
from trees.errors import TreeError

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_ABORTED, EXIT_CELL, EXIT_PAUSED = 0, 1, 2, 3, 4, 130
EXIT_BY_STATE = {"completed": EXIT_OK, "paused": EXIT_PAUSED, "aborted": EXIT_ABORTED, "failed": EXIT_FAILED}


class CliError(Exception):
    """An error reported as one line (or one line per problem) and a non-zero exit."""


# -- run and resume -------------------------------------------------------------------------------


def _execute(run: RunDirectory, args: argparse.Namespace, heading: str | None = None) -> int:
    """Run a session of ``run`` with its progress shown; ``heading`` is said once the session has started."""
    from cell.runtime.groot2_publisher import Groot2Error
    from cell.runtime.progress import RunProgress
    from cell.runtime.session import CellOpenError, execute

    quiet, skill_lines = args.quiet, args.skill_lines
    config = run.read()
    progress = RunProgress(
        int(config["trials_planned"]), quiet, skill_lines=skill_lines, task=config["task"], heading=heading
    )
    try:
        outcome = execute(
            run,
            on_tick=progress,
            on_tree=lambda root: _started(progress, root),
            groot2_port=args.groot2_port,
            groot2_host=args.groot2_host,
        )
    except CellOpenError as exc:
        print(f"paperbot: {exc}; nothing moved: fix it, then 'paperbot resume {run.path}'", file=sys.stderr)
        return EXIT_CELL
    except Groot2Error as exc:
        print(f"paperbot: {exc}; nothing moved: 'paperbot resume {run.path}' starts it", file=sys.stderr)
        return EXIT_USAGE
    finally:
        progress.close()
    status = run_status(run)
    print(format_status(status))
    if outcome.state == "paused":
        print(f"paused ({outcome.reason}): continue with 'paperbot resume {run.path}'", file=sys.stderr)
    elif outcome.state != "completed":
        print(f"{outcome.state}: {outcome.reason}", file=sys.stderr)
    return EXIT_BY_STATE.get(outcome.state, EXIT_FAILED)


def _started(progress: Any, root: Any) -> None:
    """The tree is built and the first tick comes: the runner's stop signals take over from start-up's."""
    startup_signals.release()
    progress.watch(root)


def _early_run_dir(args: argparse.Namespace) -> Path | None:
    """The run directory, known before the slow checks: ``--run-dir``, or the default for a task named by name."""
    if args.run_dir is not None:
        return Path(args.run_dir)
    if "/" in args.tree or args.tree.endswith(".xml") or Path(args.tree).is_file():
        return None  # a tree file: its task (and so the default directory) is known once it is read
    return Path("runs") / f"{args.tree}-{time.strftime('%Y%m%d-%H%M%S')}"


def cmd_run(args: argparse.Namespace) -> int:
    """``paperbot run``.

    The run directory is made at once, with a ``starting`` marker (:func:`cell.runtime.rundir.mark_starting`),
    before the tree, the cell and the optimizer are checked, so that ``paperbot status`` and
    ``paperbot log`` on it answer "starting" from the first moment, not "not a run directory".
    """
    with output_may_go():  # a closed terminal changes neither the exit nor the run's state
        return _run(args)


def _require_groot2(args: argparse.Namespace) -> None:
    """``--groot2-port`` without pyzmq: one line, before anything is made or moves."""
    if args.groot2_port is not None:
        from cell.runtime.groot2_publisher import Groot2Error, require_pyzmq

        try:
            require_pyzmq()
        except Groot2Error as exc:
            raise CliError(str(exc)) from None


def _run(args: argparse.Namespace) -> int:
    _require_groot2(args)
    run_dir = _early_run_dir(args)
    marker, made, run = None, None, None
    if run_dir is not None:
        made = first_missing(run_dir)
        marker = mark_starting(run_dir, "run")
    try:
        try:
            run = _plan(args, run_dir)
        finally:
            if marker is not None:
                clear_starting(marker, None if (marker.parent / RUN_FILE).exists() else made)
        print(f"run directory: {run.path}", file=sys.stderr)
        return _execute(run, args)
    except startup_signals.StartUpInterrupted:
        # no tick ran, so no trial began: what this command made goes, as if it never started
        gone = made if made is not None else (run.path if run is not None else None)
        if gone is not None:
            shutil.rmtree(gone, ignore_errors=True)
        raise


def _plan(args: argparse.Namespace, run_dir: Path | None) -> RunDirectory:
    """:func:`cell.runtime.run_plan.plan_run` with the command's options."""
    from cell.runtime.run_plan import plan_run
    from optimizer.registry import parse_options

    return plan_run(
        args.tree,
        cell=args.cell,
        trials=args.trials,
        optimizer=args.optimizer,
        optimizer_options=parse_options(args.optimizer_option, "--optimizer-option"),
        seed=args.seed,
        space=args.space,
        faults=args.faults,
        run_dir=run_dir,
        max_consecutive_failures=args.max_failures,
        sim_speed=args.sim_speed,
        adapt_from=args.adapt_from,
        object_size_cm=args.object_size,
        design_from=args.design_from,
        confirm=args.confirm,
        study=args.study,
        cell_name=args.cell_name,
        images=args.images,
    )


def cmd_resume(args: argparse.Namespace) -> int:
    """``paperbot resume``."""
    _require_groot2(args)
    run = RunDirectory.open(args.run_dir)
    status = run_status(run)
    if status["state"] == "completed":  # resuming is idempotent, so a restart loop can always call it
        print(format_status(status))
        print(f"{run.path}: run already completed; nothing to resume", file=sys.stderr)
        return EXIT_OK
    with output_may_go():  # as for run
        return _execute(run, args, heading=resume_line(status))


def resume_line(status: dict[str, Any]) -> str:
    """``resuming run RUN at trial 5 (3 of 10 completed, 1 failed)``: said once before a resumed run's lines.

    The trial is the one in progress when the run stopped (it is taken up again), else the next;
    in a study the counts are the study's, and its next trial is whichever cell asks first.
    """
    done = f"{status['trials_completed']} of {status['trials_planned']} completed, {status['trials_failed']} failed"
    if status.get("study"):
        return f"resuming run {status['run_dir']} in study {status['study']['name']} ({done})"
    current = status.get("trial_in_progress")
    trial = current["trial"] if current else status["trials_completed"] + status["trials_failed"] + 1
    return f"resuming run {status['run_dir']} at trial {trial} ({done})"


# -- inspecting runs --------------------------------------------------------------------------------


def _starting(exc: RunStartingError) -> int:
    """A run being created (``starting``): say so and exit 0; one whose creator ended is an error."""
    if exc.alive is False:
        raise CliError(str(exc)) from None
    print(str(exc))
    return EXIT_OK


def cmd_status(args: argparse.Namespace) -> int:
    """``paperbot status``; a run still being created answers ``starting`` (exit 0)."""
    try:
        status = run_status(RunDirectory.open(args.run_dir))
    except RunStartingError as exc:
        if args.json and exc.alive is not False:
            print(json.dumps(starting_status(exc), sort_keys=True))
            return EXIT_OK
        return _starting(exc)
    print(json.dumps(status, sort_keys=True) if args.json else format_status(status))
    return EXIT_OK


def cmd_log(args: argparse.Namespace) -> int:
    """``paperbot log``: the tick log's lines, filtered; the whole tree at a tick; a Groot2 replay file.

    ``--failures`` shows the changes to FAILURE but the trial loop's normal end (its condition
    failing once every trial is done, and its ancestors up to the loop in that tick:
    :class:`cell.runtime.log_query.TrialLoopEnd`); ``--status FAILURE`` shows every one.
    """
    from cell.runtime.log_query import (
        LogFilter,
        TrialLoopEnd,
        format_record,
        parse_statuses,
        parse_time_bound,
    )
    from cell.runtime.rundir import lock_holder_alive
    from cell.runtime.ticklog_reader import follow_tick_log, read_tick_log

    try:
        run = _open_for_log(args)
    except RunStartingError as exc:
        return _starting(exc)
    except KeyboardInterrupt:  # Ctrl-C ends --follow, also while it waits for the run to be created
        return EXIT_OK
    if args.export is not None:
        return _export_btlog(run, Path(args.export))
    statuses = parse_statuses("FAILURE" if args.only_failures and args.status is None else args.status)
    if args.at_tick is not None or args.tree:
        return _show_tree_at(run, args, statuses)
    started = next((r.get("wall") for r in read_tick_log(run.tick_log_file) if "wall" in r), None)
    query = LogFilter(
        trial=args.trial,
        tick=args.tick,
        statuses=statuses,
        node=args.node,
        session=args.session,
        since=parse_time_bound(args.since, started),
        until=parse_time_bound(args.until, started),
    )
    if args.follow:
        records = follow_tick_log(run.tick_log_file, live=lambda: bool(lock_holder_alive(run.path)))
    else:
        records = read_tick_log(run.tick_log_file, trial=args.trial, tick=args.tick)
    loop_end = TrialLoopEnd() if args.only_failures else None
    shown = 0
    try:
        for record in records:
            if not query.shows(record) or (loop_end is not None and loop_end(record)):
                continue
            shown += 1
            print(json.dumps(record) if args.json else format_record(record), flush=args.follow)
    except KeyboardInterrupt:  # Ctrl-C ends --follow
        return EXIT_OK
    if shown == 0:
        print("no matching log lines", file=sys.stderr)
    return EXIT_OK


def _open_for_log(args: argparse.Namespace, poll_s: float = 0.2) -> RunDirectory:
    """The run to read; with ``--follow``, a run still being created is waited for, not refused."""
    while True:
        try:
            return RunDirectory.open(args.run_dir)
        except RunStartingError as exc:
            if not args.follow or exc.alive is False:
                raise
        time.sleep(poll_s)  # a user's --follow, waiting for the run to be created


def _export_btlog(run: RunDirectory, out: Path) -> int:
    """``--export FILE.btlog``: the run's tree and every status change, as BT.CPP's FileLogger2 file."""
    from cell.runtime.btlog_export import BtlogExportError, export_btlog

    try:
        exported = export_btlog(run, out)
    except BtlogExportError as exc:
        raise CliError(str(exc)) from None
    print(exported.summary())
    return EXIT_OK


def _show_tree_at(run: RunDirectory, args: argparse.Namespace, statuses: frozenset[str] | None) -> int:
    """``--at-tick N``, ``--tick N --tree`` or ``--trial N --tree``: the whole tree at that moment."""
    from cell.runtime.log_query import when
    from cell.runtime.tree_at_tick import TickNotInLog, render_tree, tree_at

    tick = args.at_tick if args.at_tick is not None else args.tick
    if tick is None and args.trial is None:
        raise CliError("--tree needs --tick N or --trial N (or use --at-tick N)")
    try:
        snapshot = tree_at(
            run.tree_copy, run.tick_log_file, tick=tick, trial=None if tick is not None else args.trial
        )
    except TickNotInLog as exc:
        raise CliError(str(exc)) from None
    if args.json:
        nodes = [
            {k: getattr(n, k) for k in ("path", "name", "kind", "status", "feedback", "changed_at")}
            for n in snapshot.nodes()
        ]
        print(
            json.dumps(
                {"tick": snapshot.tick, "session": snapshot.session, "trial": snapshot.trial, "nodes": nodes}
            )
        )
        return EXIT_OK
    trial = f"trial {snapshot.trial}" if snapshot.trial is not None else "between trials"
    print(f"tick {snapshot.tick}  session {snapshot.session}  {trial}  {when(snapshot.when).strip()}")
    print(render_tree(snapshot, status=set(statuses) if statuses else None, color=sys.stdout.isatty()))
    return EXIT_OK


def cmd_stop(args: argparse.Namespace) -> int:
    """``paperbot stop RUN_DIR [--after-trial]``: ask the process running the run to stop (:mod:`cell.runtime.stop_request`)."""
    from cell.runtime.stop_request import request_stop

    print(request_stop(args.run_dir, after_trial=args.after_trial))
    print(f"continue later with 'paperbot resume {args.run_dir}'", file=sys.stderr)
    return EXIT_OK


def cmd_serve(args: argparse.Namespace) -> int:
    """``paperbot serve``: the web dashboard (:mod:`cell.runtime.web`), until Ctrl-C."""
    try:
        from cell.runtime.web.serve import serve
    except ModuleNotFoundError as exc:
        if exc.name not in ("starlette", "uvicorn", "multipart", "python_multipart"):
            raise
        raise CliError(f"serve needs the web extra: pip install 'paperbot[web]' ({exc})") from None
    serve([Path(p) for p in args.runs_dir], host=args.host, port=args.port)
    return EXIT_OK


def cmd_report(args: argparse.Namespace) -> int:
    """``paperbot report``: the status and every trial, one line each; with --out, the plots and report.md.

    Without ``--out`` nothing is written (the run directory is only read; it may be read-only, or
    in use), and a line on stderr says how to get the plots; ``--text`` prints the lines only,
    without that hint and without writing, even with ``--out``.
    """
    from cell.runtime.run_store import open_run_store, study_entry

    run = RunDirectory.open(args.run_dir)
    status = run_status(run)
    print(format_status(status))
    print()
    if run.store_file.exists() or study_entry(run.read()):
        _print_trials(open_run_store(run, readonly=True), status.get("reward_unit"))
    if args.out is None or args.text_only:  # a report only reads the run: it may be read-only, or in use
        if not args.text_only:
            print(
                f"plots and report.md: paperbot report {run.path} --out DIR (e.g. {run.path / 'report'})",
                file=sys.stderr,
            )
        return EXIT_OK
    from cell.runtime.report import write_report

    out = Path(args.out)
    try:
        report = write_report(run, out)
    except OSError as exc:
        raise CliError(f"{out}: the report cannot be written: {exc.strerror or exc}") from None
    print()
    for line in report.lines():
        print(line)
    return EXIT_OK


def _print_trials(store: TrialStoreBase, unit: str | None = None) -> None:
    """One line per trial: state, attempts, reward, design, reason (and the cell that ran it, in a study).

    ``unit`` is the rewards' (the task's, :mod:`cell.tasks`), shown in the column's heading.
    """
    try:
        trials = store.trials()
        width = max((max(len(t.cell), 4) for t in trials if t.cell), default=0)
        cell_head = f"{'cell':<{width}}  " if width else ""
        heading = f"reward ({unit})" if unit else "reward"
        print(f"{'trial':>5}  {cell_head}{'state':<10} {'tries':>5} {heading:>10}  design / reason")
        for t in trials:
            design = ", ".join(f"{k}={v:.1f}" for k, v in t.design.items())
            reward = f"{t.reward:10.3f}" if t.reward is not None else f"{'-':>10}"
            cell = f"{t.cell or '':<{width}}  " if width else ""
            print(
                f"{t.trial:>5}  {cell}{t.state:<10} {t.attempts:>5} {reward}  {design}"
                + (f"  [{t.reason}]" if t.reason else "")
            )
    finally:
        store.close()


# -- trees and cells ----------------------------------------------------------------------------------


def cmd_tree_check(args: argparse.Namespace) -> int:
    """``paperbot tree check``."""
    from cell.runtime.run_plan import validate_tree_file
    from trees.registry import resolve_tree_file

    path = resolve_tree_file(args.tree)
    validate_tree_file(path)
    print(f"{path}: ok")
    return EXIT_OK


def cmd_tree_show(args: argparse.Namespace) -> int:
    """``paperbot tree show``: the tree as a unicode tree of names, kinds and ports; ``--png`` through Graphviz."""
    from cell.runtime.run_plan import validate_tree_file
    from trees.outline import render_outline, tree_outline, write_png
    from trees.registry import resolve_tree_file

    path = resolve_tree_file(args.tree)
    validate_tree_file(path)
    outline = tree_outline(path)
    print(render_outline(outline))
    if args.png:
        try:
            write_png(outline, Path(args.png))
        except (FileNotFoundError, RuntimeError) as exc:
            raise CliError(f"--png: {exc}") from None
        print(f"wrote {args.png}", file=sys.stderr)
    return EXIT_OK


def cmd_tree_model(args: argparse.Namespace) -> int:
    """``paperbot tree model [TREE]``: the ``<TreeNodesModel>`` block to put under ``<root>``.

    With TREE, the block declares the custom nodes (the cell's skills and the installed plug-ins')
    that the tree uses; without, every one. It is what the tree check asks for when a node is
    not declared, written as BT.CPP and Groot2 write it (:func:`trees.nodes_model.model_xml`).
    """
    from trees.builtins import BUILTIN_NODES
    from trees.nodes_model import model_xml
    from trees.registry import resolve_tree_file, skill_nodes
    from trees.xml_source import read_tree_document

    registry = skill_nodes()
    if args.tree is not None:
        document = read_tree_document(str(resolve_tree_file(args.tree)))
        used = {element.tag for tree in document.root.iter("BehaviorTree") for element in tree.iter()}
        registry = {tag: node for tag, node in registry.items() if tag in used}
    print(model_xml(registry, frozenset(BUILTIN_NODES)), end="")
    return EXIT_OK


def cmd_cell_check(args: argparse.Namespace) -> int:
    """``paperbot cell check [--connect]``: validate the file; with --connect, ask each device."""
    from cell.tasks import load_cell_config

    if args.cell != "sim" and not Path(args.cell).is_file():
        raise CliError(
            f"{args.cell}: no such cell file ('paperbot cell check sim' checks the simulated cell; "
            "cell/examples/ holds real cells' files to start from)"
        )
    config = load_cell_config(args.cell)
    rows = config.device_types()
    devices = ", ".join(
        f"{role}={row.name}" + ("" if row.origin == "paperbot" else f" ({row.origin.split(',')[0]})")
        for role, row in rows.items()
    )
    print(f"{args.cell}: ok ({config.name}: {devices}; tick {config.tick_hz:g} Hz)")
    if not args.connect:
        return EXIT_OK
    from cell.devices.lifecycle import DeviceOpenError
    from cell.factory import build_cell

    cell = build_cell(config, seed=0)
    failures = 0
    for (role, entry), device in zip(config.devices, cell.devices, strict=True):
        if not callable(getattr(device, "open", None)):
            row = rows[role]
            what = (
                "simulated" if row.simulated else "a fixture" if row.kind == "holder_rack" else "no hardware"
            )
            print(f"  {role:<10} {entry.type}: {what}, nothing to connect")
            continue
        try:
            device.open()
        except DeviceOpenError as exc:
            failures += 1
            print(f"  {role:<10} {exc.address}: NOT OPENED: {exc.answer}")
            continue
        try:
            info = device.describe()
        finally:
            device.close()
        print(f"  {role:<10} {getattr(device, 'address', entry.type)}: {_describe(info)}")
    if failures:
        print(f"paperbot: {args.cell}: {failures} device(s) could not be opened", file=sys.stderr)
        return EXIT_CELL
    return EXIT_OK


def _describe(info: dict[str, Any]) -> str:
    """One line of what a device said of itself."""
    parts = [f"firmware {info['version']}" if info.get("version") else ""]
    if info.get("serial_number"):
        parts.append(f"SN {info['serial_number']}")
    if info.get("state") is not None:
        parts.append(f"state {info['state']}")
    parts.append(info["error"] if info.get("error") else "no error")
    if info.get("warn_code"):
        parts.append(f"warning {info['warn_code']}")
    return "connected, " + ", ".join(p for p in parts if p)


def cmd_emulate_xarm(args: argparse.Namespace) -> int:
    """``paperbot emulate xarm``: serve an xArm controller's protocol on loopback until stopped."""
    from cell.emulators.xarm import serve

    serve(
        args.host,
        faults=args.faults,
        time_scale=args.time_scale,
        gripper_object_mm=args.gripper_object_mm,
        cup_object=args.cup_object,
    )
    return EXIT_OK


def cmd_emulate_grbl(args: argparse.Namespace) -> int:
    """``paperbot emulate grbl``: an emulated GRBL cutter on a pseudo-terminal until stopped."""
    from cell.emulators.grbl import serve

    serve(faults=args.faults)
    return EXIT_OK


def cmd_emulate_hx711(args: argparse.Namespace) -> int:
    """``paperbot emulate hx711``: an emulated load-cell board on a pseudo-terminal until stopped."""
    from cell.emulators.hx711 import serve

    serve(faults=args.faults)
    return EXIT_OK


def cmd_bench(args: argparse.Namespace) -> int:
    """``paperbot bench``: the defaults of --spaces, --trials and --optimizers depend on --suite."""
    from cell.runtime.bench import bench, get_suite
    from cell.runtime.progress import BenchProgress
    from optimizer import available_strategies

    suite = get_suite(args.suite)
    default_optimizers = suite.default_optimizers or [n for n in available_strategies() if n != "fixed"]
    chosen = args.optimizers or ",".join(default_optimizers)
    optimizers = [o.strip() for o in chosen.split(",") if o.strip()]
    spaces = [s.strip() for s in (args.spaces or ",".join(suite.default_spaces)).split(",") if s.strip()]
    trials = suite.default_trials if args.trials is None else args.trials
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    command = "paperbot bench " + " ".join(sys.argv[2:]) if sys.argv[1:2] == ["bench"] else "paperbot bench"

    progress = BenchProgress(len(optimizers) * len(spaces) * len(seeds), args.quiet)
    try:
        rows = bench(
            optimizers,
            spaces,
            seeds,
            trials,
            args.workers,
            Path(args.out),
            command,
            progress,
            suite=args.suite,
            ray_address=args.ray,
            confirm=args.confirm,
        )
    finally:
        progress.close()
    print(suite.format_table(rows, command))
    print(f"curves, figures and table in {args.out}/", file=sys.stderr)
    return EXIT_OK


# -- entry point ------------------------------------------------------------------------------------

COMMANDS = {
    name: globals()[name]
    for name in (
        "cmd_run",
        "cmd_resume",
        "cmd_status",
        "cmd_log",
        "cmd_report",
        "cmd_stop",
        "cmd_serve",
        "cmd_bench",
        "cmd_tree_check",
        "cmd_tree_show",
        "cmd_tree_model",
        "cmd_cell_check",
        "cmd_emulate_xarm",
        "cmd_emulate_grbl",
        "cmd_emulate_hx711",
    )
}
"""Every command's handler by name, for :func:`cell.runtime.cli_parser.build_parser`."""


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every command (:mod:`cell.runtime.cli_parser`)."""
    return cli_parser.build_parser(COMMANDS)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``paperbot`` console script."""
    args = build_parser().parse_args(argv)
    if args.func in (cmd_run, cmd_resume):  # a signal before the run starts: one line, nothing left
        startup_signals.raise_until_the_run_starts()
    else:
        startup_signals.release()
    try:
        return int(args.func(args))
    except (  # a bad cell file (CellConfigError) or design (DesignError) is a ValueError too
        CliError,
        TreeError,
        RunDirError,
        StoreError,
        FileNotFoundError,
        ValueError,
    ) as exc:
        print(f"paperbot: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except startup_signals.StartUpInterrupted as exc:
        print(f"paperbot: {exc}", file=sys.stderr)
        return 128 + exc.signum
    except KeyboardInterrupt:
        print("paperbot: interrupted", file=sys.stderr)
        return EXIT_PAUSED
    except BrokenPipeError:  # output piped into head, less...: not an error
        sys.stderr.close()
        return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
