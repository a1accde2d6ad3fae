"""The whole tree as it stood at one tick of a run, rebuilt from the tick log.

The tick log (:mod:`cell.runtime.ticklog`) holds every status change of every node, with its
feedback; replaying the changes of one session up to tick N gives each node's status and last
feedback message at the end of that tick. :func:`tree_at` does that for a tick, or for the
moment a trial ended (its last logged change), and :func:`render_tree` draws the result as a
unicode tree of node names, the running branch marked, for ``paperbot log --at-tick N``.

The tree's shape comes from the run's own copy of its tree file (``RUN_DIR/tree.xml``, the one
the run executed), so nodes that have not been ticked yet are shown too (status ``-``). A new
session (a resume) builds the tree afresh, so only the changes of the session that tick N
belongs to count; tick numbers go on across sessions, so a tick names one session.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

from cell.runtime.ticklog_reader import read_session_of_tick, read_tick_log

#: how each status is drawn (the symbols of py_trees' own unicode trees)
STATUS_MARKS = {"RUNNING": "*", "SUCCESS": "\u2713", "FAILURE": "\u2715", "INVALID": "-"}


_RETRY_RUNNING = re.compile(r"attempt (\d+) of (\S+) running")
"""A RetryUntilSuccessful's feedback while it runs (:class:`trees.builtins.RetryUntilSuccessful`)."""

_QUOTED_PATH = re.compile(r"'(?:[\w-]+\.)+([\w-]+)'")


def short_paths(text: str) -> str:
    """Feedback with each quoted dotted node path cut to the node's name (a Timeout names its child's path)."""
    return _QUOTED_PATH.sub(r"'\1'", text)


class TickNotInLog(LookupError):  # noqa: N818 - a lookup that found nothing, said in one line
    """The tick or trial asked for is not in the run's tick log."""


@dataclass
class NodeState:
    """One node of the tree at the tick: its place, kind, status and last feedback."""

    path: str  #: the dotted path of names the tick log uses
    name: str  #: the node's own name (the last part of the path)
    kind: str  #: its behaviour class (``Sequence``, ``Fold``...)
    children: list[NodeState] = field(default_factory=list)
    status: str = "INVALID"  #: the status it had at the end of the tick
    feedback: str = ""  #: its last feedback message in this session
    changed_at: int | None = None  #: the tick of its last status change in this session
    child_failures: int = (
        0  #: its children's changes to FAILURE since its own last change (a retry's attempts)
    )

    def current_feedback(self, tick: int) -> str:
        """The feedback as it stands at ``tick``, never an old message that reads as current.

        The log keeps a node's feedback at its status changes only, so a node RUNNING since an
        earlier tick still has that tick's message. A retry's is brought up to date from its
        child's failures since (``attempt 2 of 3 running``, where the log's message says attempt
        1); any other is shown as what it is: ``last feedback at tick N (M ticks earlier): ...``.
        """
        text = short_paths(self.feedback)
        if self.status != "RUNNING" or self.changed_at is None or self.changed_at >= tick:
            return text
        attempt = _RETRY_RUNNING.fullmatch(self.feedback)
        if attempt is not None and self.child_failures:
            now = int(attempt.group(1)) + self.child_failures
            failed = f"{self.child_failures} attempt{'s' if self.child_failures > 1 else ''} failed"
            return f"attempt {now} of {attempt.group(2)} running ({failed} since tick {self.changed_at})"
        return f"last feedback at tick {self.changed_at} ({tick - self.changed_at} ticks earlier): {text}"


@dataclass(frozen=True)
class TreeSnapshot:
    """The tree at the end of one tick of one session."""

    root: NodeState
    tick: int
    session: int
    trial: int | None  #: the trial the tick belongs to (None between trials)
    when: dict  #: the clocks of the tick's last change: ``wall`` and ``sim_time``

    def nodes(self) -> list[NodeState]:
        """Every node, parents before children."""
        out, stack = [], [self.root]
        while stack:
            node = stack.pop()
            out.append(node)
            stack.extend(reversed(node.children))
        return out

    def running_path(self) -> list[NodeState]:
        """The running branch, from the root to its deepest running node."""
        path, node = [], self.root
        while node.status == "RUNNING":
            path.append(node)
            running = [c for c in node.children if c.status == "RUNNING"]
            if not running:
                break
            node = running[0]
        return path


def tree_shape(tree_file: Path) -> NodeState:
    """The node tree of a tree file (names, kinds, children), every node not yet ticked.

    Read from the XML alone (:mod:`trees.outline`, whose paths and kinds are those the loader
    builds, as its tests prove), so no skill is imported and a long log opens quickly.
    """
    from trees.outline import OutlineNode, tree_outline

    def state_of(node: OutlineNode) -> NodeState:
        return NodeState(
            path=node.path, name=node.name, kind=node.kind, children=[state_of(c) for c in node.children]
        )

    return state_of(tree_outline(tree_file))


RECORDING_NODES = ("RecordTrial", "RecordFailedTrial")
"""The skills that record a trial's outcome in the store: the moment a trial ended is when one finished."""


def _end_of_trial(log: Path, trial: int) -> tuple[int, int]:
    """Where trial ``trial`` ended: its tick, and how many of that tick's changes lead up to it.

    A trial ends when its outcome is recorded (a :data:`RECORDING_NODES` node finishes for
    it); a trial that was never recorded (a stop caught it) ends at its last change to a status
    other than INVALID. Later changes of the same tick (the reset after the trial, the next
    trial's start, which carries the old trial's number until it proposes its design) are left
    out.
    """

    def ends(record: dict) -> int:  # 2: it recorded the trial, 1: a change to a real status, 0: neither
        if record.get("event") != "status" or record.get("trial") != trial or record.get("to") == "INVALID":
            return 0
        recorded = record.get("behaviour") in RECORDING_NODES and record.get("to") in ("SUCCESS", "FAILURE")
        return 2 if recorded else 1

    best = (0, -1)  # (kind, tick) of the end found so far
    for record in read_tick_log(log, trial=trial):
        kind = ends(record)
        if kind and kind >= best[0]:
            best = (kind, record["tick"])
    kind, tick = best
    if not kind:
        raise TickNotInLog(f"{log}: no status change of trial {trial} in the log")
    count = upto = 0
    for record in read_tick_log(log, tick=tick):
        if record.get("event") == "status":
            count += 1
            if ends(record) == kind:
                upto = count
    return tick, upto


def tree_at(tree_file: Path, log: Path, *, tick: int | None = None, trial: int | None = None) -> TreeSnapshot:
    """The tree at the end of ``tick``, or when ``trial`` ended (its last change); one of the two.

    Raises :class:`TickNotInLog` naming the log when the tick comes before the first change or
    after the last one, or the trial has no change in the log.
    """
    if (tick is None) == (trial is None):
        raise ValueError("give a tick or a trial")
    changes_in_tick: int | None = None  # all of the tick's changes, or (a trial's end) only the first n
    if tick is None:
        assert trial is not None
        tick, changes_in_tick = _end_of_trial(log, trial)
    shape = tree_shape(tree_file)
    by_path: dict[str, NodeState] = {}
    stack = [shape]
    while stack:
        node = stack.pop()
        by_path[node.path] = node
        stack.extend(node.children)

    session: int | None = None
    last: dict | None = None
    beyond = False  # the log goes on after the tick
    for record in read_session_of_tick(log, tick):
        if record.get("event") != "status":
            continue
        if record["tick"] > tick:
            beyond = True
            break
        if record["tick"] == tick and changes_in_tick is not None:
            if changes_in_tick == 0:
                beyond = True
                break
            changes_in_tick -= 1
        if record.get("session") != session:  # a new session builds its tree afresh
            session = record.get("session")
            for node in by_path.values():
                node.status, node.feedback, node.changed_at, node.child_failures = "INVALID", "", None, 0
        node = by_path.get(record["node"])
        if node is None:
            raise TickNotInLog(
                f"{log}: node {record['node']!r} of tick {record['tick']} is not in {tree_file}"
            )
        node.status, node.changed_at, node.child_failures = record["to"], record["tick"], 0
        if record.get("feedback"):
            node.feedback = record["feedback"]
        parent = by_path.get(record["node"].rpartition(".")[0])
        if parent is not None and record["to"] == "FAILURE":
            parent.child_failures += 1
        last = record
    if last is None:
        raise TickNotInLog(f"{log}: tick {tick} comes before the log's first status change")
    if last["tick"] < tick and not beyond:
        raise TickNotInLog(f"{log}: tick {tick} is after the log's last tick ({last['tick']})")
    return TreeSnapshot(
        root=shape,
        tick=tick,
        session=int(session or 0),
        trial=last.get("trial"),
        when={"wall": last.get("wall"), "sim_time": last.get("sim_time")},
    )


def render_tree(snapshot: TreeSnapshot, *, status: set[str] | None = None, color: bool = False) -> str:
    """A unicode tree of node names with each node's kind, status mark and last feedback.

    The running branch is marked ``>>`` (and bold, with ``color``). The log records a node's
    feedback when its status changes, so a node running since an earlier tick has the feedback
    of that tick: it is shown brought up to date, or as the last feedback with its age
    (:meth:`NodeState.current_feedback`). ``status`` keeps only
    nodes with those statuses, and the nodes above them, so the shape stays readable.
    """
    running = {id(n) for n in snapshot.running_path()}
    keep = None if not status else _keep(snapshot.root, status)
    lines: list[str] = []

    def style(text: str, node: NodeState) -> str:
        if not color:
            return text
        colour = {"RUNNING": "1;33", "SUCCESS": "32", "FAILURE": "1;31"}.get(node.status, "2")
        return f"\x1b[{colour}m{text}\x1b[0m"

    def draw(node: NodeState, prefix: str, connector: str) -> None:
        mark = STATUS_MARKS.get(node.status, "?")
        head = ">> " if id(node) in running else "   "
        text = f"{head}{prefix}{connector}[{mark}] {node.name}  ({node.kind})"
        if node.feedback and node.status != "INVALID":
            text += f"  {node.current_feedback(snapshot.tick)}"
        lines.append(style(text, node))
        children = [c for c in node.children if keep is None or id(c) in keep]
        child_prefix = prefix + (
            "    " if connector == "\u2514\u2500\u2500 " else "\u2502   " if connector else ""
        )
        for i, child in enumerate(children):
            draw(
                child,
                child_prefix,
                "\u2514\u2500\u2500 " if i == len(children) - 1 else "\u251c\u2500\u2500 ",
            )

    draw(snapshot.root, "", "")
    return "\n".join(lines)


def _keep(root: NodeState, status: set[str]) -> set[int]:
    """The ids of the nodes with one of ``status``, and of every node above one."""
    keep: set[int] = set()

    def visit(node: NodeState) -> bool:
        below = [visit(c) for c in node.children]
        if node.status in status or any(below):
            keep.add(id(node))
            return True
        return False

    visit(root)
    keep.add(id(root))
    return keep
