"""The live bridge's WebSocket front: the subprotocols Foxglove clients ask for, and a clear refusal otherwise.

foxglove-sdk's server accepts only the ``foxglove.sdk.v1`` subprotocol (its handshake answers anything else with
a bare HTTP 400). Clients of the older name, ``foxglove.websocket.v1`` (Lichtblick before 1.22, Foxglove Studio
before the SDK, roslibjs-foxglove, the ``foxglove-websocket`` Python client), speak the same protocol under the
older name: the SDK's own developers say the two are identical for now. So the bridge listens here, in front of
the SDK server (which listens on loopback only): a handshake that offers ``foxglove.sdk.v1`` passes unchanged;
one that offers only ``foxglove.websocket.v1`` reaches the SDK as ``foxglove.sdk.v1`` and is answered with the
name it asked for; after the handshake the bytes pass through untouched. Anything else (no subprotocol, another
one, a plain HTTP request such as a browser's) gets a 400 whose body says what to connect with.

Pure sockets and threads; :func:`rewrite_request` and :func:`rewrite_response` are the handshake, unit-tested.
"""

from __future__ import annotations

import logging
import socket
import threading
from collections.abc import Callable
from dataclasses import dataclass

log = logging.getLogger(__name__)

SDK_SUBPROTOCOL = "foxglove.sdk.v1"
LEGACY_SUBPROTOCOL = "foxglove.websocket.v1"
SUBPROTOCOLS = (SDK_SUBPROTOCOL, LEGACY_SUBPROTOCOL)
MAX_HEAD_BYTES = 16 * 1024  # an HTTP upgrade request is a few hundred bytes
HANDSHAKE_TIMEOUT_S = 10.0
_BUFFER = 256 * 1024


@dataclass(frozen=True)
class Handshake:
    """What to do with a client's upgrade request: forward ``request`` to the SDK and answer with ``answer`` as
    the subprotocol, or send ``refusal`` (a whole HTTP response) and close."""

    request: bytes = b""
    answer: str = ""
    refusal: bytes = b""
    reason: str = ""


def _refuse(reason: str, text: str) -> Handshake:
    body = (text + "\n").encode()
    head = (
        "HTTP/1.1 400 Bad Request\r\nContent-Type: text/plain; charset=utf-8\r\n"
        f"Content-Length: {len(body)}\r\nConnection: close\r\n\r\n"
    ).encode()
    return Handshake(refusal=head + body, reason=reason)


def _headers(head: bytes) -> tuple[str, list[tuple[str, str]]]:
    text = head.decode("latin-1")
    request_line, *lines = text.split("\r\n")
    headers = []
    for line in lines:
        if ":" in line:
            name, value = line.split(":", 1)
            headers.append((name.strip(), value.strip()))
    return request_line, headers


HOW = (
    "This is the harvest Foxglove bridge (Foxglove WebSocket protocol). Connect Foxglove to ws://HOST:PORT "
    f"(Open connection > Foxglove WebSocket); a client must ask for the subprotocol {SDK_SUBPROTOCOL} "
    f"(or {LEGACY_SUBPROTOCOL}). See docs/record.md, 'Live in Foxglove'."
)


def rewrite_request(head: bytes) -> Handshake:
    """The client's HTTP upgrade request (through the blank line) -> what to send the SDK, or the refusal."""
    request_line, headers = _headers(head)
    upgrade = any(n.lower() == "upgrade" and "websocket" in v.lower() for n, v in headers)
    if not upgrade:
        return _refuse("not_websocket", f"{request_line!r} is not a WebSocket upgrade. {HOW}")
    offered = [p.strip() for n, v in headers if n.lower() == "sec-websocket-protocol" for p in v.split(",")]
    offered = [p for p in offered if p]
    if SDK_SUBPROTOCOL in offered:
        return Handshake(request=head, answer=SDK_SUBPROTOCOL)
    if LEGACY_SUBPROTOCOL in offered:
        lines = [request_line] + [
            f"Sec-WebSocket-Protocol: {SDK_SUBPROTOCOL}" if n.lower() == "sec-websocket-protocol" else f"{n}: {v}"
            for n, v in headers
        ]
        return Handshake(request=("\r\n".join(lines) + "\r\n\r\n").encode("latin-1"), answer=LEGACY_SUBPROTOCOL)
    if not offered:
        return _refuse("no_subprotocol", f"the request asks for no WebSocket subprotocol. {HOW}")
    return _refuse(
        "bad_subprotocol", f"the request asks for {', '.join(offered)}, none of which this server speaks. {HOW}"
    )


def rewrite_response(head: bytes, answer: str) -> bytes:
    """The SDK's handshake response with the subprotocol the client asked for."""
    if answer == SDK_SUBPROTOCOL:
        return head
    status, headers = _headers(head)
    lines = [status] + [f"{n}: {answer}" if n.lower() == "sec-websocket-protocol" else f"{n}: {v}" for n, v in headers]
    return ("\r\n".join(lines) + "\r\n\r\n").encode("latin-1")


def _read_head(sock: socket.socket) -> tuple[bytes, bytes]:
    """(the HTTP head through its blank line, whatever came after it); ValueError when too long or cut."""
    data = b""
    while b"\r\n\r\n" not in data:
        if len(data) > MAX_HEAD_BYTES:
            raise ValueError("HTTP head too long")
        chunk = sock.recv(4096)
        if not chunk:
            raise ValueError("connection closed during the handshake")
        data += chunk
    end = data.index(b"\r\n\r\n") + 4
    return data[:end], data[end:]


def _pump(src: socket.socket, dst: socket.socket) -> None:
    try:
        while chunk := src.recv(_BUFFER):
            dst.sendall(chunk)
    except OSError:
        pass
    finally:
        for s in (dst, src):
            try:
                s.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass


class WebSocketFront:
    """Listens on ``host:port`` (0: any free port; :attr:`port` says which) and hands each accepted client to the
    SDK server at ``127.0.0.1:backend_port`` after :func:`rewrite_request`. ``on_refused(reason)`` counts a
    refused handshake (the bridge's health shows it)."""

    def __init__(
        self, host: str, port: int, backend_port: int, on_refused: Callable[[str], None] | None = None
    ) -> None:
        self.backend_port = backend_port
        self._on_refused = on_refused or (lambda _reason: None)
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        self._server = socket.create_server((host, port), family=family)
        self._server.settimeout(0.5)  # accept() wakes to see stop(): closing a socket does not interrupt it
        self.port = int(self._server.getsockname()[1])
        self._stop = threading.Event()
        self._conns: set[socket.socket] = set()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._accept_loop, name="foxglove-front", daemon=True)

    def start(self) -> WebSocketFront:
        self._thread.start()
        return self

    def _accept_loop(self) -> None:
        while not self._stop.is_set():
            try:
                client, _ = self._server.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            threading.Thread(target=self._serve, args=(client,), name="foxglove-client", daemon=True).start()

    def _track(self, *socks: socket.socket) -> None:
        with self._lock:
            self._conns.update(socks)

    def _serve(self, client: socket.socket) -> None:
        self._track(client)
        backend = None
        try:
            client.settimeout(HANDSHAKE_TIMEOUT_S)
            head, rest = _read_head(client)
            hs = rewrite_request(head)
            if hs.refusal:
                self._on_refused(hs.reason)
                log.info("refused a client: %s", hs.reason)
                client.sendall(hs.refusal)
                return
            backend = socket.create_connection(("127.0.0.1", self.backend_port), timeout=HANDSHAKE_TIMEOUT_S)
            self._track(backend)
            backend.sendall(hs.request + rest)
            answer, after = _read_head(backend)
            client.sendall(rewrite_response(answer, hs.answer) + after)
            client.settimeout(None)
            backend.settimeout(None)
            up = threading.Thread(target=_pump, args=(client, backend), name="foxglove-up", daemon=True)
            up.start()
            _pump(backend, client)
            up.join()
        except (OSError, ValueError) as exc:
            log.debug("client connection ended: %s", exc)
        finally:
            for s in (client, backend):
                if s is not None:
                    s.close()
                    with self._lock:
                        self._conns.discard(s)

    def stop(self) -> None:
        self._stop.set()
        self._server.close()
        with self._lock:
            conns = list(self._conns)
        for s in conns:
            try:
                s.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
        self._thread.join(timeout=2.0)
