"""`harvest foxglove` takes both subprotocol names Foxglove clients ask for, foxglove.sdk.v1 and the older
foxglove.websocket.v1 (the SDK alone answered the older name, and no subprotocol, with a bare HTTP 400), and
answers any other request with a 400 that says what to connect with."""

from __future__ import annotations

import json
import socket
import sys

import pytest

from harvest_record.ws_front import (
    LEGACY_SUBPROTOCOL,
    SDK_SUBPROTOCOL,
    rewrite_request,
    rewrite_response,
)
from tests.conftest import spawn
from tests.helpers import free_port, wait_until

UPGRADE = (
    "GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
    "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n{extra}\r\n"
)


def _req(protocols: str | None) -> bytes:
    return UPGRADE.format(extra=f"Sec-WebSocket-Protocol: {protocols}\r\n" if protocols else "").encode()


def test_the_handshake_maps_the_older_name_and_refuses_the_rest():
    hs = rewrite_request(_req(f"{SDK_SUBPROTOCOL}, {LEGACY_SUBPROTOCOL}"))
    assert hs.answer == SDK_SUBPROTOCOL and hs.request == _req(f"{SDK_SUBPROTOCOL}, {LEGACY_SUBPROTOCOL}")
    hs = rewrite_request(_req(LEGACY_SUBPROTOCOL))
    assert hs.answer == LEGACY_SUBPROTOCOL and f"Sec-WebSocket-Protocol: {SDK_SUBPROTOCOL}\r\n".encode() in hs.request
    assert hs.request.endswith(b"\r\n\r\n") and LEGACY_SUBPROTOCOL.encode() not in hs.request
    response = (
        f"HTTP/1.1 101 Switching Protocols\r\nUpgrade: websocket\r\nSec-WebSocket-Protocol: {SDK_SUBPROTOCOL}\r\n\r\n"
    )
    back = rewrite_response(response.encode(), LEGACY_SUBPROTOCOL)
    assert back == response.replace(SDK_SUBPROTOCOL, LEGACY_SUBPROTOCOL).encode()
    for protocols, reason in ((None, "no_subprotocol"), ("mqtt", "bad_subprotocol")):
        hs = rewrite_request(_req(protocols))
        assert hs.reason == reason and hs.refusal.startswith(b"HTTP/1.1 400 Bad Request\r\n")
        assert SDK_SUBPROTOCOL.encode() in hs.refusal and b"docs/record.md" in hs.refusal
    hs = rewrite_request(b"GET / HTTP/1.1\r\nHost: x\r\n\r\n")  # a browser opening the URL
    assert hs.reason == "not_websocket" and b"is not a WebSocket upgrade" in hs.refusal


@pytest.mark.integration
def test_live_bridge_serves_both_names_and_explains_a_refusal(router_endpoint):
    pytest.importorskip("foxglove")
    websockets = pytest.importorskip("websockets.sync.client")
    port = free_port()
    proc = spawn(sys.executable, "-m", "harvest_record", "foxglove", "--port", str(port), "--connect", router_endpoint,
                 "--robot", "fx")  # fmt: skip

    def listening() -> bool:
        with socket.socket() as s:
            s.settimeout(0.2)
            return s.connect_ex(("127.0.0.1", port)) == 0

    try:
        wait_until(listening, what="the bridge's WebSocket port", proc=proc)
        for asked, expect in (
            ([LEGACY_SUBPROTOCOL], LEGACY_SUBPROTOCOL),
            ([SDK_SUBPROTOCOL], SDK_SUBPROTOCOL),
            ([SDK_SUBPROTOCOL, LEGACY_SUBPROTOCOL], SDK_SUBPROTOCOL),
        ):
            with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=asked, open_timeout=10) as ws:
                assert ws.subprotocol == expect
                info = json.loads(ws.recv(timeout=10))  # the protocol's first message, from the SDK
                assert info["op"] == "serverInfo" and info["name"] == "harvest fx"
        with pytest.raises(Exception) as refused:
            websockets.connect(f"ws://127.0.0.1:{port}", open_timeout=10)
        assert "400" in str(refused.value)
        with socket.create_connection(("127.0.0.1", port), timeout=10) as s:  # what that client was told
            s.sendall(_req(None))
            reply = b""
            while chunk := s.recv(4096):
                reply += chunk
        assert reply.startswith(b"HTTP/1.1 400") and b"asks for no WebSocket subprotocol" in reply
        assert SDK_SUBPROTOCOL.encode() in reply and LEGACY_SUBPROTOCOL.encode() in reply
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=15)
        except Exception:
            proc.kill()
