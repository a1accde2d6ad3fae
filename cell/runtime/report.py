"""``paperbot report``: a run's plots (PNG) and summary (Markdown), read from its directory, headless.

Use :func:`write_report` on a :class:`~cell.runtime.rundir.RunDirectory`; it writes into the
output folder::

    report.md          status, the figures with captions, a table of every trial
    reward.png         reward against trial, best so far (the paper's Fig. 5/6 for one run)
    landings.png       airplane: landing blobs and points on the runway from above (Fig. 7)
    force_traces.png   gripper: load-cell traces of the best and of a typical trial
    failures.png       failed trials by reason, faults met by kind
    trial_time.png     time per trial
    best_design.png    the best design: the sheet's creases, or the gripper's cut pattern

A figure needs data: one that has none (no trial yet, no saved traces) is not drawn, and the
Markdown says why in a sentence; a missing or unreadable file is such a sentence too, never a
traceback. The run is only read (the store read-only, no lock), so a report can be made of a
run while it runs, and of one that stopped in any state. The figures are drawn by
:mod:`cell.runtime.report_plots` on matplotlib's Agg canvas, so no display is needed; what is
read from the run directory is read by :mod:`cell.runtime.report_data`.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cell.runtime import report_plots as plots
from cell.runtime.report_data import (
    TIMEOUT_KIND,
    RunData,
    landing_outlines,
    read_run,
    read_traces,
    reason_group,
    runway_layout,
    tick_log_faults,
    trial_folder,
    trial_points,
)
from cell.runtime.rundir import RunDirectory
from cell.runtime.status import format_status
from cell.sheet.cut_pattern import cut_paths
from cell.signals.grip_force import grip_force
from cell.tasks import TASKS, format_reward
from optimizer.spaces import get_space
from optimizer.spaces.airplane import airplane_fold_parameters
from optimizer.stores.sqlite import IN_PROGRESS
from skills.pull_testing import TRACES_FILE

MARKDOWN_FILE = "report.md"
PLOT_FILES = {
    "reward": "reward.png",
    "landings": "landings.png",
    "force_traces": "force_traces.png",
    "failures": "failures.png",
    "trial_time": "trial_time.png",
    "best_design": "best_design.png",
}
"""Every figure a report can hold, by name, and its file in the output folder."""


@dataclass(frozen=True)
class Report:
    """What :func:`write_report` wrote: the Markdown, the figures by name, their captions, what was left out."""

    markdown: Path
    images: dict[str, Path]  # name (a key of PLOT_FILES) -> PNG, in the order report.md shows them
    captions: dict[str, str]  # name -> one-line caption
    notes: tuple[str, ...] = ()  # sentences on what could not be drawn or read, and why

    @property
    def files(self) -> tuple[Path, ...]:
        """Every file written: the Markdown first, then the figures."""
        return (self.markdown, *self.images.values())

    def lines(self) -> list[str]:
        """One line per file written, for the CLI to print."""
        return [f"{self.markdown}  summary ({counted(len(self.images), 'figure')})"] + [
            f"{path}  {self.captions[name]}" for name, path in self.images.items()
        ]


@dataclass
class _Section:
    """One part of report.md: a heading, its figure if one was drawn, and sentences."""

    heading: str
    image: str | None = None  # a key of PLOT_FILES
    caption: str = ""
    notes: list[str] = field(default_factory=list)


# -- sections ------------------------------------------------------------------------------------------


def counted(n: int, noun: str) -> str:
    """``1 failed trial``, ``2 failed trials``: a count and its noun, singular for one."""
    return f"{n} {noun}{'' if n == 1 else 's'}"


def _reward_of(task: str) -> tuple[str, str]:
    """What ``task``'s reward measures, and its unit (:class:`cell.tasks.Task`); "reward" if unknown."""
    record = TASKS.get(task)
    return (record.reward_name, record.reward_unit) if record is not None else ("reward", "")


def _reward_section(data: RunData, points: list[plots.TrialPoint], out: Path) -> _Section:
    name, unit = _reward_of(data.task)
    section = _Section("Reward per trial")
    if not data.trials:
        section.notes.append("No trial has been proposed yet, so there is no reward to plot.")
        return section
    title = f"{data.task}: {name} per trial ({data.config.get('optimizer')}, seed {data.config.get('seed')})"
    plots.plot_rewards(points, f"{name} ({unit})", title, out / PLOT_FILES["reward"])
    section.image = "reward"
    section.caption = (
        f"Each completed trial's {name} in {unit} (points) and the best so far (step line); "
        "failed trials are red crosses on the axis."
    )
    if not data.completed:
        section.notes.append("No trial has completed yet: the plot shows only the trials that failed or run.")
    return section


def _landings_section(data: RunData, out: Path) -> _Section:
    section = _Section("Landing positions")
    landed = [
        t
        for t in data.trials
        if t.measurement and {"x_m", "y_m"} <= set(t.measurement) and t.state != "failed"
    ]
    if not landed:
        section.notes.append("No landing has been measured yet, so there is nothing to draw on the runway.")
        return section
    layout = runway_layout(data.config)
    points = [(t.trial, float(t.measurement["x_m"]), float(t.measurement["y_m"])) for t in landed]
    outlines: list[tuple[int, np.ndarray]] = []
    matched: list[float] = []
    without: list[str] = []
    for t, x, y in points:
        polygons, nearest, why = landing_outlines(trial_folder(data, t), layout, (x, y))
        outlines.extend((t, p) for p in polygons)
        if nearest is not None:
            matched.append(nearest)
        if not polygons:
            without.append(f"{t} ({why or 'the masks show no blob'})")
    best = data.best
    title = f"landing positions from above ({counted(len(points), 'landing')})"
    plots.plot_landings(
        layout, points, outlines, best.trial if best else None, title, out / PLOT_FILES["landings"]
    )
    section.image = "landings"
    section.caption = (
        "The runway from above (curtains at +-0.75 m, floor markers black), each landing coloured by "
        "trial: the blob outline from the cameras' change masks and the landing point the store holds."
    )
    drawn = len(points) - len(without)
    if drawn:
        agree = (
            f"; the plane-sized blobs' centroids lie within {1000 * max(matched):.1f} mm of the stored landing points"
            if matched
            else ""
        )
        section.notes.append(
            f"Blob outlines for {drawn} of {len(points)} landings: each saved change mask mapped to the floor through "
            "a homography fitted on the floor markers visible in the saved frame of the same camera (the "
            f"landing pipeline's own calibration, refitted on that frame rather than on the background){agree}."
        )
    if without:
        section.notes.append("Landing point only (no blob drawn) for trial(s) " + "; ".join(without) + ".")
    return section


def _force_section(data: RunData, out: Path) -> _Section:
    section = _Section("Force traces")
    done = data.completed
    if not done:
        section.notes.append("No trial has completed yet, so there are no pull tests to show.")
        return section
    best = data.best
    assert best is not None
    by_reward = sorted(done, key=lambda t: (float(t.reward or 0.0), t.trial))
    typical = by_reward[(len(by_reward) - 1) // 2]
    chosen = [("best", best)] + (
        [("typical (median reward)", typical)] if typical.trial != best.trial else []
    )
    traces: list[plots.Traces] = []
    for label, record in chosen:
        path = trial_folder(data, record.trial) / TRACES_FILE
        if not path.is_file():
            section.notes.append(f"Trial {record.trial} ({label}): no {TRACES_FILE} saved with it.")
            continue
        read = read_traces(path)
        if isinstance(read, str):
            section.notes.append(f"Trial {record.trial} ({label}): {read}.")
            continue
        t_s, left, right = read
        again = grip_force(left, right).force_n
        if not np.isclose(again, float(record.reward or 0.0), rtol=1e-9, atol=1e-12):
            section.notes.append(
                f"Trial {record.trial}: its saved traces give {again:.4f} N, the store holds {record.reward:.4f} N."
            )
        traces.append(plots.Traces(label, record.trial, float(record.reward or 0.0), t_s, left, right))
    if not traces:
        section.notes.insert(0, "No force traces to plot (runs made before the traces were saved have none).")
        return section
    plots.plot_force_traces(traces, "pull tests: load-cell traces", out / PLOT_FILES["force_traces"])
    section.image = "force_traces"
    shown = " and ".join(f"the {t.label} trial ({t.trial})" for t in traces)
    section.caption = (
        f"Load cells during the pull of {shown}: left and right as recorded, and the filtered grip "
        "signal (mean of both sides, median 5, mean 10) whose peak is the reward."
    )
    if typical.trial == best.trial:
        section.notes.append("One completed trial: it is both the best and the typical one.")
    return section


def _failures_section(data: RunData, out: Path) -> _Section:
    section = _Section("Failures and faults")
    failed = [t for t in data.trials if t.state == "failed"]
    reasons = Counter(reason_group(t.reason) for t in failed)
    store_faults = Counter(
        str((e["detail"] or {}).get("kind", "?")) for e in data.events if e["state"] == "fault"
    )
    log_faults = tick_log_faults(data.run.tick_log_file)
    if not data.run.tick_log_file.is_file():
        section.notes.append("No tick log (ticks.jsonl): faults are counted from the store only.")
    if not (reasons or store_faults or log_faults):
        section.notes.append(
            f"No trial failed and no fault was recorded ({counted(len(data.trials), 'trial')})."
        )
        return section
    plots.plot_failures(
        reasons,
        store_faults,
        log_faults,
        f"{counted(len(failed), 'failed trial')}, {counted(sum(store_faults.values()), 'fault')}",
        out / PLOT_FILES["failures"],
    )
    section.image = "failures"
    section.caption = (
        "Left: failed trials by their reason's last fault (trial store). Right: every fault the run met "
        "by kind, from the store's fault events and from the tick log's FAILURE lines."
    )
    section.notes.append(
        "A trial fails only once its retries and recovery are exhausted, so the faults outnumber the failed "
        "trials; a fault the run recovered from cost time, not a trial. The store records each fault once "
        f"as it happens; the tick log shows the skill that failed with it, and also Timeout nodes that ran "
        f"out ('{TIMEOUT_KIND}'), which the store does not record as faults."
    )
    differ = sorted(
        k
        for k in set(store_faults) | set(log_faults)
        if k != TIMEOUT_KIND and store_faults[k] != log_faults[k]
    )
    if differ:
        section.notes.append(
            "The two records differ for "
            + ", ".join(f"{k} (store {store_faults[k]}, tick log {log_faults[k]})" for k in differ)
            + ": a tick log cut short, or a fault recorded outside a skill."
        )
    injected = Counter()
    for session in data.config.get("sessions", []):
        injected.update({k: int(v) for k, v in (session.get("faults_injected") or {}).items()})
    if sum(injected.values()):
        section.notes.append(
            "The simulator injected: " + ", ".join(f"{k} {v}" for k, v in sorted(injected.items()) if v) + "."
        )
    return section


def _time_section(data: RunData, points: list[plots.TrialPoint], simulated: bool, out: Path) -> _Section:
    section = _Section("Time per trial")
    if not any(p.duration_s is not None for p in points):
        section.notes.append("No trial has been recorded yet, so there is no time to show.")
        return section
    unit = "simulated" if simulated else "wall"
    plots.plot_trial_times(points, unit, f"time per trial ({unit} clock)", out / PLOT_FILES["trial_time"])
    section.image = "trial_time"
    section.caption = (
        f"Each trial's time from its proposal to its outcome ({unit} seconds, from the store's events), "
        "coloured by how it ended."
    )
    if simulated:
        section.notes.append(
            "Simulated seconds: the simulated cell's clock, which steps with its devices' modelled timing."
        )
    elif len(data.config.get("sessions", [])) > 1:
        section.notes.append("Wall-clock spans include any time the run stood stopped before a resume.")
    return section


def _design_section(data: RunData, out: Path) -> _Section:
    section = _Section("Best design")
    best = data.best
    if best is None:
        section.notes.append("No trial has completed yet, so there is no best design.")
        return section
    title = (
        f"best design: trial {best.trial}, {_reward_of(data.task)[0]} {format_reward(data.task, best.reward)}"
    )
    path = out / PLOT_FILES["best_design"]
    try:
        if data.task == "airplane":
            space_name = str(data.config["space"])
            folds = airplane_fold_parameters(space_name, get_space(space_name).from_mapping(best.design))
            plots.plot_airplane_design(
                folds, f"released at {folds['release_deg']:.1f} deg of the swing", title, path
            )
            section.caption = (
                f"The best plane (trial {best.trial}) on its 216 x 279 mm sheet: both creases, the flaps they fold "
                "over (shaded), where those land (dashed) and the holder the arm throws it by."
            )
        elif data.task == "gripper":
            pattern = cut_paths(best.design)
            values = ", ".join(f"{k} {v:.1f}" for k, v in pattern.design)
            plots.plot_gripper_design(pattern, values, title, path)
            section.caption = (
                f"The best gripper (trial {best.trial}): its four cuts on the {pattern.side_mm:.1f} mm sheet, "
                "and the corners the arms grasp and pull apart."
            )
        else:
            section.notes.append(f"No drawing for the designs of task {data.task!r}.")
            return section
    except (ValueError, KeyError) as exc:
        section.notes.append(f"The best design (trial {best.trial}) cannot be drawn: {exc}.")
        return section
    section.image = "best_design"
    return section


# -- the document ----------------------------------------------------------------------------------------


def _cell(text: Any) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def _trial_table(data: RunData) -> list[str]:
    if data.problem is not None:
        return ["The trials cannot be listed: the trial store cannot be read (see the status above)."]
    if not data.trials:
        return ["No trials yet."]
    rows = [
        f"| trial | state | attempts | reward ({_reward_of(data.task)[1] or '-'}) | design | reason |",
        "|---:|---|---:|---:|---|---|",
    ]
    for t in data.trials:
        reward = f"{t.reward:.6g}" if t.reward is not None else "-"
        design = ", ".join(f"{k}={v:.1f}" for k, v in t.design.items())
        reason = t.reason or (f"in progress ({t.state})" if t.state in IN_PROGRESS else "")
        rows.append(
            f"| {t.trial} | {t.state} | {t.attempts} | {reward} | {_cell(design)} | {_cell(reason)} |"
        )
    return rows


def _status_lines(data: RunData) -> list[str]:
    cell = data.config.get("cell", {})
    lines = [
        f"Cell **{cell.get('name', '?')}** (from `{data.config.get('cell_spec', '?')}`), task "
        f"**{data.task}** ({data.config.get('space')}), strategy **{data.config.get('optimizer')}**, "
        f"seed {data.config.get('seed')}.",
        "",
    ]
    if data.status is None:
        return [*lines, f"The run's status and trials cannot be read, so nothing is drawn: {data.problem}."]
    return [*lines, "What `paperbot status` says:", "", "```text", format_status(data.status), "```"]


def write_report(run: RunDirectory, out_dir: Path) -> Report:
    """Write ``out_dir/report.md`` and the run's figures (PNG) into ``out_dir``; returns what was written.

    ``out_dir`` is created if need be. A figure of an earlier report in ``out_dir`` that this
    report does not draw is removed, so the folder never shows a stale plot beside a new summary.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    data = read_run(run)
    simulated = bool(data.status and data.status.get("clock") == "simulated") and all(
        e["sim_time"] is not None for e in data.events if e["trial"] is not None
    )
    points = trial_points(data, simulated)
    sections: list[_Section] = []
    if data.problem is None:  # else the status says why there is nothing to draw
        sections.append(_reward_section(data, points, out_dir))
        if data.task == "airplane":
            sections.append(_landings_section(data, out_dir))
        elif data.task == "gripper":
            sections.append(_force_section(data, out_dir))
        sections += [
            _failures_section(data, out_dir),
            _time_section(data, points, simulated, out_dir),
            _design_section(data, out_dir),
        ]
    drawn = {s.image for s in sections if s.image}
    for name, file in PLOT_FILES.items():
        if name not in drawn:
            (out_dir / file).unlink(missing_ok=True)

    lines = [
        f"# PaperBot run report: {run.path.name}",
        "",
        f"Run directory: `{run.path}`",
        "",
        "## Status",
        "",
    ]
    lines += _status_lines(data)
    for section in sections:
        lines += ["", f"## {section.heading}"]
        if section.image:
            lines += ["", f"![{section.heading}]({PLOT_FILES[section.image]})", "", f"*{section.caption}*"]
        for note in section.notes:
            lines += ["", note]
    lines += ["", "## Trials", ""] + _trial_table(data)
    markdown = out_dir / MARKDOWN_FILE
    markdown.write_text("\n".join(lines).rstrip() + "\n")
    images = {s.image: out_dir / PLOT_FILES[s.image] for s in sections if s.image}
    captions = {s.image: s.caption for s in sections if s.image}
    notes = tuple(n for s in sections for n in s.notes)
    return Report(markdown=markdown, images=images, captions=captions, notes=notes)
