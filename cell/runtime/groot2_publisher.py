"""Let Groot2 watch a run live: the server side of BehaviorTree.CPP's Groot2 publisher protocol.

``paperbot run --groot2-port 1667`` (and ``resume``) starts a :class:`Groot2Publisher` with the
session. Groot2's live monitor, pointed at that host and port, shows the run's tree and the status
of each node as the run ticks, as it does for a BT.CPP program that made a ``BT::Groot2Publisher``.

The protocol, as BT.CPP 4 serves it (BehaviorTree.CPP at commit 879522c7, read from
``include/behaviortree_cpp/loggers/groot2_protocol.h`` and ``src/loggers/groot2_publisher.cpp``):

- ZeroMQ: a REP socket on PORT answers requests; a PUB socket on PORT+1 is where BT.CPP announces
  a breakpoint reached (nothing is ever published here: see below). BT.CPP binds ``tcp://*``; this
  publisher binds ``127.0.0.1`` unless told another address (``--groot2-host``), because whoever
  reaches the port can read the tree.
- A request is a multipart message whose first part is the 6-byte request header::

      offset  size  field
      0       1     protocol, uint8 (kProtocolID = 2)
      1       1     request type, uint8: an ASCII letter (RequestType, below)
      2       4     request id, uint32, host byte order (little-endian on every platform BT.CPP runs)

  A reply's first part is the 22-byte reply header: the request's 6 bytes with the protocol byte
  set to 2 (BT.CPP does not check the request's own), then the tree's 16-byte id (a random
  version-4 UUID, one per publisher). Further parts carry the answer.
- The error reply is the two parts ``b"error"`` and a message; BT.CPP sends it for a first part
  that is not 6 bytes (``wrong request header``), for a type it does not know (``Request not
  recognized``), and for a request that lacks its second part (``must be 2 parts message``).

What this publisher answers, type by type (each the way BT.CPP answers, or BT.CPP's error reply):

- ``T`` FULLTREE: the tree's XML as BT.CPP writes it for Groot2 (``WriteTreeToXML(tree, true,
  true)``), each node with its ``_uid``: the very XML and UIDs of the ``.btlog`` export
  (:func:`cell.runtime.btlog_export.btcpp_tree`), so that the live view and a replayed night agree.
- ``S`` STATUS: 3 bytes per node, for every node in BT.CPP's order (subtree instance by instance,
  :attr:`~cell.runtime.btlog_export.BtcppTree.by_instance`): the UID, uint16 little-endian, then
  the status, uint8: IDLE 0, RUNNING 1, SUCCESS 2, FAILURE 3, and a node that went back to idle
  10 plus the status it had before (11, 12, 13: BT.CPP's ``IDLE_FROM_*``), which is how Groot2
  greys a node that finished. py_trees' INVALID is BT.CPP's IDLE. A SubTree node has no py_trees
  behaviour, so it is always 0. Statuses are those after the last tick: a node that changed and
  changed back within one tick shows as it ended (the tick log has every transition).
- ``B`` BLACKBOARD: a py_trees blackboard is not BT.CPP's, so there is no blackboard to export:
  the answer BT.CPP gives when none of the names asked for is one of its blackboards, the
  MessagePack of an empty (null) JSON, the one byte 0xc0 (the error reply if the names part is missing).
- ``I`` HOOK_INSERT: the error reply (``hooks and breakpoints are not supported: this publisher
  only watches``). BT.CPP would insert a breakpoint that blocks the tick; nothing outside the
  control loop may hold a tick here, so none is inserted, and saying so beats a silent "done".
- ``R`` HOOK_REMOVE and ``U`` BREAKPOINT_UNLOCK: ``Node ID not found``, BT.CPP's error reply for
  a hook that is not there (none ever is).
- ``A`` REMOVE_ALL_HOOKS and ``X`` DISABLE_ALL_HOOKS: the header alone, as BT.CPP (there are none).
- ``D`` HOOKS_DUMP: ``[]``, BT.CPP's answer with no hook.
- ``r`` TOGGLE_RECORDING: the error reply (``transition recording is not supported``): BT.CPP's
  recording keeps every transition in the tick's callbacks; here the tick log keeps them
  (``paperbot log RUN_DIR --export run.btlog`` replays them in Groot2).
- ``t`` GET_TRANSITIONS: an empty part, BT.CPP's answer when nothing was recorded.
- Any other type (``N`` BREAKPOINT_REACHED is a notification, never a request): ``Request not
  recognized``.

The control loop stays sound: no network or file I/O happens on the tick's thread. After each
tick the runner calls :meth:`Groot2Publisher.offer`, which reads each behaviour's status into a
tuple of small integers and replaces the publisher's latest snapshot with it (one assignment, no
lock, no socket). The publisher's own thread waits for requests (100 ms at a time, so that it
notices :meth:`Groot2Publisher.close`) and answers each from the latest snapshot; a client that
is slow, absent, never reads its replies or sends garbage only ever holds that thread (a reply
its client has no room for is dropped by ZeroMQ, never waited for). The session closes the
publisher (the thread joined, the sockets closed) on every way out: completed, paused, Ctrl-C, a
fault or an exception.

pyzmq is an optional dependency (``pip install 'paperbot[groot2]'``); nothing imports it until a
publisher is asked for (:func:`require_pyzmq`).
"""

from __future__ import annotations

import enum
import struct
import threading
import uuid
from collections.abc import Sequence
from types import ModuleType, TracebackType

import py_trees
from py_trees.common import Status

from cell.runtime.btlog_export import NODE_STATUS, BtcppTree

__all__ = [
    "DEFAULT_HOST",
    "ERROR",
    "IDLE_FROM",
    "MISSING_PYZMQ",
    "PROTOCOL_ID",
    "RECEIVE_TIMEOUT_MS",
    "REPLY_HEADER",
    "REQUEST_HEADER",
    "SEND_TIMEOUT_MS",
    "STATUS_ENTRY",
    "TREE_ID_SIZE",
    "Groot2Error",
    "Groot2Publisher",
    "RequestType",
    "require_pyzmq",
]

PROTOCOL_ID = 2
"""BT.CPP's ``Monitor::kProtocolID``."""
REQUEST_HEADER = struct.Struct("<BBI")
"""protocol, request type, request id: BT.CPP's ``SerializeHeader(RequestHeader)``, 6 bytes."""
TREE_ID_SIZE = 16
"""The tree's id in a reply header (``TreeUniqueUUID``), bytes."""
REPLY_HEADER = struct.Struct(f"<BBI{TREE_ID_SIZE}s")
"""The request header, then the tree's 16-byte id: ``SerializeHeader(ReplyHeader)``, 22 bytes."""
STATUS_ENTRY = struct.Struct("<HB")
"""One node of a STATUS reply: its UID (uint16) and its status (uint8)."""
IDLE_FROM = 10
"""A node back to idle shows as this plus its status before (BT.CPP's ``IDLE_FROM_SUCCESS`` is 12)."""
ERROR = b"error"
"""The first part of BT.CPP's error reply; the second is the message."""
DEFAULT_HOST = "127.0.0.1"
"""Where the sockets are bound unless told otherwise: this machine only."""
RECEIVE_TIMEOUT_MS = 100
"""How long the publisher's thread waits for a request before it looks whether it is to stop (BT.CPP's)."""
SEND_TIMEOUT_MS = 1000
"""How long a reply may wait to be sent to a client that does not read (BT.CPP's)."""
MISSING_PYZMQ = "--groot2-port needs pyzmq: pip install 'paperbot[groot2]'"
"""The one line said when pyzmq is not installed."""

_EMPTY_MSGPACK = b"\xc0"  # nlohmann::json::to_msgpack of a null json: BT.CPP's dump of no blackboard
_CODE_OF: dict[Status, int] = {status: NODE_STATUS[status.name] for status in Status}


class RequestType(enum.IntEnum):
    """BT.CPP's ``Monitor::RequestType``: the second byte of a request header."""

    FULLTREE = ord("T")
    STATUS = ord("S")
    BLACKBOARD = ord("B")
    HOOK_INSERT = ord("I")
    HOOK_REMOVE = ord("R")
    BREAKPOINT_REACHED = ord("N")
    BREAKPOINT_UNLOCK = ord("U")
    HOOKS_DUMP = ord("D")
    REMOVE_ALL_HOOKS = ord("A")
    DISABLE_ALL_HOOKS = ord("X")
    TOGGLE_RECORDING = ord("r")
    GET_TRANSITIONS = ord("t")
    UNDEFINED = 0


class Groot2Error(RuntimeError):
    """The publisher cannot start (pyzmq missing, a bad port, an address in use); the message is one line."""


def require_pyzmq() -> ModuleType:
    """The ``zmq`` module of pyzmq; :class:`Groot2Error` saying how to install it when it is missing."""
    try:
        import zmq
    except ImportError:
        raise Groot2Error(MISSING_PYZMQ) from None
    return zmq


class Groot2Publisher:
    """Serves one run's tree and its latest statuses to Groot2 from a thread of its own.

    Made (sockets bound, thread started) before the session's first tick; :meth:`watch` gives it
    the behaviours, :meth:`offer` (on the tick) the statuses after each tick, :meth:`close` stops it.
    """

    def __init__(self, tree: BtcppTree, port: int, host: str = DEFAULT_HOST) -> None:
        """Bind the REP socket on ``host:port`` and the PUB socket on ``host:port+1``, then start serving.

        Raises:
            Groot2Error: pyzmq is missing, ``port`` is not 1..65534, or an address cannot be bound.
        """
        zmq = require_pyzmq()
        if not 1 <= port <= 65534:
            raise Groot2Error(
                f"--groot2-port {port}: must be 1..65534 (Groot2 uses it and the port after it)"
            )
        self.tree = tree
        self.host, self.port = host, port
        self._uids: tuple[int, ...] = tree.by_instance
        self._slots: list[py_trees.behaviour.Behaviour | None] = [None] * len(self._uids)
        self._last_active = [0] * len(self._uids)
        self._latest: tuple[int, ...] = (0,) * len(self._uids)
        self._tree_id = uuid.uuid4().bytes  # version 4, variant 10: BT.CPP's CreateRandomUUID
        self._xml = tree.xml.encode("utf-8")
        self._zmq = zmq
        self._context = zmq.Context()
        self._server = self._context.socket(zmq.REP)
        self._publisher = self._context.socket(zmq.PUB)
        for socket in (self._server, self._publisher):
            socket.setsockopt(zmq.LINGER, 0)
            socket.setsockopt(zmq.RCVTIMEO, RECEIVE_TIMEOUT_MS)
            socket.setsockopt(zmq.SNDTIMEO, SEND_TIMEOUT_MS)
        try:
            self._server.bind(f"tcp://{host}:{port}")
            self._publisher.bind(f"tcp://{host}:{port + 1}")
        except zmq.ZMQError as exc:
            self._close_sockets()
            raise Groot2Error(f"Groot2 publisher: cannot bind {host}:{port} and {port + 1}: {exc}") from None
        self._stopping = threading.Event()
        self._thread: threading.Thread | None = threading.Thread(
            target=self._serve, name="groot2-publisher", daemon=True
        )
        self._thread.start()

    # -- the tick's side: no I/O -----------------------------------------------------------------

    def watch(self, root: py_trees.behaviour.Behaviour) -> None:
        """Take the behaviours of ``root`` (the tree :attr:`tree` was made from), before the first tick.

        Raises:
            Groot2Error: a behaviour's name is not a node of :attr:`tree` (another tree than the run's).
        """
        position = {uid: i for i, uid in enumerate(self._uids)}
        slots: list[py_trees.behaviour.Behaviour | None] = [None] * len(self._uids)
        for node in root.iterate():
            uid = self.tree.uid_of.get(node.name)
            if uid is None:
                raise Groot2Error(
                    f"Groot2 publisher: behaviour {node.name!r} is not a node of the run's tree"
                )
            slots[position[uid]] = node
        self._slots = slots

    def offer(self) -> None:
        """After a tick, on the tick's thread: the statuses now become the latest snapshot (no I/O, no lock)."""
        last = self._last_active
        codes = []
        for i, node in enumerate(self._slots):
            code = _CODE_OF[node.status] if node is not None else 0
            if code:
                last[i] = code
            elif last[i]:
                code = IDLE_FROM + last[i]
            codes.append(code)
        self._latest = tuple(codes)

    # -- the publisher's thread ------------------------------------------------------------------

    def status_buffer(self) -> bytes:
        """The STATUS reply's payload from the latest snapshot: (UID uint16, status uint8) per node."""
        latest = self._latest
        pack = STATUS_ENTRY.pack
        return b"".join(pack(uid, code) for uid, code in zip(self._uids, latest, strict=True))

    def answer(self, request: Sequence[bytes]) -> list[bytes]:
        """The reply to one request (its parts), as BT.CPP would give it; see the module docstring."""
        if not request or len(request[0]) != REQUEST_HEADER.size:
            return [ERROR, b"wrong request header"]
        _protocol, kind, request_id = REQUEST_HEADER.unpack(request[0])
        header = REPLY_HEADER.pack(PROTOCOL_ID, kind, request_id, self._tree_id)
        two_parts = len(request) == 2
        if kind == RequestType.FULLTREE:
            return [header, self._xml]
        if kind == RequestType.STATUS:
            return [header, self.status_buffer()]
        if (
            kind
            in (
                RequestType.BLACKBOARD,
                RequestType.HOOK_INSERT,
                RequestType.HOOK_REMOVE,
                RequestType.BREAKPOINT_UNLOCK,
                RequestType.TOGGLE_RECORDING,
            )
            and not two_parts
        ):
            return [ERROR, b"must be 2 parts message"]
        if kind == RequestType.BLACKBOARD:
            return [header, _EMPTY_MSGPACK]
        if kind == RequestType.HOOK_INSERT:
            return [ERROR, b"hooks and breakpoints are not supported: this publisher only watches"]
        if kind in (RequestType.HOOK_REMOVE, RequestType.BREAKPOINT_UNLOCK):
            return [ERROR, b"Node ID not found"]
        if kind in (RequestType.REMOVE_ALL_HOOKS, RequestType.DISABLE_ALL_HOOKS):
            return [header]
        if kind == RequestType.HOOKS_DUMP:
            return [header, b"[]"]
        if kind == RequestType.TOGGLE_RECORDING:
            return [
                ERROR,
                b"transition recording is not supported (the run's tick log keeps every transition)",
            ]
        if kind == RequestType.GET_TRANSITIONS:
            return [header, b""]
        return [ERROR, b"Request not recognized"]

    def _serve(self) -> None:
        zmq = self._zmq
        server = self._server
        while not self._stopping.is_set():
            try:
                request = server.recv_multipart()
            except zmq.Again:
                continue
            except zmq.ZMQError:
                return  # the context went: the publisher is closing
            try:
                server.send_multipart(self.answer(request))
            except zmq.ZMQError:
                # a REP socket drops a reply its client's queue has no room for (it routes like
                # ROUTER), so this is the context closing, or a socket that can serve no more
                return

    # -- the end ---------------------------------------------------------------------------------

    def close(self) -> None:
        """Stop the thread (it notices within 100 ms, or once a pending reply is sent or dropped) and close the sockets.

        Idempotent: the runner closes it when the session's ticking ends, the session again on its way out.
        """
        thread, self._thread = self._thread, None
        if thread is None:
            return
        self._stopping.set()
        thread.join()
        self._close_sockets()

    def _close_sockets(self) -> None:
        self._server.close(linger=0)
        self._publisher.close(linger=0)
        self._context.term()

    def __enter__(self) -> Groot2Publisher:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"Groot2Publisher(tcp://{self.host}:{self.port}, {len(self._uids)} nodes)"
