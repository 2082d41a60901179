"""What the office's small read-only HTTP servers share: a ThreadingHTTPServer that
serves at most ``max_connections`` connections at once (more are closed at once, so a
crowd of slow clients cannot spawn threads without end), and a request handler whose
connection lasts at most ``deadline`` seconds in all (the per-read ``timeout`` alone
lets a client that drips a byte every few seconds hold its slot for ever), answering
405 to every method but GET and HEAD.

Used by ``fleet-collector web`` (collector/publish/web.py) and ``fleet-collector aemp
--serve`` (collector/publish/aemp_http.py).
"""

from __future__ import annotations

import ipaddress
import logging
import socket
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

__all__ = ["BoundedServer", "DeadlineHandler", "is_loopback_host", "serve_until"]

log = logging.getLogger(__name__)


def is_loopback_host(host: str) -> bool:
    """A host name or address that only this machine reaches (localhost, 127.0.0.0/8,
    ::1)."""
    host = host.strip("[]")
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class BoundedServer(ThreadingHTTPServer):
    """A ThreadingHTTPServer of at most ``max_connections`` connections (threads) at
    once; a connection past them is closed unanswered and logged. Each connection lasts
    at most ``deadline`` seconds (with a DeadlineHandler). The server's, its handlers'
    and serve_until's log lines go to ``logger`` (default: this module's)."""

    daemon_threads = True

    def __init__(self, addr: tuple[str, int], handler: type[BaseHTTPRequestHandler],
                 max_connections: int, deadline: float,
                 logger: logging.Logger | None = None) -> None:
        super().__init__(addr, handler)
        self.max_connections, self.deadline = max_connections, deadline
        self.log = log if logger is None else logger
        self._slots = threading.BoundedSemaphore(max_connections)

    def process_request(self, request: Any, client_address: Any) -> None:
        if not self._slots.acquire(blocking=False):
            self.log.warning("%d connections open: refusing %s", self.max_connections,
                             client_address[0])
            self.shutdown_request(request)
            return
        try:
            super().process_request(request, client_address)
        except BaseException:               # no thread started: give the slot back
            self._slots.release()
            raise

    def process_request_thread(self, request: Any, client_address: Any) -> None:
        try:
            super().process_request_thread(request, client_address)
        finally:
            self._slots.release()

    def drain(self, timeout: float) -> bool:
        """Wait up to ``timeout`` s for the connections being served to end (True: all
        did). A handler thread left running when the interpreter exits is stopped
        wherever it is, and one stopped inside DuckDB's C++ (closing a connection after
        its answer went out) aborts the whole process."""
        end = time.monotonic() + timeout
        taken = 0
        try:
            while taken < self.max_connections:
                if not self._slots.acquire(timeout=max(end - time.monotonic(), 0.0)):
                    return False
                taken += 1
            return True
        finally:
            for _ in range(taken):
                self._slots.release()

    def own_host(self) -> str:
        """HOST:PORT this server listens on ([HOST]:PORT for IPv6)."""
        addr, port = self.server_address[:2]
        host = addr.decode() if isinstance(addr, bytes) else str(addr)
        return f"[{host}]:{port}" if ":" in host else f"{host}:{port}"


class DeadlineHandler(BaseHTTPRequestHandler):
    """A handler whose connection is shut down its server's ``deadline`` seconds after
    it was accepted, whatever it is doing (reading the request, waiting on a query,
    writing the answer); each read or write waits at most ``timeout`` seconds. Methods
    other than GET and HEAD are answered 405."""

    server: BoundedServer
    #: s one read or write may wait
    timeout = 10.0

    def setup(self) -> None:
        super().setup()
        # one timer per connection (at most max_connections): past the deadline the
        # socket is shut down, which ends any read or write the handler is blocked in
        self._deadline = threading.Timer(self.server.deadline, self._expire)
        self._deadline.daemon = True
        self._deadline.start()

    def _expire(self) -> None:
        self.server.log.warning("%s took more than %g s: closing it",
                                self.client_address[0], self.server.deadline)
        try:
            self.connection.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass                                # already closed

    def finish(self) -> None:
        self._deadline.cancel()
        try:
            super().finish()
        except OSError:
            pass                                # the deadline shut the socket

    def refuse_method(self) -> None:
        """405 for a method this read-only server does not take."""
        data = b"read-only: GET or HEAD\n"
        self.send_response(405)
        self.send_header("Allow", "GET, HEAD")
        self.send_header("Content-Type", "text/plain; charset=utf-8")
        self.send_header("Content-Length", str(len(data)))
        self.send_header("Connection", "close")
        self.end_headers()
        self.wfile.write(data)
        self.close_connection = True

    def __getattr__(self, name: str) -> Any:
        # every method but GET and HEAD (POST, OPTIONS, TRACE, PROPFIND...): 405, not 501
        if name.startswith("do_") and name not in ("do_GET", "do_HEAD"):
            return self.refuse_method
        raise AttributeError(name)


def serve_until(srv: BoundedServer, stop: threading.Event, name: str) -> None:
    """Serve ``srv`` in a thread of its own until ``stop`` is set; then stop it, close
    its socket, wait (a few seconds) for the serving thread and (at most a connection's
    deadline) for the connections still being served."""
    t = threading.Thread(target=srv.serve_forever, kwargs={"poll_interval": 0.2},
                         name=name, daemon=True)
    t.start()
    try:
        stop.wait()
    finally:
        srv.shutdown()
        srv.server_close()
        t.join(timeout=5)
        if not srv.drain(srv.deadline):
            srv.log.warning("connections still open after %g s: stopping anyway",
                            srv.deadline)
