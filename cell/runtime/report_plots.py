"""The figures of ``paperbot report``, drawn headless: each function takes plain data and writes one PNG.

Everything here draws on matplotlib's object API (:class:`~matplotlib.figure.Figure` on a
:class:`~matplotlib.backends.backend_agg.FigureCanvasAgg`), never on ``pyplot``, so a report
needs no display and no ``MPLBACKEND``, and draws the same on a headless cell computer as on a
laptop. What to draw (which trials, which traces, which outlines) is decided by
:mod:`cell.runtime.report`; this module only knows how it looks.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib import colormaps
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.cm import ScalarMappable
from matplotlib.colors import Normalize
from matplotlib.figure import Figure
from matplotlib.patches import Polygon, Rectangle
from matplotlib.ticker import MaxNLocator

from cell.sheet import airplane_folds as sheet
from cell.sheet.cut_pattern import CutPattern
from cell.signals.grip_force import (
    AVERAGE_WINDOW,
    MEDIAN_WINDOW,
    SAMPLE_RATE_HZ,
    grip_force,
    median_filter,
    moving_average,
)
from cell.vision.runway import RunwayLayout

DPI = 120
TRIAL_COLOURS = "viridis"
STATE_COLOURS = {"completed": "tab:blue", "failed": "tab:red", "in progress": "tab:grey"}


@dataclass(frozen=True)
class TrialPoint:
    """One trial as the reward and time plots see it."""

    trial: int
    state: str  # completed, failed, or in progress (proposed, building, measured)
    reward: float | None
    attempts: int = 0
    duration_s: float | None = None


@dataclass(frozen=True)
class Traces:
    """One pull test's load-cell traces, and which trial they belong to."""

    label: str  # "best", "typical (median reward)"
    trial: int
    reward: float
    t_s: np.ndarray
    left_n: np.ndarray
    right_n: np.ndarray


def _figure(width_in: float, height_in: float) -> Figure:
    figure = Figure(figsize=(width_in, height_in), dpi=DPI, layout="constrained")
    FigureCanvasAgg(figure)
    return figure


def _save(figure: Figure, path: Path) -> Path:
    figure.savefig(path, format="png", dpi=DPI, facecolor="white", pil_kwargs={"compress_level": 1})
    return path


def _legend_below(ax: Axes, columns: int) -> None:
    """The axes' legend under the whole figure, where it hides nothing (constrained layout makes room)."""
    handles, labels = ax.get_legend_handles_labels()
    ax.figure.legend(
        handles, labels, loc="outside lower center", ncols=columns, fontsize="x-small", frameon=False
    )


def _state_group(state: str) -> str:
    return state if state in ("completed", "failed") else "in progress"


def plot_rewards(points: Sequence[TrialPoint], reward_label: str, title: str, path: Path) -> Path:
    """Reward against trial (the paper's Fig. 5/6 for one run): completed trials as points, the best so far as a step line.

    Failed trials are crosses on the x axis (they have no reward), a trial still in progress a
    grey triangle there; the best trial is starred.
    """
    figure = _figure(8.0, 4.5)
    ax = figure.add_subplot()
    done = [p for p in points if p.state == "completed" and p.reward is not None]
    if done:
        xs = np.array([p.trial for p in done])
        ys = np.array([p.reward for p in done], dtype=float)
        ax.scatter(xs, ys, s=28, color="tab:blue", zorder=3, label="completed trial")
        last = max(p.trial for p in points)
        steps_x = np.append(xs, last) if last > xs[-1] else xs
        best = np.maximum.accumulate(ys)
        steps_y = np.append(best, best[-1]) if last > xs[-1] else best
        ax.step(steps_x, steps_y, where="post", color="tab:orange", linewidth=2, label="best so far")
        top = int(np.argmax(ys))
        ax.scatter(
            [xs[top]], [ys[top]], s=180, marker="*", color="gold", edgecolor="black", zorder=4, label="best"
        )
    else:
        ax.text(0.5, 0.5, "no completed trial yet", transform=ax.transAxes, ha="center", va="center")
    on_axis = ax.get_xaxis_transform()  # x in data, y in axes fraction: marks sit on the axis
    for group, marker in (("failed", "x"), ("in progress", "^")):
        trials = [p.trial for p in points if _state_group(p.state) == group]
        if trials:
            ax.scatter(
                trials,
                np.zeros(len(trials)),
                transform=on_axis,
                marker=marker,
                s=60,
                color=STATE_COLOURS[group],
                clip_on=False,
                zorder=5,
                label=f"{group} trial (no reward)",
            )
    ax.set_xlabel("trial")
    ax.set_ylabel(reward_label)
    ax.set_title(title)
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    if points:
        ax.set_xlim(min(p.trial for p in points) - 0.5, max(p.trial for p in points) + 0.5)
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="best", fontsize="small")
    return _save(figure, path)


def _draw_runway(ax: Axes, layout: RunwayLayout) -> list[Rectangle]:
    """The runway's floor, curtains, launch line, camera views and floor markers; returns the markers' patches."""
    half = layout.half_width_m
    ax.add_patch(
        Rectangle((0.0, -half), layout.length_m, 2 * half, facecolor="0.93", edgecolor="none", zorder=0)
    )
    for y in (-half, half):
        ax.plot([0.0, layout.length_m], [y, y], color="0.4", linewidth=1.5, zorder=1)
    ax.plot([0.0, 0.0], [-half, half], color="black", linewidth=2, zorder=1)
    ax.text(0.05, 0.0, "launch line", rotation=90, va="center", ha="left", fontsize="x-small", color="0.3")
    markers = []
    for marker in layout.markers:
        h = marker.side_m / 2
        patch = Rectangle(
            (marker.x_m - h, marker.y_m - h), marker.side_m, marker.side_m, color="black", zorder=1
        )
        patch.set_gid("floor marker")
        markers.append(ax.add_patch(patch))
    for view, style in zip(layout.views, ("--", ":"), strict=False):
        (x0, x1), (y0, y1) = view.x_range_m, view.y_range_m
        ax.add_patch(
            Rectangle(
                (x0, y0), x1 - x0, y1 - y0, fill=False, linestyle=style, edgecolor="0.55", linewidth=0.8
            )
        )
        ax.text(x0 + 0.05, y0 + 0.04, f"camera {view.name}", va="top", fontsize="x-small", color="0.45")
    return markers


LABEL_OFFSETS_PT = ((0, -14), (0, 14), (0, -30), (0, 30), (60, 0), (-60, 0))
"""Where a point's label may go (points from it, on screen), tried in this order."""


def _label_clear_of(ax: Axes, text: str, xy: tuple[float, float], obstacles: Sequence[Rectangle]) -> None:
    """Label ``xy`` with ``text`` at the first of :data:`LABEL_OFFSETS_PT` where it covers none of ``obstacles``.

    The layout is computed first (the figure drawn without rendering) so the extents compared are
    those of the saved picture; where every place covers one, the first is used.
    """
    figure = ax.figure
    for offset in LABEL_OFFSETS_PT:
        label = ax.annotate(
            text,
            xy,
            xytext=offset,
            textcoords="offset points",
            ha="center",
            va="center",
            fontsize="small",
            arrowprops={"arrowstyle": "-", "color": "0.3"},
        )
        label.set_in_layout(False)  # a label inside the axes moves nothing else
        figure.draw_without_rendering()
        box = label.get_window_extent()
        inside = ax.get_window_extent().contains(box.x0, box.y0) and ax.get_window_extent().contains(
            box.x1, box.y1
        )
        if inside and not any(box.overlaps(o.get_window_extent()) for o in obstacles):
            return
        label.remove()
    label = ax.annotate(
        text,
        xy,
        xytext=LABEL_OFFSETS_PT[0],
        textcoords="offset points",
        ha="center",
        va="center",
        fontsize="small",
        arrowprops={"arrowstyle": "-", "color": "0.3"},
    )
    label.set_in_layout(False)


def plot_landings(
    layout: RunwayLayout,
    points: Sequence[tuple[int, float, float]],
    outlines: Sequence[tuple[int, np.ndarray]],
    best_trial: int | None,
    title: str,
    path: Path,
) -> Path:
    """The runway seen from above (the paper's Fig. 7): each landing's blob outline and point, coloured by trial.

    ``points`` are ``(trial, x_m, y_m)`` landing points, ``outlines`` ``(trial, floor polygon
    (n, 2) in m)``. The runway's curtains, floor markers and camera views are drawn from
    ``layout``. The picture is oriented as one sees the runway from above standing at the
    launch line: x to the right, +y (the thrower's right) downwards.
    """
    figure = _figure(12.0, 3.9)
    ax = figure.add_subplot()
    markers = _draw_runway(ax, layout)
    trials = [t for t, _, _ in points] + [t for t, _ in outlines]
    norm = Normalize(min(trials, default=1), max(max(trials, default=1), min(trials, default=1) + 1))
    cmap = colormaps[TRIAL_COLOURS]
    for trial, polygon in outlines:
        ax.add_patch(
            Polygon(polygon, closed=True, facecolor=cmap(norm(trial)), edgecolor="black", lw=0.4, alpha=0.75)
        )
    if points:
        ax.scatter(
            [x for _, x, _ in points],
            [y for _, _, y in points],
            c=[t for t, _, _ in points],
            cmap=cmap,
            norm=norm,
            s=22,
            edgecolor="black",
            linewidth=0.6,
            zorder=4,
            label="landing point (trial store)",
        )
    xs = [x for _, x, _ in points] + [float(p[:, 0].max()) for _, p in outlines]
    ax.set_xlim(min(-0.5, min(xs, default=0.0) - 0.3), max(layout.length_m + 0.5, max(xs, default=0.0) + 0.3))
    ax.set_ylim(1.25, -1.25)  # +y (the thrower's right) downwards: the view from above
    ax.set_aspect("equal")
    ax.set_xlabel("along the runway x (m), from the launch line")
    ax.set_ylabel("across y (m), + right")
    ax.set_title(title)
    bar = figure.colorbar(ScalarMappable(norm=norm, cmap=cmap), ax=ax, label="trial", pad=0.01, fraction=0.03)
    bar.locator = MaxNLocator(integer=True)
    bar.update_ticks()
    if points:
        ax.legend(loc="upper right", fontsize="x-small")
    for trial, x, y in points:
        if trial == best_trial:  # last, once the axes are final: clear of the floor markers
            _label_clear_of(ax, f"best: trial {trial}, {x:.2f} m", (x, y), markers)
    return _save(figure, path)


def grip_signal(left_n: np.ndarray, right_n: np.ndarray, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(times, force)`` of what :func:`cell.signals.grip_force.grip_force` takes the peak of.

    The mean of the two sides' median-5 filtered traces, averaged over 10 samples; each value is
    placed at the centre of the input samples behind it (as ``grip_force`` times its peak).
    """
    signal = moving_average(0.5 * (median_filter(left_n) + median_filter(right_n)))
    centre = np.arange(signal.size) + (MEDIAN_WINDOW + AVERAGE_WINDOW - 2) / 2.0
    return np.interp(centre, np.arange(t_s.size), t_s), signal


def _robust_limits(*series: np.ndarray) -> tuple[float, float]:
    """Force-axis limits that show the traces' bulk (1st to 99th percentile) and all of the filtered signal."""
    low = min(float(np.percentile(x, 1)) for x in series[:-1])
    high = max(float(np.percentile(x, 99)) for x in series[:-1])
    low, high = min(low, float(series[-1].min())), max(high, float(series[-1].max()))
    margin = 0.15 * max(high - low, 1e-6)
    return low - margin, high + margin


def plot_force_traces(traces: Sequence[Traces], title: str, path: Path) -> Path:
    """The pull tests' load-cell traces: left and right as recorded, and the filtered grip signal with its peak.

    One panel per trial in ``traces`` (the best, and a typical one). The force axis shows the
    traces' bulk and the whole grip signal; single-sample spikes of the raw traces beyond it
    (serial glitches, which the median filter removes) are clipped, and the panel says how many.
    """
    figure = _figure(8.0, 3.2 * len(traces) + 0.6)
    axes = figure.subplots(len(traces), 1, sharex=True, squeeze=False)[:, 0]
    for ax, trace in zip(axes, traces, strict=True):
        ax.plot(trace.t_s, trace.left_n, color="tab:blue", linewidth=0.8, alpha=0.7, label="left cell (raw)")
        ax.plot(
            trace.t_s, trace.right_n, color="tab:green", linewidth=0.8, alpha=0.7, label="right cell (raw)"
        )
        times, signal = grip_signal(trace.left_n, trace.right_n, trace.t_s)
        ax.plot(
            times, signal, color="black", linewidth=2, label="grip signal: mean of sides, median 5, mean 10"
        )
        peak = grip_force(trace.left_n, trace.right_n, SAMPLE_RATE_HZ)
        at = float(times[int(np.argmax(signal))])
        ax.scatter(
            [at], [peak.force_n], marker="o", s=50, color="tab:red", zorder=4, label="peak = grip force"
        )
        ax.annotate(
            f"{peak.force_n:.3f} N",
            (at, peak.force_n),
            xytext=(6, 6),
            textcoords="offset points",
            fontsize="small",
        )
        low, high = _robust_limits(trace.left_n, trace.right_n, signal)
        ax.set_ylim(low, high)
        clipped = int(np.sum((trace.left_n < low) | (trace.left_n > high)))
        clipped += int(np.sum((trace.right_n < low) | (trace.right_n > high)))
        if clipped:
            ax.text(
                0.99,
                0.03,
                f"{clipped} raw spike sample(s) beyond the axis",
                transform=ax.transAxes,
                ha="right",
                va="bottom",
                fontsize="x-small",
                color="0.35",
            )
        ax.set_title(f"{trace.label}: trial {trace.trial}, reward {trace.reward:.3f} N", fontsize="medium")
        ax.set_ylabel("force (N)")
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time since the recording started (s)")
    axes[0].legend(loc="upper left", fontsize="x-small")
    figure.suptitle(title)
    return _save(figure, path)


def plot_failures(
    reasons: Mapping[str, int],
    store_faults: Mapping[str, int],
    log_faults: Mapping[str, int],
    title: str,
    path: Path,
) -> Path:
    """Two bar charts: failed trials by reason (the trial store), and the faults met by kind (store and tick log).

    A trial fails once its retries are exhausted, so a run meets many more faults than it has
    failed trials; the two are counted apart. The faults are counted from the store's ``fault``
    events and from the tick log's FAILURE lines that name a fault kind: one bar a kind where
    the two agree (as they do in a sound run), the two side by side where they differ, so a
    difference between the two records shows.
    """
    rows = max(len(reasons), len(set(store_faults) | set(log_faults)))
    figure = _figure(11.0, max(3.4, 1.4 + 0.42 * rows))
    left, right = figure.subplots(1, 2)
    if reasons:
        names = sorted(reasons, key=lambda k: (-reasons[k], k))
        left.bar_label(left.barh(names, [reasons[n] for n in names], height=0.5, color="tab:red"), padding=2)
        left.invert_yaxis()
    else:
        left.text(0.5, 0.5, "no failed trial", transform=left.transAxes, ha="center", va="center")
        left.set_yticks([])
    left.set_title("failed trials by reason (trial store)", fontsize="medium")
    left.set_xlabel("failed trials")
    left.xaxis.set_major_locator(MaxNLocator(integer=True))
    kinds = sorted(set(store_faults) | set(log_faults), key=lambda k: (-store_faults.get(k, 0), k))
    if kinds:
        at = np.arange(len(kinds))
        agree = all(store_faults.get(k, 0) == log_faults.get(k, 0) for k in kinds)
        series = (
            [(0.0, 0.5, store_faults, "store fault events and tick log FAILURE lines (they agree)")]
            if agree
            else [
                (-0.2, 0.4, store_faults, "store: fault events"),
                (0.2, 0.4, log_faults, "tick log: skill FAILURE lines"),
            ]
        )
        for offset, height, counts, label in series:
            bars = right.barh(at + offset, [counts.get(k, 0) for k in kinds], height=height, label=label)
            right.bar_label(bars, padding=2, fontsize="small")
        right.set_yticks(at, kinds)
        right.invert_yaxis()
        _legend_below(right, 2)
    else:
        right.text(0.5, 0.5, "no fault recorded", transform=right.transAxes, ha="center", va="center")
        right.set_yticks([])
    right.set_title("faults met, by kind (each retry counts)", fontsize="medium")
    right.set_xlabel("faults")
    right.xaxis.set_major_locator(MaxNLocator(integer=True))
    figure.suptitle(title)
    return _save(figure, path)


def plot_trial_times(points: Sequence[TrialPoint], unit: str, title: str, path: Path) -> Path:
    """One bar per trial: how long it took (``unit`` seconds), coloured by how it ended, its attempts written above."""
    figure = _figure(8.0, 4.2)
    ax = figure.add_subplot()
    timed = [p for p in points if p.duration_s is not None]
    for group, colour in STATE_COLOURS.items():
        mine = [p for p in timed if _state_group(p.state) == group]
        if mine:
            ax.bar(
                [p.trial for p in mine],
                [p.duration_s for p in mine],
                color=colour,
                label=group,
                hatch="//" if group == "in progress" else None,
            )
    for p in timed:
        if p.attempts > 1:
            ax.annotate(
                f"{p.attempts} tries",
                (p.trial, p.duration_s),
                xytext=(0, 2),
                textcoords="offset points",
                ha="center",
                fontsize="x-small",
            )
    if timed:
        median = float(np.median([p.duration_s for p in timed]))
        ax.axhline(median, color="0.3", linestyle="--", linewidth=1, label=f"median {median:.0f} s")
    ax.set_xlabel("trial")
    ax.set_ylabel(f"time ({unit} s)")
    ax.set_title(title)
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.grid(axis="y", alpha=0.3)
    _legend_below(ax, 4)  # under the figure: over the axes it would hide bars of a long run
    return _save(figure, path)


def _clip(polygon: list[tuple[float, float]], point: tuple[float, float], normal: tuple[float, float]):
    """The part of ``polygon`` where ``(q - point) . normal >= 0`` (one Sutherland-Hodgman step)."""

    def side(q: tuple[float, float]) -> float:
        return (q[0] - point[0]) * normal[0] + (q[1] - point[1]) * normal[1]

    out: list[tuple[float, float]] = []
    for a, b in zip(polygon, polygon[1:] + polygon[:1], strict=True):
        sa, sb = side(a), side(b)
        if sa >= 0:
            out.append(a)
        if (sa >= 0) != (sb >= 0):
            t = sa / (sa - sb)
            out.append((a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])))
    return out


def flap(
    side: str, fold_mm: float, fold_deg: float
) -> tuple[list[tuple[float, float]], list[tuple[float, float]]]:
    """The part of the flat sheet a wing fold turns over, and where it lies once folded (sheet mm).

    The flap is the sheet on the corner's side of the crease (:func:`cell.sheet.airplane_folds.fold_line`);
    folding mirrors it across the crease, which is how the robot lays the corner
    (:func:`cell.sheet.airplane_folds.corner_target`).
    """
    (px, py), (dx, dy) = sheet.fold_line(side, fold_mm, fold_deg)
    corner = sheet.corner_position(side)
    normal = (-dy, dx)
    if (corner[0] - px) * normal[0] + (corner[1] - py) * normal[1] < 0:
        normal = (dy, -dx)
    w, h = sheet.SHEET_WIDTH_MM, sheet.SHEET_LENGTH_MM
    region = _clip([(0.0, 0.0), (w, 0.0), (w, h), (0.0, h)], (px, py), normal)
    line = ((px, py), (dx, dy))
    return region, [sheet.reflect(q, line) for q in region]


def plot_airplane_design(folds: Mapping[str, float], caption: str, title: str, path: Path) -> Path:
    """The best plane's sheet (216 x 279 mm, nose edge up) with both creases, the flaps they turn over and where those land."""
    figure = _figure(5.6, 6.6)
    ax = figure.add_subplot()
    w, h = sheet.SHEET_WIDTH_MM, sheet.SHEET_LENGTH_MM
    ax.add_patch(Rectangle((0, 0), w, h, facecolor="white", edgecolor="black", linewidth=1.5))
    ax.plot([sheet.CENTRE_X_MM] * 2, [0, h], color="0.6", linestyle=":", linewidth=1, label="centre line")
    for side, colour in (("left", "tab:blue"), ("right", "tab:orange")):
        fold_mm, fold_deg = folds[f"{side}_fold_mm"], folds[f"{side}_fold_deg"]
        region, folded = flap(side, fold_mm, fold_deg)
        ax.add_patch(Polygon(region, closed=True, facecolor=colour, alpha=0.18, edgecolor="none"))
        ax.add_patch(Polygon(folded, closed=True, fill=False, edgecolor=colour, linestyle="--", linewidth=1))
        (x0, y0), (x1, y1) = sheet.crease_segment(side, fold_mm, fold_deg)
        ax.plot(
            [x0, x1],
            [y0, y1],
            color=colour,
            linewidth=2.5,
            label=f"{side} crease: {fold_mm:.1f} mm, {fold_deg:.1f} deg",
        )
        corner, target = sheet.corner_position(side), sheet.corner_target(side, fold_mm, fold_deg)
        ax.annotate("", target, xytext=corner, arrowprops={"arrowstyle": "->", "color": colour, "lw": 1})
    ax.add_patch(
        Rectangle((0, 0), 0, 0, facecolor="0.5", alpha=0.3, label="shaded: the flap a fold turns over")
    )
    ax.plot([], [], color="0.3", linestyle="--", linewidth=1, label="dashed: where the flap lies once folded")
    ax.plot([], [], color="0.3", marker=">", markersize=4, linewidth=1, label="arrow: the corner's way")
    ax.scatter(*sheet.HOLDER_SPOT_MM, marker="s", s=60, color="black", zorder=4, label="throwing holder")
    ax.text(w / 2, h + 4, "nose edge", ha="center", va="bottom", fontsize="small")
    ax.text(w / 2, -4, "tail edge", ha="center", va="top", fontsize="small")
    ax.set_xlim(-15, w + 15)
    ax.set_ylim(-25, h + 20)
    ax.set_aspect("equal")
    ax.set_xlabel("across the sheet (mm)")
    ax.set_ylabel("along the sheet (mm)")
    ax.set_title(f"{title}\n{caption}", fontsize="medium")
    _legend_below(ax, 2)
    return _save(figure, path)


CUT_LABEL_GAP_MM = 1.5
"""How far a cut's label stands off the cut's outer point."""


def _cut_label_place(points: np.ndarray, centre: np.ndarray) -> tuple[tuple[float, float], tuple[str, str]]:
    """Where a cut's label goes, and its alignment: on the cut's side away from the sheet's centre.

    The cuts are parallel strokes side by side, so a label beside the middle of one, on the
    centre's side, reaches the next. A cut off the centre line is labelled beside its middle on
    its outer side; a cut on the centre line (a central cut) beyond its outer end. The text is
    aligned to grow away from the cut.
    """
    start, stop = points[0], points[-1]
    along = (stop - start) / max(float(np.linalg.norm(stop - start)), 1e-9)
    across = np.array([-along[1], along[0]])
    mid = (start + stop) / 2
    side = float(np.dot(mid - centre, across))
    if abs(side) > CUT_LABEL_GAP_MM:
        direction = across * np.sign(side)
        anchor = mid
    else:
        anchor = max((start, stop), key=lambda q: float(np.linalg.norm(q - centre)))
        direction = (anchor - centre) / max(float(np.linalg.norm(anchor - centre)), 1e-9)
    x, y = anchor + CUT_LABEL_GAP_MM * direction
    ha = "left" if direction[0] > 0.3 else "right" if direction[0] < -0.3 else "center"
    va = "bottom" if direction[1] > 0.3 else "top" if direction[1] < -0.3 else "center"
    return (float(x), float(y)), (ha, va)


def plot_gripper_design(pattern: CutPattern, caption: str, title: str, path: Path) -> Path:
    """The best gripper's cut pattern on its 76.2 mm sheet, the grasped corners and the pull directions."""
    figure = _figure(5.6, 6.0)
    ax = figure.add_subplot()
    s = pattern.side_mm
    outline = np.array(pattern.outline.points)
    ax.plot(outline[:, 0], outline[:, 1], color="black", linewidth=1.5, label="sheet outline (cut last)")
    colours = ("tab:red", "tab:red", "tab:purple", "tab:purple")
    for cut, colour in zip(pattern.cuts, colours, strict=False):
        pts = np.array(cut.points)
        ax.plot(pts[:, 0], pts[:, 1], color=colour, linewidth=2.2)
        (x, y), (ha, va) = _cut_label_place(pts, np.array([s / 2, s / 2]))
        ax.text(x, y, cut.name.replace("_", " "), fontsize="x-small", color=colour, ha=ha, va=va)
    ax.plot([], [], color="tab:red", linewidth=2.2, label="central cuts")
    ax.plot([], [], color="tab:purple", linewidth=2.2, label="side cuts")
    ax.scatter([0, s], [0, s], s=70, color="tab:green", zorder=4, label="grasped corners")
    for (x, y), (dx, dy) in (((0.0, 0.0), (-1.0, -1.0)), ((s, s), (1.0, 1.0))):
        ax.annotate(
            "", (x + 7 * dx, y + 7 * dy), xytext=(x, y), arrowprops={"arrowstyle": "->", "color": "tab:green"}
        )
    ax.set_xlim(-12, s + 12)
    ax.set_ylim(-12, s + 12)
    ax.set_aspect("equal")
    ax.set_xlabel("X on the cutter's mat (mm)")
    ax.set_ylabel("Y (mm)")
    ax.set_title(f"{title}\n{caption}", fontsize="medium", wrap=True)
    _legend_below(ax, 2)
    return _save(figure, path)
