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
:mod:`cell.runtime.report_plots` on matplotlib's Agg canvas, so no display is needed.
"""

from __future__ import annotations

import json
import re
import sqlite3
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from cell.devices.cut_pattern import cut_paths
from cell.devices.force import grip_force
from cell.runtime import report_plots as plots
from cell.runtime.rundir import RunDirectory, RunDirError
from cell.runtime.status import format_status, run_status
from cell.vision.landing import PLANE_AREA_M2, CameraMiss, build_view_model, find_blobs
from cell.vision.runway import RunwayLayout, standard_layout
from optimizer.airplane_spaces import airplane_fold_parameters
from optimizer.spaces import get_space
from optimizer.store import IN_PROGRESS, TrialRecord, TrialStore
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

REWARD = {"airplane": ("landing distance", "m"), "gripper": ("grip force", "N")}
"""What the reward is on each task, and its unit."""

FAULT_FEEDBACK = re.compile(r"^([a-z][a-z0-9_]*): [^:]+: ")
"""A skill's FAILURE feedback that names its fault: ``kind: device: message`` (``Skill.fail_with``)."""
LAST_FAULT = re.compile(r"last fault ([a-z][a-z0-9_]*):")
"""The fault kind in a failed trial's reason (``RecordFailedTrial``)."""
TIMEOUT_KIND = "timed out (Timeout node)"
"""A Timeout decorator that failed its child: the tick log shows it, the store records no fault for it."""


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
        return [f"{self.markdown}  summary ({len(self.images)} figures)"] + [
            f"{path}  {self.captions[name]}" for name, path in self.images.items()
        ]


@dataclass
class _Section:
    """One part of report.md: a heading, its figure if one was drawn, and sentences."""

    heading: str
    image: str | None = None  # a key of PLOT_FILES
    caption: str = ""
    notes: list[str] = field(default_factory=list)


@dataclass
class _RunData:
    """Everything the report reads from a run directory, read once."""

    run: RunDirectory
    config: dict[str, Any]
    status: dict[str, Any] | None
    problem: str | None  # why the status or the store could not be read (None: read, or not yet made)
    trials: list[TrialRecord]
    events: list[dict[str, Any]]

    @property
    def task(self) -> str:
        return str(self.config.get("task", "?"))

    @property
    def completed(self) -> list[TrialRecord]:
        return [t for t in self.trials if t.state == "completed" and t.reward is not None]

    @property
    def best(self) -> TrialRecord | None:
        """The store's rule: the highest reward, the earliest trial on ties."""
        return min(self.completed, key=lambda t: (-float(t.reward or 0.0), t.trial), default=None)


def _read(run: RunDirectory) -> _RunData:
    """Read run.json, the status and the store (read-only); a store that cannot be read is a problem, not an error."""
    config = run.read()
    try:
        status = run_status(run)
        if run.check_store():  # not born yet: nothing recorded
            return _RunData(run, config, status, None, [], [])
        store = TrialStore(run.store_file, readonly=True)
        try:
            return _RunData(run, config, status, None, store.trials(), store.events())
        finally:
            store.close()
    except (RunDirError, sqlite3.Error, OSError) as exc:
        return _RunData(run, config, None, str(exc), [], [])


def tick_log_faults(path: Path) -> Counter[str]:
    """Fault kinds the tick log shows: skills' FAILURE lines naming a fault, and Timeout nodes that ran out.

    Read line by line (a log of millions of lines stays cheap: only lines saying FAILURE are
    parsed); a line torn by a kill is skipped. A missing log counts nothing.
    """
    counts: Counter[str] = Counter()
    if not path.is_file():
        return counts
    with path.open("rb") as log:
        for raw in log:
            if b'"FAILURE"' not in raw:
                continue
            try:
                record = json.loads(raw)
            except ValueError:
                continue
            if (
                not isinstance(record, dict)
                or record.get("event") != "status"
                or record.get("to") != "FAILURE"
            ):
                continue
            feedback = str(record.get("feedback") or "")
            match = FAULT_FEEDBACK.match(feedback)
            if match:
                counts[match.group(1)] += 1
            elif record.get("behaviour") == "Timeout" and feedback.startswith("timed out"):
                counts[TIMEOUT_KIND] += 1
    return counts


def reason_group(reason: str | None) -> str:
    """A failed trial's reason, grouped: the last fault's kind where the reason names one."""
    if not reason:
        return "no reason recorded"
    match = LAST_FAULT.search(reason)
    if match:
        return match.group(1)
    return reason.split(";")[0][:48]


def _trial_duration(events: list[dict[str, Any]], simulated: bool) -> float | None:
    """Seconds from a trial's first event (its proposal) to its last, on the simulated clock or the wall's."""
    times = (
        [e["sim_time"] for e in events if e["sim_time"] is not None]
        if simulated
        else [e["wall"] for e in events]
    )
    return float(max(times) - min(times)) if times else None


def _points(data: _RunData, simulated: bool) -> list[plots.TrialPoint]:
    by_trial: dict[int, list[dict[str, Any]]] = {}
    for event in data.events:
        if event["trial"] is not None:
            by_trial.setdefault(int(event["trial"]), []).append(event)
    return [
        plots.TrialPoint(
            trial=t.trial,
            state=t.state,
            reward=t.reward if t.state == "completed" else None,
            attempts=t.attempts,
            duration_s=_trial_duration(by_trial.get(t.trial, []), simulated),
        )
        for t in data.trials
    ]


def _folder(data: _RunData, trial: int) -> Path:
    return data.run.path / "trials" / f"{trial:04d}"


# -- sections ------------------------------------------------------------------------------------------


def _reward_section(data: _RunData, points: list[plots.TrialPoint], out: Path) -> _Section:
    name, unit = REWARD.get(data.task, ("reward", ""))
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


def runway_layout(config: dict[str, Any]) -> RunwayLayout:
    """The runway the cell's cameras were calibrated on (the floor markers of its cell file)."""
    cameras = config.get("cell", {}).get("devices", {}).get("cameras", {})
    sizes = {k: float(cameras[k]) for k in ("marker_side_m", "marker_y_m") if k in cameras}
    return standard_layout(**sizes)


def landing_outlines(
    folder: Path, layout: RunwayLayout, landing: tuple[float, float]
) -> tuple[list[np.ndarray], float | None, str | None]:
    """A trial's landing blobs on the floor, from its saved frames and change masks.

    Each view's homography is fitted, as the landing pipeline does it
    (:func:`~cell.vision.landing.build_view_model`), on the floor markers its saved frame shows;
    the mask's outlines (speckle dropped as :func:`~cell.vision.landing.find_blobs` drops it)
    are mapped through it. Returns ``(floor polygons, distance in m from the nearest plane-sized
    blob's centroid to the stored landing point, or None, a sentence on what was missing)``.
    """
    polygons: list[np.ndarray] = []
    nearest: float | None = None
    missing: list[str] = []
    for view in layout.views:
        mask_path, frame_path = folder / f"landing_{view.name}_mask.png", folder / f"landing_{view.name}.jpg"
        if not mask_path.is_file() or not frame_path.is_file():
            missing.append(f"{view.name}: no saved frame and mask")
            continue
        mask = cv2.imread(str(mask_path), cv2.IMREAD_GRAYSCALE)
        frame = cv2.imread(str(frame_path), cv2.IMREAD_UNCHANGED)
        if mask is None or frame is None:
            missing.append(f"{view.name}: frame or mask unreadable")
            continue
        try:
            model = build_view_model(view, [frame], layout)
        except CameraMiss as exc:
            missing.append(f"{view.name}: {exc}")
            continue
        mask = np.where(mask > 127, 255, 0).astype(np.uint8)
        contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        for contour in contours:
            points = contour.reshape(-1, 1, 2).astype(np.float64)
            if len(points) < 3:
                continue
            floor = cv2.perspectiveTransform(points, model.pixels_to_floor).reshape(-1, 2)
            if abs(cv2.contourArea(floor.astype(np.float32))) >= PLANE_AREA_M2[0] / 4:
                polygons.append(floor)
        for blob in find_blobs(model, mask, PLANE_AREA_M2[0]):
            apart = float(np.hypot(blob.x_m - landing[0], blob.y_m - landing[1]))
            nearest = apart if nearest is None else min(nearest, apart)
    return polygons, nearest, ("; ".join(missing) if missing and not polygons else None)


def _landings_section(data: _RunData, out: Path) -> _Section:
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
        polygons, nearest, why = landing_outlines(_folder(data, t), layout, (x, y))
        outlines.extend((t, p) for p in polygons)
        if nearest is not None:
            matched.append(nearest)
        if not polygons:
            without.append(f"{t} ({why or 'the masks show no blob'})")
    best = data.best
    title = f"landing positions from above ({len(points)} landings)"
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


def _read_traces(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray] | str:
    """``(t_s, left_n, right_n)`` from a trial's force_traces.csv, or a sentence on why not."""
    try:
        table = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    except (OSError, ValueError) as exc:
        return f"{path.name} unreadable ({exc})"
    if table.shape[1] != 3 or table.shape[0] < 14:
        return (
            f"{path.name} holds a {table.shape[0]} x {table.shape[1]} table, not t_s,left_n,right_n samples"
        )
    return table[:, 0], table[:, 1], table[:, 2]


def _force_section(data: _RunData, out: Path) -> _Section:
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
        path = _folder(data, record.trial) / TRACES_FILE
        if not path.is_file():
            section.notes.append(f"Trial {record.trial} ({label}): no {TRACES_FILE} saved with it.")
            continue
        read = _read_traces(path)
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


def _failures_section(data: _RunData, out: Path) -> _Section:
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
        section.notes.append(f"No trial failed and no fault was recorded ({len(data.trials)} trials).")
        return section
    plots.plot_failures(
        reasons,
        store_faults,
        log_faults,
        f"{len(failed)} failed trials, {sum(store_faults.values())} faults",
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


def _time_section(data: _RunData, points: list[plots.TrialPoint], simulated: bool, out: Path) -> _Section:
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


def _design_section(data: _RunData, out: Path) -> _Section:
    section = _Section("Best design")
    best = data.best
    if best is None:
        section.notes.append("No trial has completed yet, so there is no best design.")
        return section
    name, unit = REWARD.get(data.task, ("reward", ""))
    title = f"best design: trial {best.trial}, {name} {best.reward:.3f} {unit}"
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


def _trial_table(data: _RunData) -> list[str]:
    if data.problem is not None:
        return ["The trials cannot be listed: the trial store cannot be read (see the status above)."]
    if not data.trials:
        return ["No trials yet."]
    rows = [
        f"| trial | state | attempts | reward ({REWARD.get(data.task, ('', '-'))[1]}) | design | reason |",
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


def _status_lines(data: _RunData) -> list[str]:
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
    data = _read(run)
    simulated = bool(data.status and data.status.get("clock") == "simulated") and all(
        e["sim_time"] is not None for e in data.events if e["trial"] is not None
    )
    points = _points(data, simulated)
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
