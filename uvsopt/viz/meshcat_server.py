"""meshcat's scene kept in memory and its server on 127.0.0.1, in a thread of this process.

meshcat's own window connects to a server in its constructor and only the server knows the
scene; :class:`SceneWindow` keeps it in memory instead, so a recording can become a static page
with no server at all, and forwards it once connected. :class:`LocalServer` runs meshcat's
ZMQ-to-websocket bridge on an event loop in a daemon thread, bound to 127.0.0.1 only.
"""

from __future__ import annotations

import asyncio
import logging
import socket
import threading
import time
import warnings
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import tornado.web
import umsgpack
import zmq
from tornado.httpserver import HTTPServer

with warnings.catch_warnings():
    # meshcat's server imports pyzmq's deprecated tornado shim; nothing a user can act on.
    warnings.filterwarnings("ignore", message="zmq.eventloop.ioloop is deprecated",
                            category=DeprecationWarning)
    from meshcat.servers import zmqserver

from uvsopt.errors import InputError, UvsoptError

__all__ = ["HOST", "LocalServer", "SceneWindow"]

logger = logging.getLogger(__name__)

#: The only address the server binds.
HOST = "127.0.0.1"

# --------------------------------------------------------------------------- scene in memory


@dataclass
class _Node:
    object: bytes | None = None
    transform: bytes | None = None
    properties: dict[str, bytes] = field(default_factory=dict)


class SceneWindow:
    """meshcat's window protocol, keeping the scene in memory; forwards it once connected.

    meshcat's own window connects to a server in its constructor and only the server knows the
    scene; keeping it here lets a recording become a static page with no server at all.
    """

    def __init__(self) -> None:
        self.nodes: dict[tuple[str, ...], _Node] = {}
        self.animation: bytes | None = None
        self._socket: zmq.Socket[bytes] | None = None
        self._zmq_url: str | None = None

    @property
    def connected(self) -> bool:
        return self._socket is not None

    def send(self, command: Any) -> None:
        data = command.lower()
        kind, path_str = data["type"], data["path"]
        # Single precision is what WebGL draws with; it halves the page.
        packed = umsgpack.packb(data, force_float_precision="single")
        self._store(kind, tuple(p for p in path_str.split("/") if p), data, packed)
        if self._socket is not None:
            self._request([kind.encode(), path_str.encode(), packed])

    def _store(self, kind: str, path: tuple[str, ...], data: dict[str, Any], packed: bytes) -> None:
        if kind == "set_animation":
            self.animation = packed
        elif kind == "delete":
            if not path:
                self.nodes.clear()
                self.animation = None
            for key in [k for k in self.nodes if k[: len(path)] == path]:
                del self.nodes[key]
        else:
            node = self.nodes.setdefault(path, _Node())
            if kind == "set_object":
                node.object = packed
            elif kind == "set_transform":
                node.transform = packed
            elif kind == "set_property":
                node.properties[data["property"]] = packed

    def commands(self) -> Iterator[tuple[bytes, bytes, bytes]]:
        """The stored scene as (type, path, packed command), in an order that rebuilds it."""
        for path, node in self.nodes.items():
            path_str = ("/" + "/".join(path)).encode()
            if node.object is not None:
                yield b"set_object", path_str, node.object
            for value in node.properties.values():
                yield b"set_property", path_str, value
            if node.transform is not None:
                yield b"set_transform", path_str, node.transform
        if self.animation is not None:
            yield b"set_animation", b"", self.animation

    def connect(self, zmq_url: str, timeout_s: float = 10.0) -> str:
        """Connect to a meshcat server, send it the stored scene; return its web URL."""
        self._zmq_url = zmq_url
        self._open_socket(zmq_url, timeout_s)
        web_url = self._request([b"url"]).decode()
        # As in meshcat's own client: asking for the URL before a browser connects leaves the
        # server's receive callback stuck until the client reconnects.
        self._open_socket(zmq_url, timeout_s)
        for kind, path, packed in self.commands():
            self._request([kind, path, packed])
        return web_url

    def _open_socket(self, zmq_url: str, timeout_s: float) -> None:
        self.disconnect()
        sock: zmq.Socket[bytes] = zmq.Context.instance().socket(zmq.REQ)
        sock.setsockopt(zmq.LINGER, 0)
        sock.setsockopt(zmq.RCVTIMEO, int(timeout_s * 1000))
        sock.setsockopt(zmq.SNDTIMEO, int(timeout_s * 1000))
        try:
            sock.connect(zmq_url)
        except zmq.ZMQError as e:
            sock.close()
            raise InputError(f"zmq_url: cannot connect to {zmq_url!r} ({e})") from e
        self._socket = sock

    def _request(self, frames: list[bytes]) -> bytes:
        assert self._socket is not None
        try:
            self._socket.send_multipart(frames)
            return bytes(self._socket.recv())
        except zmq.ZMQError as e:
            # A REQ socket that missed its reply cannot send again: drop it.
            self.disconnect()
            raise UvsoptError(
                f"the meshcat server at {self._zmq_url} did not answer ({e}); is it running?"
            ) from e

    def disconnect(self) -> None:
        if self._socket is not None:
            self._socket.close(linger=0)
            self._socket = None


# --------------------------------------------------------------------------- local server


class _LocalApplication(tornado.web.Application):
    """A tornado application that can only listen on 127.0.0.1 (tornado's default is all)."""

    def listen(self, port: int, address: str | None = None, **kwargs: Any) -> HTTPServer:
        self.http_server = super().listen(port, address=HOST, **kwargs)
        return self.http_server


class _QuietWebSocketHandler(zmqserver.WebSocketHandler):
    """meshcat's websocket handler without its prints on every browser connection."""

    def open(self) -> None:
        self.bridge.websocket_pool.add(self)
        self.bridge.send_scene(self)

    def on_close(self) -> None:
        self.bridge.websocket_pool.discard(self)


class _LocalBridge(zmqserver.ZMQWebSocketBridge):
    def make_app(self) -> _LocalApplication:
        return _LocalApplication([
            (r"/static/(.*)", zmqserver.StaticFileHandlerNoCache,
             {"path": zmqserver.VIEWER_ROOT, "default_filename": zmqserver.VIEWER_HTML}),
            (r"/", _QuietWebSocketHandler, {"bridge": self}),
        ], log_function=_log_request)


def _log_request(handler: tornado.web.RequestHandler) -> None:
    # tornado's access log warns on every 404 (a browser asks for /favicon.ico): debug here.
    logger.debug("%d %s", handler.get_status(), handler._request_summary())


def _free_ports(n: int) -> list[int]:
    socks = [socket.socket(socket.AF_INET, socket.SOCK_STREAM) for _ in range(n)]
    try:
        for s in socks:
            s.bind((HOST, 0))
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def _port_released(port: int) -> bool:
    """Whether nothing listens on 127.0.0.1:port (with SO_REUSEADDR only a listener blocks)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((HOST, port))
        except OSError:
            return False
        return True


class LocalServer:
    """meshcat's ZMQ-to-websocket bridge on 127.0.0.1, on an event loop in a daemon thread.

    A thread rather than meshcat's subprocess: it binds where we say, and it cannot outlive
    this process.
    """

    def __init__(self) -> None:
        self.zmq_url: str | None = None
        self.web_url: str | None = None
        self._bridge: _LocalBridge | None = None
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None
        self._ports: tuple[int, ...] = ()

    def start(self, timeout_s: float = 10.0, attempts: int = 3) -> None:
        for _ in range(attempts):
            # Another process can take a port between our probe and the bind: try again.
            zmq_port, web_port = _free_ports(2)
            ready = threading.Event()
            self._error = None
            thread = threading.Thread(
                target=self._run, args=(f"tcp://{HOST}:{zmq_port}", web_port, ready),
                name="uvsopt-meshcat-server", daemon=True,
            )
            thread.start()
            if not ready.wait(timeout_s):
                raise UvsoptError(f"the meshcat server did not start within {timeout_s} s")
            if self._error is None:
                self._thread = thread
                self._ports = (zmq_port, web_port)
                return
            thread.join(timeout_s)
            logger.debug("meshcat server failed to bind (%s); retrying", self._error)
        raise UvsoptError(f"could not start the meshcat server: {self._error}") from self._error

    def _run(self, zmq_url: str, web_port: int, ready: threading.Event) -> None:
        loop = asyncio.new_event_loop()
        asyncio.set_event_loop(loop)
        try:
            bridge = _LocalBridge(zmq_url=zmq_url, host=HOST, port=web_port)
        except (OSError, zmq.ZMQError) as e:
            self._error = e
            loop.close()
            ready.set()
            return
        self._bridge = bridge
        self.zmq_url, self.web_url = bridge.zmq_url, bridge.web_url
        ready.set()
        bridge.ioloop.start()
        bridge.ioloop.close(all_fds=True)

    def _shutdown(self) -> None:
        bridge = self._bridge
        assert bridge is not None
        for ws in list(bridge.websocket_pool):
            ws.close()
        bridge.app.http_server.stop()
        bridge.zmq_stream.close()
        bridge.ioloop.stop()

    def stop(self, timeout_s: float = 10.0) -> None:
        if self._bridge is None or self._thread is None:
            return
        self._bridge.ioloop.add_callback(self._shutdown)
        self._thread.join(timeout_s)
        if self._thread.is_alive():
            logger.warning("the meshcat server thread did not stop within %s s", timeout_s)
        # libzmq closes its listener in its own I/O thread, a few ms after the socket is closed:
        # wait for that, so that a closed viewer really listens nowhere.
        deadline = time.monotonic() + timeout_s
        while not all(map(_port_released, self._ports)) and time.monotonic() < deadline:
            time.sleep(0.002)
        self._bridge = None
        self._thread = None

