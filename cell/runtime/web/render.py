"""HTML of the dashboard: the runs table and a run's fragments (progress, chart, tree, log, failures, files).

Everything is escaped; the chart is an inline SVG; the page's only script is the few lines in
:data:`PAGE_SCRIPT` that put each server-sent fragment in its place. Nothing loads from elsewhere.
"""

from __future__ import annotations

from html import escape
from typing import Any
from urllib.parse import quote

from cell.runtime.tree_at_tick import NodeState
from cell.runtime.web.runs import RunView
from cell.tasks import format_reward

STYLE = """
body{font-family:system-ui,sans-serif;margin:1.5em;color:#222}
table{border-collapse:collapse}td,th{padding:.2em .6em;border-bottom:1px solid #ddd;text-align:left}
.state-running{color:#06c;font-weight:bold}.state-paused{color:#a60}.state-completed{color:#080}
.state-failed,.state-aborted,.state-unreadable{color:#c00}
.tree ul{list-style:none;padding-left:1.2em;margin:0}.tree li{white-space:nowrap}
.st-RUNNING{color:#06c}.st-SUCCESS{color:#080}.st-FAILURE{color:#c00}.st-INVALID{color:#999}
.on-branch>span.node{background:#def;font-weight:bold}
pre{background:#f6f6f6;padding:.5em;overflow-x:auto;font-size:85%}
.grid{display:grid;grid-template-columns:minmax(0,1fr) minmax(0,1fr);gap:1em}
.notice{background:#ffe;border:1px solid #cc8;padding:.4em}
"""

PAGE_SCRIPT = """
const source = new EventSource(document.body.dataset.events);
const shown = {};  // each fragment as last put in place: one that did not change is left alone (its images too)
source.addEventListener("update", (event) => {
  const data = JSON.parse(event.data);
  for (const [id, html] of Object.entries(data.html)) {
    const element = document.getElementById(id);
    if (element && shown[id] !== html) {
      element.innerHTML = html;
      shown[id] = html;
    }
  }
});
"""


def page(title: str, body: str, events_url: str | None = None) -> str:
    """A whole page: ``body`` under ``title``; with ``events_url``, the fragments follow that stream."""
    data = f' data-events="{escape(events_url)}"' if events_url else ""
    script = f"<script>{PAGE_SCRIPT}</script>" if events_url else ""
    return (
        "<!doctype html><html><head><meta charset='utf-8'>"
        "<meta name='viewport' content='width=device-width, initial-scale=1'>"
        f"<title>{escape(title)}</title><style>{STYLE}</style></head>"
        f"<body{data}>{body}{script}</body></html>"
    )


def _age(seconds: float | None) -> str:
    if seconds is None:
        return "-"
    if seconds < 120:
        return f"{seconds:.0f} s ago"
    if seconds < 7200:
        return f"{seconds / 60:.0f} min ago"
    return f"{seconds / 3600:.1f} h ago"


def _duration(seconds: float | None) -> str:
    if seconds is None:
        return "-"
    minutes, s = divmod(int(seconds), 60)
    hours, minutes = divmod(minutes, 60)
    return f"{hours}:{minutes:02d}:{s:02d}"


def _best(status: dict[str, Any]) -> str:
    best = status.get("best")
    if not best:
        return "none yet"
    return f"{format_reward(status.get('task'), best['reward'])} (trial {best['trial']})"


def _faults(faults: dict[str, int]) -> str:
    return ", ".join(f"{escape(k)} {v}" for k, v in sorted(faults.items())) or "none"


def _state(status: dict[str, Any]) -> str:
    state = str(status.get("state"))
    stale = " (process gone)" if status.get("stale") else ""
    return f"<span class='state-{escape(state)}'>{escape(state)}{stale}</span>"


def runs_table(runs: dict[str, dict[str, Any]], query: str = "") -> str:
    """The runs list: one row per run."""
    rows = []
    for name, status in runs.items():
        link = f"<a href='/run/{quote(name)}{escape(query)}'>{escape(name)}</a>"
        if status.get("state") == "unreadable":
            rows.append(
                f"<tr><td>{link}</td><td>{_state(status)}</td><td colspan='6'>{escape(status['reason'])}</td></tr>"
            )
            continue
        rows.append(
            "<tr>"
            f"<td>{link}</td><td>{_state(status)}</td><td>{escape(str(status.get('task')))}</td>"
            f"<td>{escape(str(status.get('optimizer')))}</td>"
            f"<td>{status.get('trials_completed', 0)}/{status.get('trials_planned') or '?'}"
            f" ({status.get('trials_failed', 0)} failed)</td>"
            f"<td>{escape(_best(status))}</td><td>{_age(status.get('last_tick_age_s'))}</td>"
            f"<td>{_faults(status.get('faults_seen') or {})}</td>"
            "</tr>"
        )
    head = "<tr><th>run</th><th>state</th><th>task</th><th>strategy</th><th>trials</th><th>best</th><th>last tick</th><th>faults</th></tr>"
    return f"<table id='runs-table'>{head}{''.join(rows)}</table>" if rows else "<p>No runs here yet.</p>"


def progress(status: dict[str, Any]) -> str:
    """State, trials done of planned, best, the trial in progress, time and ETA."""
    done = int(status.get("trials_completed") or 0) + int(status.get("trials_failed") or 0)
    current = status.get("trial_in_progress")
    lines = [
        f"<p>{_state(status)} {escape(str(status.get('reason') or ''))}</p>",
        f"<p><b id='trials-done'>{status.get('trials_completed', 0)} of {status.get('trials_planned')}</b>"
        f" trials completed, {status.get('trials_failed', 0)} failed ({done} recorded)"
        + (f"; trial {current['trial']} in progress ({escape(str(current['state']))})" if current else "")
        + "</p>",
        f"<p>best: {escape(_best(status))}</p>",
        f"<p>task {escape(str(status.get('task')))}, strategy {escape(str(status.get('optimizer')))},"
        f" seed {status.get('seed')}, {escape(str(status.get('clock')))} clock</p>",
        f"<p>wall time {_duration(status.get('wall_s'))}, last tick {_age(status.get('last_tick_age_s'))},"
        f" about {_duration(status.get('eta_s'))} left at the pace so far</p>"
        if status.get("eta_s") is not None
        else f"<p>wall time {_duration(status.get('wall_s'))}, last tick {_age(status.get('last_tick_age_s'))}</p>",
        f"<p>faults seen: {_faults(status.get('faults_seen') or {})}</p>",
    ]
    return "".join(lines)


def chart(trials: list[dict[str, Any]], unit: str | None, width: int = 560, height: int = 200) -> str:
    """Each completed trial's reward (dots) and the best so far (a step line), as an inline SVG."""
    points = [
        (t["trial"], float(t["reward"]))
        for t in trials
        if t["state"] == "completed" and t["reward"] is not None
    ]
    if not points:
        return "<p>No completed trial yet.</p>"
    pad = 36
    xs = [p[0] for p in points]
    ys = [p[1] for p in points]
    x0, x1 = min(xs), max(max(xs), min(xs) + 1)
    y0, y1 = min(ys), max(max(ys), min(ys) + 1e-9)

    def sx(x: float) -> float:
        return pad + (x - x0) / (x1 - x0) * (width - 2 * pad)

    def sy(y: float) -> float:
        return height - pad - (y - y0) / (y1 - y0) * (height - 2 * pad)

    dots = "".join(
        f"<circle cx='{sx(x):.1f}' cy='{sy(y):.1f}' r='3' fill='#06c'><title>trial {x}: {y:.3f}</title></circle>"
        for x, y in points
    )
    best, steps = float("-inf"), []
    for x, y in points:
        best = max(best, y)
        steps.append(f"{sx(x):.1f},{sy(best):.1f}")
    label = f"reward ({escape(unit)})" if unit else "reward"
    return (
        f"<svg id='reward-chart' width='{width}' height='{height}' viewBox='0 0 {width} {height}' "
        "xmlns='http://www.w3.org/2000/svg' role='img' aria-label='reward and best so far per trial'>"
        f"<rect x='{pad}' y='{pad}' width='{width - 2 * pad}' height='{height - 2 * pad}' fill='none' stroke='#ccc'/>"
        f"<polyline points='{' '.join(steps)}' fill='none' stroke='#080' stroke-width='2'/>{dots}"
        f"<text x='{pad}' y='{pad - 8}' font-size='11'>{label}: {y1:.3f} top, {y0:.3f} bottom; green: best so far</text>"
        f"<text x='{pad}' y='{height - 10}' font-size='11'>trial {x0}</text>"
        f"<text x='{width - pad}' y='{height - 10}' font-size='11' text-anchor='end'>trial {max(xs)}</text>"
        "</svg>"
    )


STATUS_FILL = {"RUNNING": "#cfe3ff", "SUCCESS": "#d4f0d4", "FAILURE": "#f8d0d0", "INVALID": "#eeeeee"}
"""A node's box colour in the tree picture by its status (py_trees' statuses; INVALID: not ticked)."""

ROW_PX, INDENT_PX, BOX_H_PX, CHAR_PX = 26, 22, 20, 7.2


def tree_picture(root: NodeState, running: list[str]) -> str:
    """The tree as an SVG picture: one box per node, a row each in depth-first order, joined to its parent.

    A box is filled by the node's status (:data:`STATUS_FILL`) and outlined in bold on the running
    branch, so where the tree is now reads at a glance however deep it is; the picture is as wide
    as its deepest, longest-named row and scrolls with the page.
    """
    on_branch = set(running)
    rows: list[tuple[NodeState, int, int | None]] = []  # (node, depth, parent's row)

    def walk(node: NodeState, depth: int, parent: int | None) -> None:
        rows.append((node, depth, parent))
        here = len(rows) - 1
        for child in node.children:
            walk(child, depth + 1, here)

    walk(root, 0, None)
    width = max(
        8 + depth * INDENT_PX + (len(node.name) + len(node.kind) + 3) * CHAR_PX for node, depth, _ in rows
    )
    height = len(rows) * ROW_PX + 8
    parts = [
        f"<svg id='tree-picture' xmlns='http://www.w3.org/2000/svg' width='{width + 16:.0f}' height='{height}'"
        " font-family='monospace' font-size='12'>"
    ]
    for index, (node, depth, parent) in enumerate(rows):
        x, y = 4 + depth * INDENT_PX, 4 + index * ROW_PX
        if parent is not None:  # an elbow from the parent's box down and across to this one
            px, py = 4 + (depth - 1) * INDENT_PX + 8, 4 + parent * ROW_PX + BOX_H_PX
            bold = node.path in on_branch
            parts.append(
                f"<path d='M{px},{py} V{y + BOX_H_PX / 2} H{x}' fill='none'"
                f" stroke='{'#036' if bold else '#aaa'}' stroke-width='{2 if bold else 1}'/>"
            )
        label = f"{node.name} ({node.kind})"
        box_w = len(label) * CHAR_PX + 10
        fill = STATUS_FILL.get(node.status, "#ffffff")
        outline = (
            "stroke='#036' stroke-width='2'" if node.path in on_branch else "stroke='#888' stroke-width='1'"
        )
        parts.append(
            f"<g data-path='{escape(node.path)}' data-status='{escape(node.status)}'>"
            f"<title>{escape(node.path)}: {escape(node.status)}</title>"
            f"<rect x='{x}' y='{y}' width='{box_w:.0f}' height='{BOX_H_PX}' rx='4' fill='{fill}' {outline}/>"
            f"<text x='{x + 5}' y='{y + 14}'>{escape(label)}</text></g>"
        )
    parts.append("</svg>")
    return "".join(parts)


def tree(root: NodeState | None, running: list[str], tick: int | None) -> str:
    """The tree as a picture (:func:`tree_picture`) and as nested lists with each node's feedback."""
    if root is None:
        return "<p>No tree to show: the run directory's tree.xml is missing or cannot be read.</p>"
    on_branch = set(running)

    def draw(node: NodeState) -> str:
        feedback = f" <small>{escape(node.current_feedback(tick))}</small>" if node.feedback and tick else ""
        classes = f"st-{escape(node.status)}" + (" on-branch" if node.path in on_branch else "")
        children = "".join(draw(c) for c in node.children)
        return (
            f"<li class='{classes}' data-path='{escape(node.path)}' data-status='{escape(node.status)}'>"
            f"<span class='node'>{escape(node.name)}</span> <small>{escape(node.kind)} {escape(node.status)}</small>"
            f"{feedback}{f'<ul>{children}</ul>' if children else ''}</li>"
        )

    when = f"at tick {tick}" if tick is not None else "not ticked yet"
    deepest = running[-1].rsplit(".", 1)[-1] if running else "nothing"
    legend = " ".join(
        f"<span style='background:{fill};padding:0 4px'>{status.lower()}</span>"
        for status, fill in STATUS_FILL.items()
    )
    return (
        f"<p>{when}; running: <b id='running-node'>{escape(deepest)}</b>; {legend}, the running branch in bold</p>"
        f"<div class='tree-picture' style='overflow-x:auto'>{tree_picture(root, running)}</div>"
        f"<details><summary>each node's feedback</summary><div class='tree'><ul>{draw(root)}</ul></div></details>"
    )


def latest(lines: list[str]) -> str:
    """The tick log's latest lines, as ``paperbot log`` prints them."""
    return f"<pre>{escape(chr(10).join(lines))}</pre>" if lines else "<p>The tick log is empty.</p>"


def failures(view: RunView) -> str:
    """Faults seen in the tick log and failed trials by reason."""
    by_reason = "".join(f"<li>{escape(k)}: {v}</li>" for k, v in sorted(view.failures.items()))
    return (
        f"<p>faults: {_faults(view.faults)}</p>"
        + (f"<p>failed trials by reason:</p><ul>{by_reason}</ul>" if by_reason else "<p>no failed trial</p>")
        + (f"<p class='notice'>{escape(view.problem)}</p>" if view.problem else "")
    )


IMAGES = (".png", ".jpg", ".jpeg", ".svg")


def _file_url(name: str, path: str, query: str) -> str:
    return f"/run/{quote(name)}/files/{quote(path)}{escape(query)}"


def files(name: str, saved: dict[int, list[str]], query: str = "") -> str:
    """Each trial's saved files as links (landing frames and masks, cut pattern, force traces...), the latest trial's images shown."""
    if not saved:
        return "<p>No saved files yet.</p>"
    rows = []
    for trial, paths in sorted(saved.items(), reverse=True):
        links = " ".join(
            f"<a href='{_file_url(name, p, query)}'>{escape(p.rsplit('/', 1)[-1])}</a>" for p in paths
        )
        rows.append(f"<li>trial {trial}: {links}</li>")
    latest_trial = max(saved)
    thumbnails = "".join(
        f"<a href='{_file_url(name, p, query)}'><img src='{_file_url(name, p, query)}' alt='{escape(p)}' "
        "style='max-width:160px;max-height:120px;margin:2px'></a>"
        for p in saved[latest_trial]
        if p.lower().endswith(IMAGES)
    )
    shown = f"<p>trial {latest_trial}:</p><p>{thumbnails}</p>" if thumbnails else ""
    return f"{shown}<ul>{''.join(rows)}</ul>"


def figures(name: str, paths: list[str], query: str = "") -> str:
    """The report's figures, where ``paperbot report RUN_DIR --out RUN_DIR/report`` wrote them."""
    if not paths:
        return "<p>None yet: <code>paperbot report RUN_DIR --out RUN_DIR/report</code> draws them.</p>"
    return "".join(
        f"<a href='{_file_url(name, p, query)}'><img src='{_file_url(name, p, query)}' alt='{escape(p)}' "
        "style='max-width:48%;margin:2px'></a>"
        for p in paths
    )


IN_PROGRESS = ("proposed", "building", "measured")


def _design_text(design: dict[str, Any] | None) -> str:
    """A design as ``name value`` pairs, short enough for a table cell."""
    if not design:
        return "-"
    return ", ".join(
        f"{name} {value:g}" if isinstance(value, int | float) else f"{name} {value}"
        for name, value in design.items()
    )


def study(status: dict[str, Any], trials: list[dict[str, Any]] | None = None) -> str:
    """A study run's cells side by side: counts, share of the completed trials, the design building.

    Each cell's trial in progress is shown with its design (empty for a run with its own store).
    ``trials`` are the study's (every cell's, as the run's store reads them); the designs in progress
    are what the cells' next proposals are kept apart from.
    """
    entry = status.get("study")
    if not entry:
        return ""
    cells = entry.get("cells") or []
    done = sum(int(c.get("completed") or 0) for c in cells)
    building = {t["trial"]: t for t in trials or [] if t.get("state") in IN_PROGRESS}
    rows = []
    for c in cells:
        share = f"{100.0 * int(c.get('completed') or 0) / done:.0f}%" if done else "-"
        current = building.get(c.get("trial_in_progress"))
        state = f" ({escape(current['state'])})" if current else ""
        rows.append(
            f"<tr><td>{escape(str(c.get('cell')))}</td><td>{c.get('completed')}</td><td>{c.get('failed')}</td>"
            f"<td>{share}</td><td>{escape(str(c.get('trial_in_progress') or '-'))}{state}</td>"
            f"<td>{escape(_design_text(current.get('design') if current else None))}</td>"
            f"<td>{escape(str(c.get('host')))}</td></tr>"
        )
    return (
        f"<h2>study {escape(str(entry['name']))} (this run is cell {escape(str(entry['cell']))})</h2>"
        "<table><tr><th>cell</th><th>completed</th><th>failed</th><th>share</th><th>in progress</th>"
        f"<th>its design</th><th>host</th></tr>{''.join(rows)}</table>"
    )


def fragments(name: str, view: RunView, query: str = "") -> dict[str, str]:
    """Every live fragment of a run's page by its element id."""
    return {
        "progress": progress(view.status),
        "chart": chart(view.trials, view.status.get("reward_unit")),
        "tree": tree(view.tree, view.running, view.tree_tick),
        "latest": latest(view.latest),
        "failures": failures(view),
        "files": files(name, view.files, query),
        "figures": figures(name, view.figures, query),
        "study": study(view.status, view.trials),
    }


def controls(name: str, token: str | None, query: str = "") -> str:
    """The two stop buttons, each a POST form that carries the token; without the token, a line saying why not."""
    if token is None:
        return "<p><i>Read-only: the controls need the dashboard's token (open the page with ?token=...).</i></p>"
    action = f"/run/{quote(name)}/stop{escape(query)}"
    hidden = f"<input type='hidden' name='token' value='{escape(token)}'>"
    return (
        f"<form method='post' action='{action}' style='display:inline'>{hidden}"
        "<input type='hidden' name='after_trial' value='1'>"
        "<button id='stop-after-trial' type='submit'>stop after this trial</button></form> "
        f"<form method='post' action='{action}' style='display:inline'>{hidden}"
        "<button id='stop-now' type='submit'>stop (finish the running skill)</button></form>"
    )


def run_page(name: str, view: RunView, token: str | None, query: str, notice: str | None) -> str:
    """A run's whole page: the fragments as they are now, then kept up to date by the stream."""
    parts = fragments(name, view, query)
    body = (
        f"<p><a href='/{escape(query)}'>all runs</a></p><h1>{escape(name)}</h1>"
        + (f"<p class='notice' id='notice'>{escape(notice)}</p>" if notice else "")
        + controls(name, token, query)
        + f"<div id='progress'>{parts['progress']}</div>"
        + "<div class='grid'><div>"
        + f"<h2>reward</h2><div id='chart'>{parts['chart']}</div>"
        + f"<h2>faults and failures</h2><div id='failures'>{parts['failures']}</div>"
        + f"<h2>saved files</h2><div id='files'>{parts['files']}</div>"
        + f"<div id='study'>{parts['study']}</div>"
        + f"<h2>the report's figures</h2><div id='figures'>{parts['figures']}</div>"
        + f"</div><div><h2>tree</h2><div id='tree'>{parts['tree']}</div></div></div>"
        + f"<h2>latest tick-log lines</h2><div id='latest'>{parts['latest']}</div>"
        + f"<h2>looking back</h2>{look_back(name, query)}"
    )
    return page(f"{name}: paperbot", body, events_url=f"/run/{quote(name)}/events{query}")


def look_back(name: str, query: str = "") -> str:
    """Two GET forms: the tree at any tick (or a trial's end) and the tick log with ``paperbot log``'s filters."""
    token = ""
    if query:
        token = f"<input type='hidden' name='token' value='{escape(query.removeprefix('?token='))}'>"
    return (
        f"<form method='get' action='/run/{quote(name)}/tree'>{token}the tree at tick "
        "<input name='tick' size='7'> or at the end of trial <input name='trial' size='4'> "
        "<button type='submit'>show</button></form>"
        f"<form method='get' action='/run/{quote(name)}/log'>{token}the tick log: trial "
        "<input name='trial' size='4'> tick <input name='tick' size='7'> node <input name='node' size='16'> "
        "status <input name='status' size='10' placeholder='FAILURE'> "
        "<label><input type='checkbox' name='failures' value='1'> failures only</label> "
        "<button type='submit'>show</button></form>"
    )


def sub_page(name: str, title: str, body: str, query: str = "") -> str:
    """A page under a run's (the tree at a tick, a log query), with the way back."""
    return page(
        f"{name}: {title}",
        f"<p><a href='/run/{quote(name)}{escape(query)}'>back to {escape(name)}</a></p>"
        f"<h1>{escape(name)}: {escape(title)}</h1>{body}",
    )
