"""Export a run's tick log as a BehaviorTree.CPP 4 FileLogger2 file (``.btlog``), which Groot2 replays.

``paperbot log RUN_DIR --export run.btlog`` calls :func:`export_btlog`: the run's tree and every
status change of its tick log are written in the binary format of BT.CPP's ``FileLogger2``, so
that a night's run can be opened in Groot2 and scrubbed through, node by node.

The format, as BT.CPP 4 writes it (BehaviorTree.CPP at commit 879522c7, read from
``src/loggers/bt_file_logger_v2.cpp``: ``FileLogger2::FileLogger2``, ``FileLogger2::callback`` and
``FileLogger2::writerLoop``; ``include/behaviortree_cpp/loggers/bt_file_logger_v2.h``:
``FileLogger2::Transition``)::

    offset      size  field
    0           18    "BTCPP4-FileLogger2" (ASCII, no terminator; ``file_stream << "..."``)
    18          1     protocol version, uint8 = 1 (``file_stream << uint8_t(1)``: one raw byte)
    19          4     N, the byte length of the tree XML: int32, little-endian
                      (``flatbuffers::WriteScalar``, which always writes little-endian)
    23          N     the tree XML (UTF-8), ``WriteTreeToXML(tree, add_metadata=true,
                      add_builtin_models=true)``; no terminator
    23+N        8     the first timestamp: int64 microseconds since the Unix epoch, little-endian
                      (``WriteScalar``); BT.CPP takes it when the logger is created
    31+N        9*k   the transitions, 9 bytes each, in the order they happened:
                        6 bytes  time since the first timestamp, microseconds: the low 6 bytes
                                 of a uint64 (``memcpy(buf, &timestamp_usec, 6)``)
                        2 bytes  the node's UID, uint16 (``memcpy(buf + 6, &node_uid, 2)``)
                        1 byte   the node's new status, the low byte of ``NodeStatus``
                      these are ``memcpy``'d from host integers, i.e. in the host's byte order:
                      little-endian on every platform BT.CPP and Groot2 run on, which is what is
                      written here. Only the new status is stored, not the previous one.

``NodeStatus`` (``include/behaviortree_cpp/basic_types.h``): IDLE 0, RUNNING 1, SUCCESS 2,
FAILURE 3, SKIPPED 4. py_trees' INVALID (a node not ticked yet, or halted) is BT.CPP's IDLE;
FileLogger2 calls ``enableTransitionToIdle(true)``, so BT.CPP logs the transitions to IDLE too,
as the tick log does for INVALID.

The tree XML (``src/xml_parsing.cpp``: ``WriteTreeToXML`` and ``addTreeToXML``). BT.CPP does not
write the tree file back: it writes the *instantiated* tree. ``<root BTCPP_format="4">`` (no
``main_tree_to_execute``) holds one ``<BehaviorTree ID=... _fullpath=...>`` per subtree
*instance*, in the order they were instantiated (``Tree::subtrees``), the main tree first with
``_fullpath=""``. Each holds its instance's nodes; a ``<SubTree>`` node is written in place, with
no children (``ID``, ``_fullpath`` = its path, ``_uid``, then its remappings), and the nodes of the
subtree it instantiates are in that instance's own ``<BehaviorTree>`` element, whose ``_fullpath``
is the SubTree's path. Every other node is written as ``<RegistrationName name=... _uid=...>``
followed by its ports (the element's port attributes; pre/post conditions too). Then
``<TreeNodesModel>``, models sorted by ID.

UIDs (``src/xml_parsing.cpp``: ``createNodeFromXML``, ``config.uid = output_tree.getUID()``;
``src/bt_factory.cpp``: ``Tree::getUID`` returns ``++uid_counter_``): 1, 2, 3... in the order
``recursivelyCreateSubtree`` creates the nodes, a depth-first pre-order walk from the main tree's
root in which a SubTree node gets its UID and then the whole subtree it instantiates is created
(its nodes numbered) before the SubTree's next sibling. Paths (``config.path``): a node's path is
its subtree instance's path, ``/``, its ``name`` (``::UID`` appended when the name equals its
type); an instance's path is its parent instance's path, ``/``, the SubTree's ``name``.

Where this export differs from what a BT.CPP program would write, and why:

- ``<TreeNodesModel>`` holds the models the tree file declares (its custom nodes, validated
  against the skills by the loader), not BT.CPP's built-in ones (``add_builtin_models`` writes
  the ~45 built-in models of a BT.CPP factory, which this Python package does not have; Groot2
  ships them). SubTree models of the file are left out, as BT.CPP's factory manifests do.
- Port attributes are written in the file's order (BT.CPP's come from an ``unordered_map``),
  then, as ``createNodeFromXML`` adds them, the model's ``default=`` of each port left out.
- A SubTree node has no py_trees behaviour (py_trees' parser only adds its name to the path), so
  it never appears in the tick log: it has a UID, but no transitions, and shows idle in Groot2.

What is exported, and the time rule:

- The transitions are the ``"event": "status"`` lines of ``ticks.jsonl``, every one, in file
  order; other lines (``run_started``, ``signal``, ``run_ended``...) are not transitions. Each
  line's ``node`` is the py_trees name of the node, its dotted path of ``name`` attributes in which
  a SubTree contributes its ``name`` (:mod:`trees.loader`), mapped here to the BT.CPP UID of the
  same node; a name not in the tree is an error.
- The clock of a session is the cell's (``sim_time``, simulated seconds) when its first status
  line has one, else ``wall`` (Unix seconds); each is taken in whole microseconds (rounded).
- Times are made monotone over the whole file: within a session a transition's time is the
  session's start plus its clock's advance since the session's first status line, and never less
  than the transition before (a clock stepped back holds the time; counted in
  :attr:`BtlogExport.clock_steps_back`). The first session starts at 0; each later session
  starts at the last time of the session before (the pause between sessions is left out, and a
  simulated clock that restarts or steps back when a run is resumed cannot go back in time).
- The first timestamp (the header's) is the ``wall`` time of the first status line; with no
  status line, that of the log's first line (an empty log: its modification time). On the
  simulated cell the transitions' times are simulated seconds after it, so the absolute times
  Groot2 shows are the run's wall-clock start plus simulated time.

The log is read as a stream (:func:`cell.runtime.ticklog_reader.read_tick_log`), one line at a
time, and the file is written to a temporary file beside ``out_path`` and renamed, so an export
that fails leaves no half-written file.
"""

from __future__ import annotations

import json
import os
import struct
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from cell.runtime.rundir import RunDirectory, file_sha256
from cell.runtime.ticklog_reader import read_tick_log
from trees.errors import TreeError
from trees.loader import load_tree
from trees.registry import skill_nodes

__all__ = [
    "MAGIC",
    "NODE_STATUS",
    "PROTOCOL",
    "BtcppNode",
    "BtcppTree",
    "BtlogExport",
    "BtlogExportError",
    "btcpp_tree",
    "export_btlog",
]

MAGIC = b"BTCPP4-FileLogger2"
"""The first bytes of a FileLogger2 file."""
PROTOCOL = 1
"""The protocol byte that follows :data:`MAGIC`."""
NODE_STATUS: Mapping[str, int] = {
    "INVALID": 0,
    "IDLE": 0,
    "RUNNING": 1,
    "SUCCESS": 2,
    "FAILURE": 3,
    "SKIPPED": 4,
}
"""py_trees status name (and BT.CPP's own names) -> BT.CPP ``NodeStatus`` number."""

MAX_UID = 0xFFFF
"""A UID is a uint16 in a transition."""
MAX_OFFSET_US = (1 << 48) - 1
"""A transition's time is 6 bytes of microseconds (about 8.9 years)."""

_TRANSITION = struct.Struct("<IHHB")  # time low 32 bits, time high 16 bits, uid, status: 9 bytes
_SUBTREE_TAG = "SubTree"
_PRE_POST_CONDITIONS = frozenset(
    {"_failureIf", "_successIf", "_skipIf", "_while", "_onHalted", "_onFailure", "_onSuccess", "_post"}
)
_RESERVED = frozenset({"name", "ID", "_autoremap"})
_FORBIDDEN_IN_PORT_NAMES = frozenset(" \t\n\r<>&\"'/\\:*?|.")


class BtlogExportError(ValueError):
    """A run whose tick log cannot be exported; the one-line message names the file and what is wrong."""


@dataclass(frozen=True)
class BtlogExport:
    """What :func:`export_btlog` wrote: enough for the CLI's one-line summary.

    Attributes:
        path: the .btlog file written.
        nodes: nodes of the BT.CPP tree (UIDs 1..nodes), SubTree nodes included.
        transitions: 9-byte transitions written (the log's status lines).
        sessions: sessions whose status lines were exported.
        clock: ``"sim_time"`` or ``"wall"`` (every session's), ``"mixed"`` (sessions on different
            clocks), ``"none"`` (no transition).
        duration_s: the time of the last transition after the first, seconds (after the time rule).
        first_timestamp_us: the header's first timestamp, microseconds since the Unix epoch.
        clock_steps_back: transitions whose clock was behind the one before in their session.
        bytes: the size of the file.
    """

    path: Path
    nodes: int
    transitions: int
    sessions: int
    clock: str
    duration_s: float
    first_timestamp_us: int
    clock_steps_back: int
    bytes: int

    def summary(self) -> str:
        """One line for the CLI: what was written, of how much, over how long."""
        clock = {"sim_time": "simulated time", "wall": "wall time"}.get(self.clock, "mixed clocks")
        sessions = f"{self.sessions} session{'s' if self.sessions != 1 else ''}"
        return (
            f"{self.path}: {self.transitions} transitions of {self.nodes} nodes, {sessions}, "
            f"{_duration(self.duration_s)} of {clock} ({self.bytes} bytes; open it in Groot2)"
        )


def _duration(seconds: float) -> str:
    whole = int(seconds)
    hours, rest = divmod(whole, 3600)
    minutes, secs = divmod(rest, 60)
    if hours:
        return f"{hours}h{minutes:02d}m{secs:02d}s"
    if minutes:
        return f"{minutes}m{secs:02d}s"
    return f"{seconds:.1f}s"


@dataclass(frozen=True)
class BtcppNode:
    """One node of the tree as BT.CPP instantiates it.

    Attributes:
        uid: BT.CPP's UID (1-based, creation order).
        registration: the node's registration name (its XML tag; ``SubTree`` for a SubTree).
        name: its ``name`` attribute (a SubTree's instance name).
        fullpath: BT.CPP's ``config.path`` (``build/fold_left_wing``).
        log_path: the py_trees name the tick log uses for it, None for a SubTree (not a behaviour).
    """

    uid: int
    registration: str
    name: str
    fullpath: str
    log_path: str | None


@dataclass(frozen=True)
class BtcppTree:
    """A tree file instantiated the way BT.CPP does it: its nodes, their UIDs and the XML FileLogger2 writes."""

    xml: str
    nodes: tuple[BtcppNode, ...]
    uid_of: Mapping[str, int]
    """py_trees name (the tick log's ``node``) -> UID."""
    by_instance: tuple[int, ...] = ()
    """Every UID, subtree instance by instance in the order they were instantiated (``Tree::subtrees``),
    each instance's nodes in creation order, a SubTree node in its parent's instance: the order of
    ``subtree->nodes`` over ``tree.subtrees``, in which BT.CPP's ``Groot2Publisher`` lays out its
    status buffer (:mod:`cell.runtime.groot2_publisher`)."""


def btcpp_tree(tree_file: Path, registry: Mapping[str, type] | None = None) -> BtcppTree:
    """Instantiate a BT.CPP 4 tree file as BT.CPP would and write its FileLogger2 XML.

    The file is first loaded with :func:`trees.loader.load_tree` over ``registry`` (default: the
    cell's skills, :func:`trees.registry.skill_nodes`, as a run loads it): the same validation and
    the same node names as a run. The names derived here are checked against the loaded tree's, so
    that the UIDs are given to exactly the behaviours the tick log names.

    Raises:
        BtlogExportError: the file cannot be read, is not a valid tree, or yields names that differ
            from py_trees'.
    """
    try:
        loaded = load_tree(tree_file, skill_nodes() if registry is None else registry)
    except TreeError as exc:
        raise BtlogExportError(f"cannot read the run's tree: {exc}") from None
    except OSError as exc:
        raise BtlogExportError(f"{tree_file}: cannot read the run's tree: {exc.strerror or exc}") from None
    try:
        source = ET.parse(tree_file).getroot()  # the loader has read and validated it
    except (OSError, ET.ParseError) as exc:
        raise BtlogExportError(f"{tree_file}: cannot read the run's tree: {exc}") from None
    builder = _Instantiation(source)
    builder.run()
    py_names = sorted(node.name for node in loaded.iterate())
    ours = sorted(node.log_path for node in builder.nodes if node.log_path is not None)
    if py_names != ours:
        differ = sorted(set(py_names) ^ set(ours)) or [f"{len(ours)} names against {len(py_names)}"]
        raise BtlogExportError(
            f"{tree_file}: the BT.CPP instantiation's node names differ from py_trees' ({differ[0]!r}); "
            "cannot map the tick log's names to UIDs"
        )
    if len(builder.nodes) > MAX_UID:
        raise BtlogExportError(
            f"{tree_file}: {len(builder.nodes)} nodes; a .btlog transition holds a 16-bit UID (at most {MAX_UID})"
        )
    uid_of = {node.log_path: node.uid for node in builder.nodes if node.log_path is not None}
    by_instance = tuple(uid for members in builder.members for uid in members)
    return BtcppTree(xml=builder.xml(), nodes=tuple(builder.nodes), uid_of=uid_of, by_instance=by_instance)


def _is_port_name(name: str) -> bool:
    """BT.CPP's ``IsAllowedPortName``: starts with a letter, no forbidden character, not reserved."""
    return (
        bool(name)
        and name[0].isascii()
        and name[0].isalpha()
        and not (set(name) & _FORBIDDEN_IN_PORT_NAMES)
        and name not in _RESERVED
        and name not in _PRE_POST_CONDITIONS
    )


class _Instantiation:
    """``XMLParser::instantiateTree`` and ``addTreeToXML`` over the parsed file (see the module docstring)."""

    def __init__(self, source: ET.Element) -> None:
        self.source = source
        self.trees = {tree.get("ID", ""): tree for tree in source.findall("BehaviorTree")}
        self.models = [entry for model in source.findall("TreeNodesModel") for entry in model]
        self.model_of = {entry.get("ID"): entry for entry in self.models if entry.tag != _SUBTREE_TAG}
        self.nodes: list[BtcppNode] = []
        self.out = ET.Element("root", {"BTCPP_format": "4"})
        self._instances: list[ET.Element] = []
        self.members: list[list[int]] = []  #: each instance's UIDs, instances in instantiation order

    def run(self) -> None:
        main = self.source.get("main_tree_to_execute") or next(iter(self.trees))
        self._instantiate(main, instance_path="", log_prefix="")

    def _instantiate(self, tree_id: str, instance_path: str, log_prefix: str) -> None:
        """``recursivelyCreateSubtree``: a new instance element, then its nodes from its root."""
        instance = ET.SubElement(self.out, "BehaviorTree", {"ID": tree_id, "_fullpath": instance_path})
        self._instances.append(instance)
        members: list[int] = []
        self.members.append(members)
        root_element = next(iter(self.trees[tree_id]))
        prefix = f"{instance_path}/" if instance_path else ""
        self._create(root_element, instance, prefix, instance_path, log_prefix, members)

    def _create(
        self,
        element: ET.Element,
        parent: ET.Element,
        prefix: str,
        instance_path: str,
        log_prefix: str,
        members: list[int],
    ) -> None:
        """``createNodeFromXML`` and the recursion of ``recursiveStep``: pre-order, subtrees in place."""
        uid = len(self.nodes) + 1
        members.append(uid)
        tag = element.tag
        is_subtree = tag == _SUBTREE_TAG
        type_id = element.get("ID", "") if is_subtree else tag
        name = element.get("name") or type_id
        fullpath = prefix + name + (f"::{uid}" if name == type_id else "")
        log_name = f"{log_prefix}.{name}" if log_prefix else name
        self.nodes.append(
            BtcppNode(
                uid=uid,
                registration=tag,
                name=name,
                fullpath=fullpath,
                log_path=None if is_subtree else log_name,
            )
        )
        if is_subtree:
            attributes = {"ID": type_id, "_fullpath": fullpath, "_uid": str(uid)}
            attributes.update((k, v) for k, v in element.attrib.items() if _is_port_name(k))
            ET.SubElement(parent, tag, attributes)
            subtree_path = (f"{instance_path}/" if instance_path else "") + (
                element.get("name") or f"{type_id}::{uid}"
            )
            # py_trees: the SubTree is no behaviour; its name prefixes the subtree's names
            self._instantiate(type_id, subtree_path, log_name)
            return
        attributes = {"name": name, "_uid": str(uid)}
        ports = {k: v for k, v in element.attrib.items() if _is_port_name(k)}
        ports.update(self._defaults(tag, ports))
        attributes.update(ports)
        attributes.update((k, v) for k, v in element.attrib.items() if k in _PRE_POST_CONDITIONS)
        out = ET.SubElement(parent, tag, attributes)
        for child in element:
            self._create(child, out, prefix, instance_path, log_name, members)

    def _defaults(self, tag: str, given: Mapping[str, str]) -> dict[str, str]:
        """The model's defaults for ports the element leaves out, as ``createNodeFromXML`` adds them."""
        model = self.model_of.get(tag)
        if model is None:
            return {}
        defaults = {}
        for port in model:
            name, default = port.get("name"), port.get("default")
            if not name or not default or name in given:
                continue
            is_pointer = default.startswith("{") and default.endswith("}")
            if port.tag in ("input_port", "inout_port") or (port.tag == "output_port" and is_pointer):
                defaults[name] = default
        return defaults

    def xml(self) -> str:
        """The XML as tinyxml2's ``XMLPrinter`` prints it: 4-space indents, one element a line."""
        models = ET.SubElement(self.out, "TreeNodesModel")
        for entry in sorted(
            (e for e in self.models if e.tag != _SUBTREE_TAG), key=lambda e: e.get("ID", "").encode()
        ):
            models.append(entry)
        lines: list[str] = []
        _print_element(self.out, 0, lines)
        return "".join(lines)


def _escape(text: str, attribute: bool) -> str:
    text = text.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")
    return text.replace('"', "&quot;").replace("'", "&apos;") if attribute else text


def _print_element(element: ET.Element, depth: int, lines: list[str]) -> None:
    indent = "    " * depth
    attributes = "".join(f' {k}="{_escape(v, True)}"' for k, v in element.attrib.items())
    children = list(element)
    text = (element.text or "").strip()
    if not children and not text:
        lines.append(f"{indent}<{element.tag}{attributes}/>\n")
    elif not children:
        lines.append(f"{indent}<{element.tag}{attributes}>{_escape(text, False)}</{element.tag}>\n")
    else:
        lines.append(f"{indent}<{element.tag}{attributes}>\n")
        for child in children:
            _print_element(child, depth + 1, lines)
        lines.append(f"{indent}</{element.tag}>\n")


def _tree_file(run: RunDirectory) -> Path:
    """The run's own copy of its tree (older runs: the path run.json names), checked unchanged."""
    try:
        config = run.read()
    except (OSError, json.JSONDecodeError) as exc:
        raise BtlogExportError(f"{run.run_file}: unreadable: {exc}") from None
    tree_file = run.path / str(config.get("tree_file") or run.tree_copy.name)
    if not tree_file.is_file():
        raise BtlogExportError(f"{tree_file}: the run's tree is missing; cannot export its tick log")
    expected = config.get("tree_sha256")
    try:
        changed = bool(expected) and file_sha256(tree_file) != expected
    except OSError as exc:
        raise BtlogExportError(f"{tree_file}: cannot read the run's tree: {exc.strerror or exc}") from None
    if changed:
        raise BtlogExportError(
            f"{tree_file}: changed since the run started (sha256 differs): its nodes may not be the ones logged"
        )
    return tree_file


class _Clock:
    """The time rule of the module docstring: monotone microseconds since the first transition."""

    def __init__(self, log_file: Path) -> None:
        self.log_file = log_file
        self.session: object = _UNSET
        self.kinds: set[str] = set()
        self.sessions = 0
        self.kind = ""
        self.session_first = 0
        self.session_base = 0
        self.last = 0
        self.steps_back = 0

    def offset(self, record: Mapping[str, Any], where: str) -> int:
        """The time of a status line, microseconds after the first transition."""
        session = record.get("session")
        if self.sessions == 0 or session != self.session:
            self.session = session
            self.sessions += 1
            self.kind = "sim_time" if record.get("sim_time") is not None else "wall"
            self.kinds.add(self.kind)
            self.session_first = self._read(record, where)
            self.session_base = self.last
        offset = self.session_base + self._read(record, where) - self.session_first
        if offset < self.last:
            self.steps_back += 1
            offset = self.last
        if offset > MAX_OFFSET_US:
            raise BtlogExportError(
                f"{self.log_file}: {where}: {offset / 1e6:.0f} s after the first transition; a .btlog "
                f"holds at most {MAX_OFFSET_US / 1e6:.0f} s (6 bytes of microseconds)"
            )
        self.last = offset
        return offset

    def _read(self, record: Mapping[str, Any], where: str) -> int:
        value = record.get(self.kind)
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise BtlogExportError(
                f"{self.log_file}: {where}: no '{self.kind}' time (the clock of its session)"
            )
        return round(value * 1_000_000)

    @property
    def name(self) -> str:
        """``sim_time`` or ``wall`` when every session used it, ``mixed`` otherwise, ``none`` with no transition."""
        if len(self.kinds) == 1:
            return next(iter(self.kinds))
        return "mixed" if self.kinds else "none"


_UNSET = object()


def _wall_us(record: Mapping[str, Any]) -> int | None:
    wall = record.get("wall")
    if isinstance(wall, bool) or not isinstance(wall, int | float):
        return None
    return round(wall * 1_000_000)


def export_btlog(run: RunDirectory, out_path: Path) -> BtlogExport:
    """Write ``run``'s tree and tick log to ``out_path`` as a BT.CPP 4 FileLogger2 file for Groot2.

    See the module docstring for the format, the UIDs and the time rule. The log is read once, as
    a stream; the file appears at ``out_path`` only when complete (written beside it, then renamed).

    Raises:
        BtlogExportError: ``out_path`` does not end in ``.btlog`` (Groot2 and BT.CPP require it); the
            run has no tick log; its tree is missing, changed or unreadable; a status line names a
            node not in the tree, a status BT.CPP has not got, or no time.
    """
    out_path = Path(out_path)
    if out_path.suffix != ".btlog":
        raise BtlogExportError(f"{out_path}: a FileLogger2 file must end in .btlog (Groot2 opens only those)")
    log_file = run.tick_log_file
    if not log_file.is_file():
        raise BtlogExportError(f"{log_file}: no tick log: the run has not ticked yet, nothing to export")
    tree_file = _tree_file(run)
    tree = btcpp_tree(tree_file)
    xml = tree.xml.encode("utf-8")
    out_dir = out_path.parent if str(out_path.parent) else Path(".")
    try:
        fd, tmp_name = tempfile.mkstemp(dir=out_dir, prefix=f".{out_path.name}.", suffix=".tmp")
    except OSError as exc:
        raise BtlogExportError(f"{out_path}: cannot be written: {exc.strerror or exc}") from None
    try:
        with os.fdopen(fd, "wb") as out:
            os.fchmod(out.fileno(), 0o644)  # not mkstemp's 0600: others open the export in Groot2
            out.write(MAGIC + bytes([PROTOCOL]) + struct.pack("<i", len(xml)) + xml)
            result = _write_transitions(out, log_file, tree_file, tree)
            out.flush()
            os.fsync(out.fileno())
        os.replace(tmp_name, out_path)
    except OSError as exc:  # a full disk, an unreadable log: one line, and no half-written file
        Path(tmp_name).unlink(missing_ok=True)
        raise BtlogExportError(f"{out_path}: export failed: {exc}") from None
    except BaseException:
        Path(tmp_name).unlink(missing_ok=True)
        raise
    transitions, sessions, clock, last_us, first_us, steps_back = result
    return BtlogExport(
        path=out_path,
        nodes=len(tree.nodes),
        transitions=transitions,
        sessions=sessions,
        clock=clock,
        duration_s=last_us / 1e6,
        first_timestamp_us=first_us,
        clock_steps_back=steps_back,
        bytes=out_path.stat().st_size,
    )


def _write_transitions(
    out: IO[bytes], log_file: Path, tree_file: Path, tree: BtcppTree
) -> tuple[int, int, str, int, int, int]:
    """Stream the log's status lines into ``out`` after its first timestamp.

    Returns (transitions, sessions, clock name, last offset us, first timestamp us, clock steps back).
    """
    clock = _Clock(log_file)
    first_us: int | None = None
    fallback_us: int | None = None
    transitions = 0
    pack = _TRANSITION.pack
    for record in read_tick_log(log_file):
        if fallback_us is None:
            fallback_us = _wall_us(record)
        if record.get("event") != "status":
            continue
        where = f"status line of tick {record.get('tick')}"
        node = record.get("node")
        uid = tree.uid_of.get(node) if isinstance(node, str) else None
        if uid is None:
            raise BtlogExportError(f"{log_file}: {where}: node {node!r} is not in the run's tree {tree_file}")
        to = record.get("to")
        status = NODE_STATUS.get(to) if isinstance(to, str) else None
        if status is None:
            raise BtlogExportError(
                f"{log_file}: {where}: status {to!r} of {node!r} is none of {', '.join(NODE_STATUS)}"
            )
        if first_us is None:
            first_us = _wall_us(record)
            if first_us is None:
                raise BtlogExportError(f"{log_file}: {where}: no 'wall' time")
            out.write(struct.pack("<q", first_us))
        offset = clock.offset(record, where)
        out.write(pack(offset & 0xFFFFFFFF, offset >> 32, uid, status))
        transitions += 1
    if first_us is None:  # no status line: the log's first line, else when the log was last written
        first_us = fallback_us if fallback_us is not None else round(log_file.stat().st_mtime * 1_000_000)
        out.write(struct.pack("<q", first_us))
    return transitions, clock.sessions, clock.name, clock.last, first_us, clock.steps_back
