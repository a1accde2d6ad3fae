"""A TCP proxy on loopback whose link can be cut and restored: a dropped network, made on purpose.

Clients connect to the proxy's address; each connection is relayed to the upstream server by two
threads. :meth:`LinkProxy.cut` closes every relayed connection at once (both ends see the
connection reset, as when a cable is pulled or a switch reboots) and refuses new ones until
:meth:`LinkProxy.restore` listens again on the same address.

The relay runs in a process of its own (this file run as a script), driven by one-word commands
on its stdin, so that nothing of the test's process (its other threads, the interpreter's lock)
can hold a relayed connection: a loaded stress run saw cells' first connections through a relay
in the pytest worker wait out their whole connect timeout.
"""

from __future__ import annotations

import contextlib
import socket
import struct
import subprocess
import sys
import threading
from pathlib import Path


class LinkProxy:
    """Relay ``host:port`` (chosen free) to ``upstream`` from a process of its own; cut and restore the link at will."""

    def __init__(self, host: str, upstream: tuple[str, int]) -> None:
        """Start the relay's process and wait until it listens (it prints its port)."""
        self.host = host
        self.upstream = upstream
        self._process = subprocess.Popen(
            [sys.executable, str(Path(__file__).resolve()), host, upstream[0], str(upstream[1])],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
            bufsize=1,
        )
        self.port = int(self._answer())

    def _answer(self) -> str:
        line = self._process.stdout.readline()
        if not line:
            raise RuntimeError(f"the link proxy's process ended (exit code {self._process.wait()})")
        return line.strip()

    def _command(self, word: str) -> str:
        self._process.stdin.write(word + "\n")
        self._process.stdin.flush()
        return self._answer()

    @property
    def connections(self) -> int:
        """Connections relayed so far (a test can see that clients did connect again)."""
        return int(self._command("connections"))

    def route(self, url: str) -> str:
        """``url`` (a study's URL naming the upstream's ``host:port``) through the proxy instead."""
        host, port = self.upstream
        return url.replace(f"{host}:{port}", f"{self.host}:{self.port}")

    def cut(self) -> None:
        """Drop every relayed connection and refuse new ones (until :meth:`restore`); done when it returns."""
        self._command("cut")

    def restore(self) -> None:
        """Listen again, on the same port, and relay every connection; done when it returns."""
        self._command("restore")

    def close(self) -> None:
        """Cut the link for good and end the relay's process."""
        if self._process.poll() is None:
            with contextlib.suppress(OSError, RuntimeError):
                self._command("cut")
            self._process.stdin.close()
            self._process.wait(timeout=60)


class Relay:
    """The relay itself, in the proxy's process: ``host:port`` (chosen free) to ``upstream``, by threads."""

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


def main(argv: list[str]) -> None:
    """Relay ``HOST`` to ``UPSTREAM_HOST UPSTREAM_PORT``; print the port, then answer each command on stdin.

    ``cut`` and ``restore`` answer ``ok`` once done, ``connections`` the count; stdin's end ends it.
    """
    host, upstream_host, upstream_port = argv
    relay = Relay(host, (upstream_host, int(upstream_port)))
    print(relay.port, flush=True)
    for line in sys.stdin:
        word = line.strip()
        if word == "cut":
            relay.cut()
            print("ok", flush=True)
        elif word == "restore":
            relay.restore()
            print("ok", flush=True)
        elif word == "connections":
            print(relay.connections, flush=True)
        else:
            print(f"unknown command {word!r}", flush=True)
    relay.close()


if __name__ == "__main__":
    main(sys.argv[1:])
