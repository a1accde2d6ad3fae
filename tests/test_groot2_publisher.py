"""Groot2 watching a run live: the publisher answers BT.CPP's Groot2 protocol, off the tick.

The client here is written from BT.CPP's protocol header (``groot2_protocol.h``), not from the
module under test: a ZeroMQ REQ socket, a 6-byte request header packed with :mod:`struct`
(protocol 2, the type's letter, a request id, little-endian) and the 22-byte reply header (the
same 6 bytes, then a 16-byte tree id). This file serves on its own loopback address,
127.0.0.232, on ports the OS finds free. Waits are on the event (a reply, a changed status set,
the run's end) with :data:`tests.helpers.WAIT_S` as their ceiling.
"""

from __future__ import annotations

import socket
import struct
import subprocess
import sys
import threading
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
from py_trees.common import Status

from cell.runtime import cli
from cell.runtime.btlog_export import MAGIC, btcpp_tree, export_btlog
from skills.base import Skill
from tests.helpers import (
    POLL_S,
    TICKS_WHILE_STALLED,
    Gate,
    SteppingWallClock,
    finished_run,
    free_port,
    gate_once,
    killed_if_left,
    unavailable,
    wait_until,
)
from tests.web_processes import CLI
from trees.registry import TASK_TREES

try:
    import zmq
except ImportError:  # the groot2 extra is missing: every test but the missing-pyzmq one skips
    zmq = None

HOST = "127.0.0.232"
REQUEST = struct.Struct("<BBI")  # protocol, type, request id: SerializeHeader(RequestHeader)
REPLY = struct.Struct("<BBI16s")  # the request's 6 bytes, then the tree's 16-byte id
STATUS_PAIR = struct.Struct("<HB")  # a node's UID (uint16), its status (uint8)
PROTOCOL = 2
STATUSES = {0, 1, 2, 3, 4, 11, 12, 13}  # IDLE RUNNING SUCCESS FAILURE SKIPPED, IDLE_FROM_*
AIRPLANE = Path(TASK_TREES["airplane"])


@pytest.fixture
def needs_pyzmq() -> None:
    if zmq is None:
        unavailable("pyzmq, the groot2 extra: pip install -e '.[groot2]'")


def free_ports(host: str) -> int:
    """A port free on ``host`` whose next port is free too (the publisher binds both)."""
    for _ in range(100):
        port = free_port(host)
        try:
            with socket.socket() as sock:
                sock.bind((host, port + 1))
        except OSError:
            continue
        return port
    raise AssertionError(f"no two free ports in a row on {host}")


class Client:
    """Groot2's side: one REQ socket, one request at a time."""

    def __init__(self, port: int, alive=lambda: True) -> None:
        self.context = zmq.Context()
        self.socket = self.context.socket(zmq.REQ)
        self.socket.setsockopt(zmq.LINGER, 0)
        self.socket.connect(f"tcp://{HOST}:{port}")
        self.alive = alive
        self.next_id = 0x01020304

    def send(self, *parts: bytes) -> list[bytes]:
        """Send ``parts`` as one request; the reply's parts (waited for, while ``alive()`` holds)."""
        self.socket.send_multipart(list(parts))
        wait_until(lambda: self.alive() and self.socket.poll(0, zmq.POLLIN), "a reply", poll_s=POLL_S)
        return self.socket.recv_multipart()

    def ask(self, kind: str, *parts: bytes) -> tuple[tuple[int, int, int, bytes], list[bytes]]:
        """A request of type ``kind`` (its letter): the reply header's fields and the other parts."""
        self.next_id += 1
        reply = self.send(REQUEST.pack(PROTOCOL, ord(kind), self.next_id), *parts)
        assert reply[0] != b"error", f"error reply to {kind!r}: {reply}"
        assert len(reply[0]) == REPLY.size, reply
        header = REPLY.unpack(reply[0])
        assert header[:3] == (PROTOCOL, ord(kind), self.next_id), header
        return header, reply[1:]

    def status(self) -> dict[int, int]:
        """STATUS: uid -> status, every pair of the reply."""
        _header, (payload,) = self.ask("S")
        assert len(payload) % STATUS_PAIR.size == 0, len(payload)
        pairs = [STATUS_PAIR.unpack_from(payload, i) for i in range(0, len(payload), STATUS_PAIR.size)]
        statuses = dict(pairs)
        assert len(statuses) == len(pairs), "a uid twice in a STATUS reply"
        return statuses

    def close(self) -> None:
        self.socket.close(linger=0)
        self.context.term()


def uids_of(xml: bytes | str) -> dict[int, tuple[str, str]]:
    """Every ``_uid`` of a BT.CPP tree XML: uid -> (tag, name; a SubTree's ``_fullpath``)."""
    root = ET.fromstring(xml)
    assert root.tag == "root" and root.get("BTCPP_format") == "4"
    found: dict[int, tuple[str, str]] = {}
    for element in root.iter():
        if "_uid" in element.attrib:
            uid = int(element.get("_uid"))
            assert uid not in found, f"_uid {uid} twice"
            found[uid] = (element.tag, element.get("name") or element.get("_fullpath"))
    return found


def test_fulltree_is_the_btlog_exports_xml_with_a_unique_uid_on_every_node(tmp_path, needs_pyzmq):
    from cell.runtime.groot2_publisher import Groot2Publisher

    run, outcome = finished_run(tmp_path / "run", "airplane", trials=1)
    assert outcome.state == "completed", outcome.reason
    exported = export_btlog(run, tmp_path / "run.btlog").path.read_bytes()
    start = len(MAGIC) + 1
    (length,) = struct.unpack_from("<i", exported, start)
    btlog_uids = uids_of(exported[start + 4 : start + 4 + length])

    port = free_ports(HOST)
    with Groot2Publisher(btcpp_tree(AIRPLANE), port, HOST):
        client = Client(port)
        try:
            _header, (xml,) = client.ask("T")
        finally:
            client.close()
    uids = uids_of(xml)
    tree = btcpp_tree(AIRPLANE)
    assert sorted(uids) == list(range(1, len(tree.nodes) + 1))  # every node, each once
    assert {(n.registration, n.name if n.log_path else n.fullpath) for n in tree.nodes} == set(uids.values())
    assert uids == btlog_uids  # the live view and a replayed .btlog name the same nodes alike


@pytest.fixture
def live_run(tmp_path):
    """A real ``paperbot run airplane`` with ``--groot2-port``, as a process: (process, client, run dir).

    A run of each test's own: a test that waits for the run's end would leave a run shared by the
    module ended for the tests after it (in a shuffled order, the test of the live statuses).
    """
    if zmq is None:
        unavailable("pyzmq, the groot2 extra: pip install -e '.[groot2]'")
    run_dir = tmp_path / "run"
    port = free_ports(HOST)
    args = ["run", "airplane", "--trials", "2", "--optimizer", "random", "--sim-speed", "20"]
    args += ["--groot2-port", str(port), "--groot2-host", HOST, "--run-dir", str(run_dir), "--quiet"]
    proc = subprocess.Popen(
        CLI + args, cwd=run_dir.parent, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )

    def alive() -> bool:
        assert proc.poll() is None, f"the run ended first: {proc.communicate()}"
        return True

    with killed_if_left(proc):
        client = Client(port, alive)
        try:
            yield proc, client, run_dir
        finally:
            client.close()


def test_status_gives_every_node_and_changes_as_the_run_ticks(live_run):
    _proc, client, _run_dir = live_run
    tree = btcpp_tree(AIRPLANE)
    first_header, (xml,) = client.ask("T")
    first = client.status()
    assert set(first) == set(uids_of(xml)) == {n.uid for n in tree.nodes}
    assert set(first.values()) <= STATUSES

    # the buffer is in BT.CPP's order: subtree instance by instance, each in creation order
    _header, (payload,) = client.ask("S")
    assert [STATUS_PAIR.unpack_from(payload, i)[0] for i in range(0, len(payload), 3)] == list(
        tree.by_instance
    )

    seen = [first]

    def changed() -> bool:
        seen.append(client.status())
        assert set(seen[-1]) == set(first) and set(seen[-1].values()) <= STATUSES, seen[-1]
        return seen[-1] != first

    wait_until(changed, "a STATUS reply other than the first")
    assert any(code == 1 for statuses in seen for code in statuses.values())  # something was RUNNING
    header, _ = client.ask("S")
    assert header[3] == first_header[3]  # one tree id for the whole session


def test_an_unknown_request_or_garbage_gets_btcpps_error_reply_and_the_run_goes_on(live_run):
    proc, client, run_dir = live_run
    assert client.send(REQUEST.pack(PROTOCOL, ord("Q"), 7)) == [b"error", b"Request not recognized"]
    assert client.send(REQUEST.pack(PROTOCOL, ord("N"), 8)) == [b"error", b"Request not recognized"]
    assert client.send(b"\x02S") == [b"error", b"wrong request header"]
    assert client.send(b"") == [b"error", b"wrong request header"]
    assert client.send(b"garbage that is far too long") == [b"error", b"wrong request header"]
    assert client.send(REQUEST.pack(PROTOCOL, ord("B"), 9)) == [b"error", b"must be 2 parts message"]
    # what it has nothing of: BT.CPP's answers for no blackboard, no hook, nothing recorded
    assert client.ask("B", b"MainTree")[1] == [b"\xc0"]
    assert client.ask("D")[1] == [b"[]"]
    assert client.ask("A")[1] == []
    assert client.ask("t")[1] == [b""]
    assert client.send(REQUEST.pack(PROTOCOL, ord("I"), 10), b"{}")[0] == b"error"
    assert client.status()  # still answering
    client.alive = lambda: True  # the run may end now: it must, completed
    wait_until(lambda: proc.poll() is not None, "the run to end")
    out, err = proc.communicate()
    assert proc.returncode == 0, err
    assert "completed" in out


class CountTicks(Skill, register=False):
    """RUNNING for :attr:`TICKS` ticks, then SUCCESS: a tree whose tick count is its own, not the machine's."""

    TICKS = 60

    def initialise(self) -> None:
        self.ticked = 0

    def update(self) -> Status:
        self.ticked += 1
        return Status.SUCCESS if self.ticked >= self.TICKS else Status.RUNNING


COUNTING_TREE = """<?xml version="1.0" encoding="UTF-8"?>
<root BTCPP_format="4" main_tree_to_execute="Main">
  <BehaviorTree ID="Main">
    <Sequence name="main">
      <CountTicks name="first"/>
      <SubTree ID="Work" name="work"/>
    </Sequence>
  </BehaviorTree>
  <BehaviorTree ID="Work">
    <Sequence name="steps">
      <CountTicks name="second"/>
      <CountTicks name="third"/>
    </Sequence>
  </BehaviorTree>
  <TreeNodesModel>
    <Action ID="CountTicks"/>
  </TreeNodesModel>
</root>
"""


class HeldTicks:
    """``on_tick``: counts the ticks while ``gate`` holds its call (not after its deadline let it go), then opens it."""

    def __init__(self, gate: Gate) -> None:
        self.gate = gate
        self.released = threading.Event()
        self.while_held = 0
        hold = gate.hold

        def held() -> None:
            hold()
            self.released.set()

        gate.hold = held

    def __call__(self, _ctx, _tick: int) -> None:
        if self.gate.entered.is_set() and not self.released.is_set() and not self.gate.opened.is_set():
            self.while_held += 1
            if self.while_held >= TICKS_WHILE_STALLED:
                self.gate.opened.set()


def _counting_tree(tmp_path: Path) -> Path:
    tmp_path.mkdir()
    tree_file = tmp_path / "counting.xml"
    tree_file.write_text(COUNTING_TREE)
    return tree_file


COUNTING = {"CountTicks": CountTicks}


def _ticks(tree_file: Path, publisher=None, on_tick=None) -> int:
    """Ticks of a whole run of ``tree_file`` over the simulated cell, on a wall clock that only steps.

    ``publisher`` serves it to Groot2 meanwhile; the runner closes it when the run ends.
    """
    from cell.factory import build_airplane_cell
    from cell.runtime.runner import Runner
    from cell.runtime.ticklog import TickLog
    from cell.tasks import load_cell_config
    from optimizer import make_optimizer
    from optimizer.spaces import get_space
    from optimizer.stores.sqlite import TrialStore
    from skills.context import SkillContext
    from trees.loader import load_tree

    cell, _world = build_airplane_cell(load_cell_config("sim"), seed=3)
    space = get_space("airplane5")
    store = TrialStore(tree_file.parent / "trials.sqlite")
    ctx = SkillContext(cell, make_optimizer("random", space, seed=3), space, "airplane5", store, 2)
    root = load_tree(tree_file, COUNTING, context=ctx)
    log = TickLog(tree_file.parent / "ticks.jsonl", 0)
    ctx.cell.open()
    try:
        runner = Runner(
            root,
            ctx,
            log,
            tick_period_s=0.1,
            wall=SteppingWallClock(),
            groot2=publisher,
            on_tick=(lambda tick: on_tick(ctx, tick)) if on_tick is not None else None,
        )
        outcome = runner.run()
    finally:
        ctx.cell.close()
        ctx.thinker.shutdown(wait=True)
        ctx.close_workers(timeout=30.0)
        log.close()
        store.close()
    assert outcome.state == "completed", outcome.reason
    if publisher is not None:
        assert publisher._thread is None  # the runner closed it when the session's ticking ended
    return outcome.ticks


def test_a_client_that_never_reads_or_none_at_all_leaves_the_tick_alone(tmp_path, monkeypatch, needs_pyzmq):
    from cell.runtime.groot2_publisher import Groot2Publisher

    def publisher(tree_file: Path, port: int) -> Groot2Publisher:
        return Groot2Publisher(btcpp_tree(tree_file, COUNTING), port, HOST)

    without = _ticks(_counting_tree(tmp_path / "without"))
    # the count is the tree's, not the machine's: a Sequence ticks its next child in the tick the one before succeeds
    assert without == 3 * CountTicks.TICKS - 2
    tree_file = _counting_tree(tmp_path / "no-client")
    assert _ticks(tree_file, publisher(tree_file, free_ports(HOST))) == without

    # a client that sends requests by the hundred and never takes a reply, and the publisher's
    # thread held on its first answer: the tree ticks on meanwhile, and as often as without
    gate = Gate()
    gate_once(monkeypatch, Groot2Publisher, "answer", gate)
    counter = HeldTicks(gate)
    tree_file = _counting_tree(tmp_path / "never-reads")
    port = free_ports(HOST)
    served = publisher(tree_file, port)
    context = zmq.Context()
    rude = context.socket(zmq.DEALER)
    rude.setsockopt(zmq.LINGER, 0)
    rude.connect(f"tcp://{HOST}:{port}")
    try:
        for i in range(500):
            rude.send_multipart([b"", REQUEST.pack(PROTOCOL, ord("T" if i % 2 else "S"), i)])
        wait_until(gate.entered.is_set, "the publisher's thread to take a request")
        assert _ticks(tree_file, served, counter) == without
    finally:
        served.close()
        rude.close(linger=0)
        context.term()
    assert gate.threads == ["groot2-publisher"]  # the publisher's own thread answered, not the tick
    assert counter.while_held >= TICKS_WHILE_STALLED  # ticks went by while the answer was held
    assert gate.opened.is_set()  # and it was they that opened the gate, not its deadline


def test_without_pyzmq_run_says_how_to_install_it_in_one_line_and_makes_nothing(
    tmp_path, monkeypatch, capsys
):
    monkeypatch.setitem(sys.modules, "zmq", None)  # import zmq raises ImportError
    run_dir = tmp_path / "run"
    code = cli.main(["run", "airplane", "--trials", "1", "--groot2-port", "1667", "--run-dir", str(run_dir)])
    err = capsys.readouterr().err
    assert code == 2
    assert err.strip().splitlines() == [
        "paperbot: --groot2-port needs pyzmq: pip install 'paperbot[groot2]'"
    ], err
    assert not run_dir.exists()  # checked before anything is made or moves
