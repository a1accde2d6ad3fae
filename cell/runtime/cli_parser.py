"""The ``paperbot`` command line's parser: every command, its options and their help texts.

The handlers live in :mod:`cell.runtime.cli` (what each command does); this module is what a
user reads in ``paperbot COMMAND --help``, kept apart so that each of the two reads as one thing.
"""

from __future__ import annotations

import argparse
import re
from collections.abc import Callable, Mapping

Command = Callable[[argparse.Namespace], int]
"""A command's handler: the parsed arguments in, the exit code out."""


def _skill_lines_option(parser: argparse.ArgumentParser) -> None:
    """``--skill-lines``/``--no-skill-lines`` of ``run`` and ``resume`` (default: chosen by the cell's clock)."""
    parser.add_argument(
        "--skill-lines",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="a line on stderr as each skill starts and ends ('trial 3: fold_left_wing done in 7.6 s'); "
        "default: on for a cell on the wall clock (real devices) when stderr is not a terminal, "
        "off on the simulated cell and under the live display",
    )


def _groot2_port(text: str) -> int:
    """A port Groot2 can have, and the one after it: 1..65534."""
    try:
        port = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a port number") from None
    if not 1 <= port <= 65534:
        raise argparse.ArgumentTypeError(
            f"{port}: must be 1..65534 (the publisher binds it and the port after it)"
        )
    return port


def _groot2_options(parser: argparse.ArgumentParser) -> None:
    """``--groot2-port``/``--groot2-host`` of ``run`` and ``resume``: Groot2 watches the run live."""
    parser.add_argument(
        "--groot2-port",
        type=_groot2_port,
        default=None,
        metavar="PORT",
        help="serve the tree and its live node statuses to Groot2's monitor, as a BT.CPP program's "
        "Groot2Publisher does: requests on PORT, publisher on PORT+1 (BT.CPP's default is 1667); "
        "read-only, off the tick (pip install 'paperbot[groot2]')",
    )
    parser.add_argument(
        "--groot2-host",
        default="127.0.0.1",
        metavar="ADDRESS",
        help="with --groot2-port: the address to bind (default 127.0.0.1, this machine only); another "
        "address, or 0.0.0.0, exposes the tree and its statuses to that network, without a password",
    )


_BAD_NUMBER = re.compile(r"argument (\S+): invalid (int|float) value: (.*)")


class _Parser(argparse.ArgumentParser):
    """argparse's parser, but a number it cannot read is one line: ``paperbot: --trials: 'abc' is not a whole number``.

    The exit code stays argparse's 2; every other usage error keeps argparse's usage block.
    Subcommands' parsers are of the same class (argparse makes them with the parent's).
    """

    def error(self, message: str):  # type: ignore[override]
        bad = _BAD_NUMBER.fullmatch(message)
        if bad:
            option, kind, value = bad.groups()
            what = "a whole number" if kind == "int" else "a number"
            self.exit(2, f"paperbot: {option.split('/')[-1]}: {value} is not {what}\n")
        super().error(message)


def build_parser(commands: Mapping[str, Command]) -> argparse.ArgumentParser:
    """The argument parser of every command; ``commands`` maps each handler's name (``cmd_run``...) to it."""
    parser = _Parser(prog="paperbot", description="Design paper tools by trial and error on a robot cell.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    run = sub.add_parser(
        "run",
        help="start a run of a task tree",
        description="Start a run: validate everything, then tick the tree until the planned trials are complete.",
    )
    run.add_argument("tree", help="task name (airplane, gripper) or path of a BT.CPP v4 tree file")
    run.add_argument("--cell", default="sim", help="'sim' (default) or a cell YAML file")
    run.add_argument("--trials", type=int, default=100, help="trials to complete (default 100)")
    run.add_argument(
        "--optimizer",
        default="paperbot",
        help="strategy: paperbot (default, the paper's method), ensemble, random, grid, snes, gp, gp_noisy, "
        "portfolio; fixed re-measures one design",
    )
    run.add_argument(
        "--optimizer-option",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="an option of the strategy, repeatable (e.g. --optimizer-option explore_when_stalled=thompson "
        "--optimizer-option patience=20); VALUE is read as JSON (10, 0.5, null, true, {...}) or else as "
        "text; an unknown KEY is refused with the strategy's list of options",
    )
    run.add_argument(
        "--object-size",
        type=float,
        default=None,
        help="gripper task: the object's size on the load cells, cm (default 5)",
    )
    run.add_argument(
        "--confirm",
        type=int,
        default=None,
        metavar="K",
        help="spend the last K trials re-measuring the best candidates; the run answers with the best "
        "mean of repeated measurements (answer.json, status, report)",
    )
    run.add_argument(
        "--design-from", default=None, help="with --optimizer fixed: re-measure the best design of this run"
    )
    run.add_argument(
        "--adapt-from",
        default=None,
        help="start the paperbot surrogate from the weights a previous run saved",
    )
    run.add_argument(
        "--seed", type=int, default=0, help="seed of the optimizer and the simulated cell (default 0)"
    )
    run.add_argument(
        "--space", default=None, help="design space: airplane5 (default) or airplane3 (symmetric); gripper4"
    )
    run.add_argument("--faults", default=None, help="simulated fault rates: RATE for all, or KIND=RATE,...")
    run.add_argument("--run-dir", default=None, help="run directory (default runs/TASK-DATE-TIME)")
    run.add_argument(
        "--study",
        default=None,
        metavar="URL",
        help="keep the trials in a study on PostgreSQL that several cells share "
        "(postgresql://user@host:port/dbname; --trials is then the study's total)",
    )
    run.add_argument(
        "--cell-name",
        default=None,
        metavar="NAME",
        help="with --study: this cell's name in the study (default: the run directory's name)",
    )
    run.add_argument(
        "--max-failures", type=int, default=5, help="failed trials in a row that abort the run (default 5)"
    )
    run.add_argument(
        "--images",
        choices=("all", "masks", "failed"),
        default="all",
        help="camera images each trial keeps in RUN_DIR/trials: all (frames and masks, about 150 kB a "
        "trial), masks (change masks only, a few kB), failed (frames only for trials that did not "
        "complete); kept by a resume (default all)",
    )
    run.add_argument(
        "--sim-speed",
        type=float,
        default=None,
        help="simulated cell: at most this many times real time (default: flat out)",
    )
    run.add_argument("--quiet", action="store_true", help="no progress output")
    _skill_lines_option(run)
    _groot2_options(run)
    run.set_defaults(func=commands["cmd_run"])

    resume = sub.add_parser(
        "resume",
        help="continue a stopped run",
        description="Continue a paused, aborted or killed run from its trial store.",
    )
    resume.add_argument("run_dir")
    resume.add_argument("--quiet", action="store_true")
    _skill_lines_option(resume)
    _groot2_options(resume)
    resume.set_defaults(func=commands["cmd_resume"])

    status = sub.add_parser(
        "status", help="state of a run", description="State, counts and best trial of a run."
    )
    status.add_argument("run_dir")
    status.add_argument(
        "--json",
        action="store_true",
        help="one JSON object, an interface other tools rely on (docs/architecture/interfaces.md, 'Status JSON')",
    )
    status.set_defaults(func=commands["cmd_status"])

    log = sub.add_parser(
        "log", help="the tick log of a run", description="Behaviour status changes, filtered."
    )
    log.add_argument("run_dir")
    log.add_argument(
        "--trial", type=int, default=None, help="only this trial (with --tree: the tree when it ended)"
    )
    log.add_argument(
        "--node",
        default=None,
        help="only nodes whose name or path matches the glob NODE (or whose path contains it)",
    )
    log.add_argument("--tick", type=int, default=None, help="only this tick (with --tree: the tree at it)")
    log.add_argument(
        "--status",
        default=None,
        help="only changes to these statuses: RUNNING, SUCCESS, FAILURE, INVALID (comma list)",
    )
    log.add_argument(
        "--failures",
        dest="only_failures",
        action="store_true",
        help="only changes to FAILURE, leaving out the trial loop's normal end: once every trial is done "
        "its condition (trials_remaining) fails, and so do its parents up to the loop (one_trial, "
        "trial_loop) in that tick; --status FAILURE shows those too",
    )
    log.add_argument(
        "--session", type=int, default=None, help="only this session (0 the first run, 1 the first resume...)"
    )
    log.add_argument(
        "--since",
        default=None,
        help="from this time: simulated seconds, HH:MM[:SS] or a date and time (2026-12-17T02:30)",
    )
    log.add_argument("--until", default=None, help="up to this time (as --since)")
    log.add_argument(
        "--at-tick",
        type=int,
        default=None,
        metavar="N",
        help="the whole tree at tick N: each node's status and feedback",
    )
    log.add_argument("--tree", action="store_true", help="show the tree at --tick N or when --trial N ended")
    log.add_argument("--follow", action="store_true", help="keep printing new lines while the run is running")
    log.add_argument(
        "--export", default=None, metavar="FILE", help="write the run as a Groot2 replay file (FILE.btlog)"
    )
    log.add_argument("--json", action="store_true", help="raw JSON lines (with --tree: the tree as JSON)")
    log.set_defaults(func=commands["cmd_log"])

    stop = sub.add_parser(
        "stop",
        help="stop a running run, as Ctrl-C does, or after the trial in progress",
        description="Stop the process running RUN_DIR (found through the run's lock): it finishes the "
        "running skill, parks the arms and pauses, as on SIGINT; with --after-trial, it first finishes "
        "and records the trial in progress. Continue with paperbot resume RUN_DIR.",
    )
    stop.add_argument("run_dir")
    stop.add_argument(
        "--after-trial",
        action="store_true",
        help="stop once the trial in progress is recorded (completed or failed), then park and pause",
    )
    stop.set_defaults(func=commands["cmd_stop"])

    serve = sub.add_parser(
        "serve",
        help="a live web dashboard of run directories (pip install 'paperbot[web]')",
        description="Serve a web dashboard of the runs in RUNS_DIR (run directories, or folders of them; "
        "default runs/): their state, progress, rewards, tree and tick log, live, read-only, with a "
        "stop and a stop-after-this-trial button per run. Bound to 127.0.0.1 by default; any other "
        "--host needs the token it prints at its first start (kept in RUNS_DIR/.paperbot-serve-token): "
        "without it, other machines see the pages but cannot press the buttons.",
    )
    serve.add_argument("runs_dir", nargs="*", default=["runs"], help="run directories or folders of them")
    serve.add_argument("--host", default="127.0.0.1", help="the address to bind (default 127.0.0.1)")
    serve.add_argument("--port", type=int, default=8765, help="the port (default 8765)")
    serve.set_defaults(func=commands["cmd_serve"])

    report = sub.add_parser(
        "report",
        help="a run's trials, plots and Markdown summary",
        description="Status and one line per trial; with --out DIR, also PNG plots (reward, landings or "
        "force traces, failures, time per trial, the best design) and report.md in DIR, drawn headless.",
    )
    report.add_argument("run_dir")
    report.add_argument(
        "--out",
        default=None,
        metavar="DIR",
        help="also write the plots and report.md into DIR (e.g. RUN_DIR/report); without it nothing "
        "is written: the run directory is only read",
    )
    report.add_argument(
        "--text",
        dest="text_only",
        action="store_true",
        help="print only the status and the trial lines: no plots or report.md even with --out, and "
        "no hint on stderr of how to get them",
    )
    report.set_defaults(func=commands["cmd_report"])

    bench = sub.add_parser(
        "bench",
        help="compare strategies on the simulated physics or on test functions",
        description="Strategies x seeds x design spaces. --suite cell (default): the simulated throw "
        "and pull test, writes curves.json, fig5.png, fig6.png and table.md. --suite functions: "
        "21 of BoTorch's test functions in seven families (some noisy, one constrained) on boxes "
        "shifted by -20% of their range, reward -f(x); writes curves.json, regret.png and table.md "
        "with the regret f(answer) - f* at 30, 60 and the last evaluation, normalised by random "
        "search's, and wins/ties/losses against gp, e.g. paperbot bench --suite functions "
        "--optimizers random,gp --seeds 10. runs.jsonl in --out makes an interrupted bench resume.",
    )
    bench.add_argument(
        "--suite",
        choices=("cell", "functions"),
        default="cell",
        help="cell: simulated physics spaces (default); functions: synthetic test functions with known optimum",
    )
    bench.add_argument(
        "--optimizers",
        default=None,
        help="comma-separated strategies (default: cell suite, every optimizer but fixed; "
        "functions suite, paperbot,ensemble,gp,snes,random); a strategy with options is "
        "NAME:KEY=VALUE:KEY=VALUE (VALUE JSON or else text, without ',' or ':'), e.g. "
        "portfolio:explore_when_stalled=thompson, and is a strategy of its own in the tables",
    )
    bench.add_argument(
        "--spaces",
        default=None,
        help="comma-separated design spaces of the suite (default: cell, airplane5,airplane3; "
        "functions, all 21 of optimizer/benchmark_functions.py)",
    )
    bench.add_argument("--seeds", type=int, default=10, help="seeds per strategy and space (default 10)")
    bench.add_argument("--first-seed", type=int, default=0, help="first seed (default 0)")
    bench.add_argument(
        "--trials",
        type=int,
        default=None,
        help="trials per run (default 100: the functions suite reports 30, 60 and 100)",
    )
    bench.add_argument(
        "--confirm",
        type=int,
        default=0,
        metavar="K",
        help="every run spends its last K trials re-measuring its best candidates and answers with the "
        "best mean, as paperbot run --confirm K; its rows are the strategy 'NAME --confirm K' (default 0: none)",
    )
    bench.add_argument(
        "--ray",
        nargs="?",
        const="local",
        default=None,
        metavar="ADDRESS",
        help="run each (strategy, space, seed) as a Ray task: on a local Ray with --workers CPUs, or on "
        "the cluster at ADDRESS (e.g. auto, ray://head:10001; every node needs paperbot installed)",
    )
    bench.add_argument(
        "--workers", type=int, default=2, help="parallel processes (default 2; 1 runs in this process)"
    )
    bench.add_argument("--out", default="bench", help="output folder (default bench/)")
    bench.add_argument("--quiet", action="store_true", help="no per-run lines")
    bench.set_defaults(func=commands["cmd_bench"])

    tree = sub.add_parser("tree", help="check or show a tree file").add_subparsers(
        dest="tree_command", required=True
    )
    check = tree.add_parser("check", help="validate a tree file (file:line errors)")
    check.add_argument("tree")
    check.set_defaults(func=commands["cmd_tree_check"])
    show = tree.add_parser("show", help="print a tree")
    show.add_argument("tree")
    show.add_argument("--png", default=None, help="also draw it to this PNG (needs Graphviz's dot)")
    show.set_defaults(func=commands["cmd_tree_show"])
    model = tree.add_parser(
        "model",
        help="print the <TreeNodesModel> block a tree file needs (for BT.CPP and Groot2)",
        description="Print the <TreeNodesModel> block declaring the custom nodes (the cell's skills and "
        "the installed plug-ins'), as BT.CPP and Groot2 write it: put it under <root> in place of the "
        "old block after adding a skill to a tree or changing one.",
    )
    model.add_argument(
        "tree",
        nargs="?",
        default=None,
        help="only the nodes this tree uses (task name or path; default: every one)",
    )
    model.set_defaults(func=commands["cmd_tree_model"])

    cell = sub.add_parser("cell", help="check a cell file").add_subparsers(dest="cell_command", required=True)
    cell_check = cell.add_parser("check", help="validate a cell YAML file (and connect to its devices)")
    cell_check.add_argument("cell", help="a cell YAML file, or 'sim' for the simulated airplane cell")
    cell_check.add_argument(
        "--connect",
        action="store_true",
        help="also connect to each real device and report what it answers (version, state, errors)",
    )
    cell_check.set_defaults(func=commands["cmd_cell_check"])

    emulate = sub.add_parser(
        "emulate", help="device emulators for dry runs of a real cell file"
    ).add_subparsers(dest="emulated", required=True)
    xarm = emulate.add_parser(
        "xarm",
        help="an xArm controller on loopback (ports 502 and 30002) that the xArm SDK drives; runs until Ctrl-C",
    )
    xarm.add_argument("--host", required=True, help="the loopback address to serve on, e.g. 127.0.0.21")
    xarm.add_argument(
        "--faults",
        default=None,
        help="faults to inject: KIND@N (at the N-th motion) or KIND=P (probability per motion), "
        "comma-separated; kinds collision, stall, drop, estop",
    )
    xarm.add_argument(
        "--time-scale", type=float, default=1.0, help="motions run this many times faster than the real arm"
    )
    xarm.add_argument(
        "--gripper-object-mm",
        type=float,
        default=0.0,
        metavar="MM",
        help="an object MM thick between the xArm Gripper's fingers (default 0: nothing): closing stalls "
        "the fingers on it, so the driver feels a close onto an object that thick held; e.g. 8 for the "
        "airplane's throwing holder on the folder arm",
    )
    xarm.add_argument(
        "--cup-object",
        action="store_true",
        help="an object under the vacuum cup, so that suction senses vacuum (default: the cup sucks on air, "
        "and a suction pick finds nothing); e.g. for the presser arm, which picks sheets and holders",
    )
    xarm.set_defaults(func=commands["cmd_emulate_xarm"])
    grbl = emulate.add_parser(
        "grbl",
        help="a GRBL 1.1h cutter on a pseudo-terminal whose path it prints; runs until Ctrl-C",
        description="A GRBL 1.1h drag-knife cutter, answering as the stock firmware does, on a pseudo-terminal: "
        "put the path it prints in the cell file's cutter port. It boots when the host first writes, as an "
        "Arduino GRBL that opening the port resets does; $I reports its own build info (GRBLEMU and the pty's "
        "number).",
    )
    grbl.add_argument(
        "--faults",
        default=None,
        metavar="SPEC",
        help="faults to inject, comma-separated; lines count from 1, the non-empty ones received: "
        "error:CODE@N (line N answered error:CODE), alarm:CODE@N (ALARM:CODE on line N: 1 hard limit, "
        "2 soft limit, 4 or 5 probe), slow:S@N (line N's ok S seconds late, the machine running), "
        "silent@N (nothing more from line N on), unplug@N (the cable pulled as line N arrives), "
        "error:CODE=P, alarm:CODE=P, slow:S=P (probability per line), locked (boots in alarm lock); "
        "e.g. --faults error:33@12,locked",
    )
    grbl.set_defaults(func=commands["cmd_emulate_grbl"])
    hx711 = emulate.add_parser(
        "hx711",
        help="an HX711 load-cell board on a pseudo-terminal whose path it prints; runs until Ctrl-C",
        description="The pull-test fixture's board: two HX711 load cells printed as millis,left,right at 80 Hz "
        "on a pseudo-terminal (put the path it prints in the cell file's load_cells port). Its cells rest at "
        "0 N: the example cell file's calibration (42800 and 43150 counts/N), zero offsets, 20 counts of noise.",
    )
    hx711.add_argument(
        "--faults",
        default=None,
        metavar="SPEC",
        help="faults to inject, comma-separated; samples count from 1 at the board's start: garbage@N "
        "(line noise spoils sample N), silence:S@N (the board hangs S seconds from sample N; silence@N for "
        "good), reboot@N (it resets before sample N), unplug@N (the cable pulled before sample N), garbage=P, "
        "silence:S=P, reboot=P (probability per sample), split (each line in two writes), rate:HZ (samples "
        "at HZ, e.g. rate:10 for a board whose RATE pin is low); e.g. --faults garbage@200,silence:1@400",
    )
    hx711.set_defaults(func=commands["cmd_emulate_hx711"])
    return parser
