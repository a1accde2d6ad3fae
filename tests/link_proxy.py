"""A TCP proxy on loopback whose link can be cut and restored: a dropped network, made on purpose.

Clients connect to the proxy's address; each connection is relayed to the upstream server by two
threads. :meth:`LinkProxy.cut` closes every relayed connection at once (both ends see the
connection reset, as when a cable is pulled or a switch reboots) and refuses new ones until
:meth:`LinkProxy.restore` listens again on the same address.
"""

from __future__ import annotations

import contextlib
import socket
import struct
import threading


class LinkProxy:
    """Relay ``host:port`` (chosen free) to ``upstream``; cut and restore the link at will."""

    def __init__(self, host: str, upstream: tuple[str, int]) -> None:
        """Listen on a free port of ``host`` at once."""
        self.host = host
        self.upstream = upstream
        self.port = 0
        self.connections = 0  # relayed so far (a test can see that clients did connect again)
        self._lock = threading.Lock()
        self._sockets: set[socket.socket] = set()
        self._listener: socket.socket | None = None
        self.restore()

    def restore(self) -> None:
        """Listen (again, on the same port) and relay every connection."""
        listener = socket.socket()
        listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        listener.bind((self.host, self.port))
        listener.listen(64)
        self.port = listener.getsockname()[1]
        self._listener = listener
        threading.Thread(target=self._accept, args=(listener,), daemon=True, name="proxy-accept").start()

    def route(self, url: str) -> str:
        """``url`` (a study's URL naming the upstream's ``host:port``) through the proxy instead."""
        host, port = self.upstream
        return url.replace(f"{host}:{port}", f"{self.host}:{self.port}")

    def cut(self) -> None:
        """Drop every relayed connection and refuse new ones (until :meth:`restore`)."""
        listener, self._listener = self._listener, None
        if listener is not None:
            with contextlib.suppress(OSError):
                listener.shutdown(socket.SHUT_RDWR)
            listener.close()
        with self._lock:
            doomed, self._sockets = self._sockets, set()
        for sock in doomed:
            with contextlib.suppress(OSError):
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
            # Wake the pump blocked in recv() on it first: a close() alone does not, and until that
            # recv returns the kernel keeps the socket open, so its peer sees no reset (a client
            # waiting for an answer would wait for ever). SHUT_RD sends nothing to the peer.
            with contextlib.suppress(OSError):
                sock.shutdown(socket.SHUT_RD)
            with contextlib.suppress(OSError):
                sock.close()  # linger 0: the peer gets a reset, not an orderly close

    def close(self) -> None:
        """Cut the link for good."""
        self.cut()

    def _accept(self, listener: socket.socket) -> None:
        while True:
            try:
                client, _ = listener.accept()
            except OSError:
                return  # cut
            try:
                server = socket.create_connection(self.upstream, timeout=5)
            except OSError:
                client.close()
                continue
            server.settimeout(None)
            with self._lock:
                if self._listener is not listener:  # cut meanwhile
                    client.close()
                    server.close()
                    return
                self._sockets.update((client, server))
                self.connections += 1
            for source, sink in ((client, server), (server, client)):
                threading.Thread(
                    target=self._pump, args=(source, sink), daemon=True, name="proxy-pump"
                ).start()

    def _pump(self, source: socket.socket, sink: socket.socket) -> None:
        try:
            while data := source.recv(65536):
                sink.sendall(data)
        except OSError:
            pass
        finally:
            for sock in (source, sink):
                with contextlib.suppress(OSError):
                    sock.shutdown(socket.SHUT_RDWR)
            with self._lock:
                self._sockets.discard(source)
