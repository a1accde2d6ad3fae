"""The .btlog export: real runs of the simulated cell, read back by a reader written from BT.CPP's FileLogger2.

The reader below (:func:`read_btlog`) is written from BehaviorTree.CPP's
``src/loggers/bt_file_logger_v2.cpp`` and shares no code with the writer: the 18-byte magic and a
protocol byte of 1, an int32 little-endian XML length, the XML, an int64 little-endian first
timestamp (microseconds since the epoch), then 9-byte transitions (6 bytes of microseconds since the
first timestamp, a uint16 UID, a uint8 NodeStatus), all little-endian.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import struct
import subprocess
import sys
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import pytest
from py_trees.common import Status
from py_trees.ports import PortInformation

from cell.runtime.btlog_export import BtlogExportError, btcpp_tree, export_btlog
from cell.runtime.rundir import RunDirectory, file_sha256
from cell.runtime.session import execute, plan_run
from skills.base import Skill
from tests.helpers import finished_run
from trees.loader import load_tree
from trees.registry import skill_nodes

# BT.CPP's NodeStatus (include/behaviortree_cpp/basic_types.h), from py_trees' status names
BT_STATUS = {"INVALID": 0, "RUNNING": 1, "SUCCESS": 2, "FAILURE": 3}
GRIPPER_FAULTS = "cut_fail=0.3,sheet_drop=0.2,loadcell_timeout=0.3"
AIRPLANE_FAULTS = "misfeed=0.2,fold_slip=0.2,holder_miss=0.2,camera_miss=0.2"


# -- an independent reader of the format -------------------------------------------------------


@dataclass
class Btlog:
    xml: str
    first_timestamp_us: int
    transitions: list[tuple[int, int, int]]  # (us since the first timestamp, uid, status)


def read_btlog(path: Path) -> Btlog:
    data = path.read_bytes()
    assert data[:18] == b"BTCPP4-FileLogger2", data[:18]
    assert data[18] == 1, "protocol byte"
    (size,) = struct.unpack_from("<i", data, 19)
    assert 0 < size <= len(data) - 31
    xml = data[23 : 23 + size].decode("utf-8")
    (first,) = struct.unpack_from("<q", data, 23 + size)
    body = data[31 + size :]
    assert len(body) % 9 == 0, f"{len(body)} bytes of transitions is not a whole number of 9-byte records"
    transitions = []
    for at in range(0, len(body), 9):
        record = body[at : at + 9]
        time_us = int.from_bytes(record[0:6], "little")
        uid = int.from_bytes(record[6:8], "little")
        transitions.append((time_us, uid, record[8]))
    return Btlog(xml=xml, first_timestamp_us=first, transitions=transitions)


def nodes_of_xml(xml: str) -> dict[int, tuple[str, ET.Element]]:
    """{uid: (py_trees name, element)} from the exported XML, walking it the way BT.CPP instantiates it.

    Also checks the creation order: a pre-order walk from the main tree, where the k-th SubTree met
    continues into the k-th subtree instance (the <BehaviorTree> after the main one), meets the
    UIDs 1, 2, 3... in that order.
    """
    root = ET.fromstring(xml)
    assert root.tag == "root" and root.get("BTCPP_format") == "4"
    instances = root.findall("BehaviorTree")
    assert instances[0].get("_fullpath") == "", "the main tree is written first"
    assert root.find("TreeNodesModel") is not None
    every_node = [e for tree in instances for e in tree.iter() if e is not tree]
    uids = [int(e.get("_uid")) for e in every_node]
    assert len(uids) == len(set(uids)), "duplicate _uid"
    assert sorted(uids) == list(range(1, len(uids) + 1))
    found: dict[int, tuple[str, ET.Element]] = {}
    order: list[int] = []
    next_instance = iter(instances[1:])

    def walk(element: ET.Element, prefix: str) -> None:
        uid = int(element.get("_uid"))
        order.append(uid)
        if element.tag == "SubTree":
            assert len(element) == 0, "a SubTree is written without its nodes"
            instance = next(next_instance)
            assert instance.get("ID") == element.get("ID")
            name = instance.get("_fullpath").split("/")[-1]
            assert element.get("_fullpath").split("::")[0].endswith(name)
            found[uid] = (f"{prefix}.{name}" if prefix else name, element)
            (subtree_root,) = list(instance)
            walk(subtree_root, found[uid][0])
            return
        name = f"{prefix}.{element.get('name')}" if prefix else element.get("name")
        found[uid] = (name, element)
        for child in element:
            walk(child, name)

    (main_root,) = list(instances[0])
    walk(main_root, "")
    assert next(next_instance, None) is None, "every subtree instance is reached"
    assert order == list(range(1, len(order) + 1)), "UIDs in BT.CPP's creation order"
    assert len(order) == len(every_node)
    return found


def status_lines(run_dir: Path) -> list[dict]:
    lines = []
    for raw in (run_dir / "ticks.jsonl").read_bytes().splitlines():
        record = json.loads(raw)
        if record["event"] == "status":
            lines.append(record)
    return lines


def check_export(run_dir: Path, out: Path) -> tuple[Btlog, list[dict]]:
    """Export ``run_dir`` and check the file against its tree and its tick log, line by line."""
    result = export_btlog(RunDirectory.open(run_dir), out)
    log = read_btlog(out)
    lines = status_lines(run_dir)
    nodes = nodes_of_xml(log.xml)
    uid_of = {name: uid for uid, (name, element) in nodes.items() if element.tag != "SubTree"}
    loaded = load_tree(run_dir / "tree.xml", skill_nodes())
    assert set(uid_of) == {node.name for node in loaded.iterate()}, "the XML's nodes are the run's behaviours"
    # the exported tree is the run's tree: same nodes, same attributes, _uid added
    source = ET.parse(run_dir / "tree.xml").getroot()
    source_nodes = {
        e.get("name") for tree in source.findall("BehaviorTree") for e in tree.iter() if e is not tree
    }
    for name, element in nodes.values():
        if element.tag != "SubTree":
            assert element.get("name") == name.split(".")[-1] and element.get("name") in source_nodes

    assert result.path == out and result.bytes == out.stat().st_size
    assert result.nodes == len(nodes) and result.transitions == len(lines) == len(log.transitions)
    assert result.sessions == len({line["session"] for line in lines})
    assert str(result.transitions) in result.summary() and "\n" not in result.summary()
    for line, (_, uid, status) in zip(lines, log.transitions, strict=True):
        assert nodes[uid][0] == line["node"], (line, uid)
        assert status == BT_STATUS[line["to"]], line

    # times: the rule of the exporter's docstring, computed here from the log's own clocks
    times = [time_us for time_us, _, _ in log.transitions]
    assert times[0] == 0 and times == sorted(times)
    assert abs(log.first_timestamp_us - lines[0]["wall"] * 1e6) <= 1
    expected: list[float] = []
    for i, line in enumerate(lines):
        if i == 0 or line["session"] != lines[i - 1]["session"]:
            clock = "sim_time" if line["sim_time"] is not None else "wall"
            base, first = (expected[-1] if expected else 0.0), line[clock]
        at = base + (line[clock] - first) * 1e6
        expected.append(max(at, expected[-1]) if expected else at)
    worst = max(abs(t - e) for t, e in zip(times, expected, strict=True))
    # the exporter counts whole microseconds: each line's time and its session's first are rounded
    # (half a microsecond each, plus the float's own spacing at epoch seconds, 0.24 us), and a
    # session starts from where the one before ended, so the error may grow by one per session
    sessions = len({line["session"] for line in lines})
    assert worst <= sessions + 1, f"times differ from the log's clock by up to {worst} us"
    return log, lines


# -- real runs ---------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def gripper_run(tmp_path_factory) -> Path:
    run, outcome = finished_run(
        tmp_path_factory.mktemp("btlog") / "gripper", "gripper", 2, faults=GRIPPER_FAULTS
    )
    assert outcome.state == "completed" and sum(outcome.faults.values()) >= 3, outcome
    return run.path


@pytest.fixture(scope="module")
def airplane_run(tmp_path_factory) -> Path:
    run, outcome = finished_run(
        tmp_path_factory.mktemp("btlog") / "airplane", "airplane", 2, faults=AIRPLANE_FAULTS
    )
    assert outcome.state == "completed" and sum(outcome.faults.values()) >= 3, outcome
    return run.path


@pytest.fixture(scope="module")
def resumed_run(tmp_path_factory) -> Path:
    """Four airplane trials, stopped by SIGINT after two and resumed: two sessions in one log."""
    run = plan_run(
        "airplane",
        trials=4,
        optimizer="random",
        seed=2,
        faults="misfeed=0.2,fold_slip=0.1",
        run_dir=tmp_path_factory.mktemp("btlog") / "resumed",
    )
    stopped = {"at": 0}

    def on_tick(ctx, tick):
        if ctx.trials_recorded >= 2 and not stopped["at"]:
            stopped["at"] = tick
            os.kill(os.getpid(), signal.SIGINT)

    assert execute(run, on_tick=on_tick).state == "paused"
    assert execute(run).state == "completed"
    return run.path


def copy_run(run_dir: Path, to: Path) -> Path:
    shutil.copytree(run_dir, to, ignore=shutil.ignore_patterns("lock", "trials"))
    return to


def rewrite_log(run_dir: Path, change) -> None:
    """Apply ``change(record) -> record`` to every line of the log (its index is dropped: stale)."""
    log = run_dir / "ticks.jsonl"
    records = [change(json.loads(raw)) for raw in log.read_bytes().splitlines()]
    log.write_text("".join(json.dumps(r) + "\n" for r in records))
    (run_dir / "ticks.index.jsonl").unlink(missing_ok=True)


def test_a_gripper_run_with_recovered_faults_exports_every_transition(gripper_run, tmp_path):
    log, lines = check_export(gripper_run, tmp_path / "gripper.btlog")
    assert {"FAILURE", "SUCCESS", "RUNNING", "INVALID"} <= {line["to"] for line in lines}
    nodes = nodes_of_xml(log.xml)
    cut = "gripper_run.run_all_trials.trial_loop.one_trial.trial_or_record_failure.trial_steps."
    cut += (
        "build_attempts.build_or_recover.build.cut_place_pull.cut_retry.cut_or_discard.cut_timeout.cut_sheet"
    )
    (cut_uid,) = [uid for uid, (name, _) in nodes.items() if name == cut]
    assert nodes[cut_uid][1].tag == "Cut" and nodes[cut_uid][1].get("design") == "{design}"
    assert any(uid == cut_uid and status == BT_STATUS["FAILURE"] for _, uid, status in log.transitions)
    subtrees = [e for _, e in nodes.values() if e.tag == "SubTree"]
    assert [(e.get("ID"), e.get("_fullpath")) for e in subtrees] == [
        ("CutPlacePull", "build"),
        ("RecoverCell", "recover"),
    ]
    assert not any(uid == int(e.get("_uid")) for e in subtrees for _, uid, _ in log.transitions)
    models = [e.get("ID") for e in ET.fromstring(log.xml).find("TreeNodesModel")]
    assert models == sorted(models) and "Cut" in models


def test_an_airplane_run_exports_every_transition_on_the_simulated_clock(airplane_run, tmp_path):
    log, lines = check_export(airplane_run, tmp_path / "airplane.btlog")
    last_us, _, _ = log.transitions[-1]
    assert abs(last_us - (lines[-1]["sim_time"] - lines[0]["sim_time"]) * 1e6) <= 1
    assert export_btlog(RunDirectory.open(airplane_run), tmp_path / "again.btlog").clock == "sim_time"
    assert (tmp_path / "again.btlog").read_bytes() == (tmp_path / "airplane.btlog").read_bytes()


def test_paperbot_log_export_writes_the_file_and_says_what_is_in_it(airplane_run, tmp_path):
    target = tmp_path / "night.btlog"
    result = subprocess.run(
        [sys.executable, "-m", "cell.runtime.cli", "log", str(airplane_run), "--export", str(target)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 0, result.stderr
    log = read_btlog(target)
    assert result.stdout.startswith(f"{target}: {len(log.transitions)} transitions of ")
    assert len(log.transitions) == len(status_lines(airplane_run))
    refused = subprocess.run(
        [
            sys.executable,
            "-m",
            "cell.runtime.cli",
            "log",
            str(airplane_run),
            "--export",
            str(tmp_path / "x.log"),
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert (
        refused.returncode == 2 and refused.stderr.count("\n") == 1 and "must end in .btlog" in refused.stderr
    )


def test_a_resumed_run_continues_each_session_after_the_one_before(resumed_run, tmp_path):
    log, lines = check_export(resumed_run, tmp_path / "resumed.btlog")
    result = export_btlog(RunDirectory.open(resumed_run), tmp_path / "again.btlog")
    assert result.sessions == 2 == len({line["session"] for line in lines})
    assert result.duration_s == log.transitions[-1][0] / 1e6


def test_a_sim_clock_that_restarts_on_resume_stays_monotone(resumed_run, tmp_path):
    run_dir = copy_run(resumed_run, tmp_path / "restarted")
    first_of_second = next(line["sim_time"] for line in status_lines(resumed_run) if line["session"] == 1)

    def restart(record):
        if record.get("session") == 1 and record.get("sim_time") is not None:
            record["sim_time"] = round(record["sim_time"] - first_of_second, 3)  # from 0 again
        return record

    rewrite_log(run_dir, restart)
    lines = status_lines(run_dir)
    last_of_first = max(line["sim_time"] for line in lines if line["session"] == 0)
    assert next(line["sim_time"] for line in lines if line["session"] == 1) < last_of_first
    log, _ = check_export(run_dir, tmp_path / "restarted.btlog")
    assert log.transitions[-1][0] >= last_of_first * 1e6 - 1


def test_a_wall_clock_run_leaves_out_the_pause_and_holds_a_clock_stepped_back(resumed_run, tmp_path):
    run_dir = copy_run(resumed_run, tmp_path / "wall")
    overnight = 8 * 3600.0

    def on_the_wall_clock(record):
        if record.get("event") == "status":
            record["sim_time"] = None  # as a real cell logs it
        if record.get("session") == 1:
            record["wall"] += overnight  # resumed the next morning
        return record

    rewrite_log(run_dir, on_the_wall_clock)
    # one line of the first session with its wall clock set back half a second (an NTP step)
    lines = status_lines(run_dir)
    stepped = next(
        i
        for i in range(len(lines) // 4, len(lines))
        if lines[i]["session"] == lines[i - 1]["session"] == 0 and lines[i]["wall"] > lines[i - 1]["wall"]
    )
    seen = {"status": -1}

    def step_back(record):
        if record.get("event") == "status":
            seen["status"] += 1
            if seen["status"] == stepped:
                record["wall"] = lines[stepped - 1]["wall"] - 0.5
        return record

    rewrite_log(run_dir, step_back)
    log, lines = check_export(run_dir, tmp_path / "wall.btlog")
    result = export_btlog(RunDirectory.open(run_dir), tmp_path / "again.btlog")
    assert result.clock == "wall" and result.clock_steps_back == 1
    span = lines[-1]["wall"] - lines[0]["wall"]
    assert span > overnight and log.transitions[-1][0] / 1e6 < span - overnight + 1, "the pause is left out"


# -- the tree as BT.CPP instantiates it ----------------------------------------------------------


class WaitAWhile(Skill, register=False):
    """A test skill with a port that has a default, which BT.CPP writes out when the XML leaves it out."""

    INPUT_PORTS: ClassVar[dict] = {
        "seconds": PortInformation(float, required=False, description="how long", default_value=1.5)
    }

    def update(self) -> Status:
        return Status.SUCCESS


NESTED_TREE = """<?xml version="1.0" encoding="UTF-8"?>
<root BTCPP_format="4" main_tree_to_execute="Main">
  <BehaviorTree ID="Main">
    <Sequence name="main">
      <SubTree ID="Outer" name="outer"/>
      <WaitAWhile name="after"/>
      <SubTree ID="Inner" name="Inner"/>
    </Sequence>
  </BehaviorTree>
  <BehaviorTree ID="Outer">
    <Fallback name="outer_root">
      <SubTree ID="Inner" name="inner"/>
      <AlwaysSuccess name="done"/>
    </Fallback>
  </BehaviorTree>
  <BehaviorTree ID="Inner">
    <WaitAWhile name="wait" seconds="2.0"/>
  </BehaviorTree>
  <TreeNodesModel>
    <Action ID="WaitAWhile">
      <input_port name="seconds" type="double" default="1.5">how long</input_port>
    </Action>
  </TreeNodesModel>
</root>
"""


def test_uids_and_paths_follow_btcpp_instantiation_with_nested_subtrees(tmp_path):
    tree_file = tmp_path / "nested.xml"
    tree_file.write_text(NESTED_TREE)
    tree = btcpp_tree(tree_file, {"WaitAWhile": WaitAWhile})
    # recursivelyCreateSubtree: pre-order, each SubTree's nodes numbered right after it
    assert [(n.uid, n.log_path, n.fullpath) for n in tree.nodes] == [
        (1, "main", "main"),
        (2, None, "outer"),
        (3, "main.outer.outer_root", "outer/outer_root"),
        (4, None, "outer/inner"),
        (5, "main.outer.outer_root.inner.wait", "outer/inner/wait"),
        (6, "main.outer.outer_root.done", "outer/done"),
        (7, "main.after", "after"),
        (8, None, "Inner::8"),  # named as its type: BT.CPP appends ::UID to the node's path
        (9, "main.Inner.wait", "Inner/wait"),
    ]
    root = ET.fromstring(tree.xml)
    instances = [(e.get("ID"), e.get("_fullpath")) for e in root.findall("BehaviorTree")]
    assert instances == [("Main", ""), ("Outer", "outer"), ("Inner", "outer/inner"), ("Inner", "Inner")]
    nodes = nodes_of_xml(tree.xml)
    assert {name: uid for uid, (name, e) in nodes.items() if e.tag != "SubTree"} == tree.uid_of
    assert nodes[7][1].get("seconds") == "1.5", "the model's default is written, as createNodeFromXML adds it"
    assert nodes[5][1].get("seconds") == "2.0"
    assert nodes[2][1].attrib == {"ID": "Outer", "_fullpath": "outer", "_uid": "2"}


# -- errors ------------------------------------------------------------------------------------


def test_a_run_that_never_ticked_has_no_tick_log_to_export(tmp_path):
    run = plan_run("airplane", trials=1, optimizer="random", run_dir=tmp_path / "run")
    with pytest.raises(BtlogExportError, match=r"ticks\.jsonl: no tick log"):
        export_btlog(run, tmp_path / "out.btlog")
    assert not (tmp_path / "out.btlog").exists()


def test_a_log_naming_a_node_not_in_the_tree_is_refused_and_no_file_is_left(airplane_run, tmp_path):
    run_dir = copy_run(airplane_run, tmp_path / "renamed")
    renamed = {"done": False}

    def rename_one(record):
        if record.get("event") == "status" and record.get("tick", 0) > 100 and not renamed["done"]:
            record["node"] = "airplane_run.run_all_trials.no_such_node"
            renamed["done"] = True
        return record

    rewrite_log(run_dir, rename_one)
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    with pytest.raises(BtlogExportError) as caught:
        export_btlog(RunDirectory.open(run_dir), out_dir / "run.btlog")
    message = str(caught.value)
    assert "\n" not in message and "ticks.jsonl" in message and "no_such_node" in message
    assert list(out_dir.iterdir()) == [], "a failed export leaves no file, not even a temporary one"


def test_an_unknown_status_and_a_bad_extension_are_refused(airplane_run, tmp_path):
    with pytest.raises(BtlogExportError, match=r"must end in \.btlog"):
        export_btlog(RunDirectory.open(airplane_run), tmp_path / "run.log")
    run_dir = copy_run(airplane_run, tmp_path / "odd")
    rewrite_log(run_dir, lambda r: {**r, "to": "PAUSED"} if r.get("event") == "status" else r)
    with pytest.raises(BtlogExportError, match="status 'PAUSED'"):
        export_btlog(RunDirectory.open(run_dir), tmp_path / "odd.btlog")


def test_a_tree_that_is_missing_changed_or_unreadable_is_refused(airplane_run, tmp_path):
    run_dir = copy_run(airplane_run, tmp_path / "tree")
    tree = run_dir / "tree.xml"
    original = tree.read_bytes()
    tree.unlink()
    with pytest.raises(BtlogExportError, match=r"tree\.xml: the run's tree is missing"):
        export_btlog(RunDirectory.open(run_dir), tmp_path / "a.btlog")
    tree.write_bytes(original.replace(b"</root>", b"<!-- edited --></root>"))
    with pytest.raises(BtlogExportError, match="changed since the run started"):
        export_btlog(RunDirectory.open(run_dir), tmp_path / "b.btlog")
    tree.write_bytes(original[: len(original) // 2])  # torn, and run.json agreeing with it
    RunDirectory.open(run_dir).update(tree_sha256=file_sha256(tree))
    with pytest.raises(
        BtlogExportError, match=r"cannot read the run's tree: .*tree\.xml:\d+: malformed XML"
    ) as caught:
        export_btlog(RunDirectory.open(run_dir), tmp_path / "c.btlog")
    assert "\n" not in str(caught.value)
    assert not list(tmp_path.glob("*.btlog"))
