"""fltve_lab.lab.security on a bare viser server: origins, hosts, token, share tunnel, port.

All traffic goes to 127.0.0.1. The share tunnel class is replaced by a spy in every test, so
no test can open a real tunnel even if hardening failed.
"""

from __future__ import annotations

import asyncio
import http.client
import socket
import threading
import time

import msgspec
import pytest
import viser
import viser._viser
from doubles import eventually
from viser import _messages
from websockets.asyncio.client import connect
from websockets.datastructures import Headers
from websockets.exceptions import ConnectionClosed, InvalidStatus

from fltve_lab.errors import ConfigurationError
from fltve_lab.lab import policy, security
from fltve_lab.lab.policy import is_loopback, make_token, normalize_origin, page_url, token_cookie_name
from fltve_lab.lab.security import Guard, HardeningError, harden

SUBPROTOCOL = f"viser-v{viser.__version__}"
TOKEN = "s3cret-token_for.tests"


class SpyTunnel:
    """Stands in for viser's ViserTunnel: records construction, never touches the network."""

    created: list[tuple] = []

    def __init__(self, *args, **kwargs):
        SpyTunnel.created.append(args)

    def get_status(self) -> str:
        return "failed"  # makes request_share_url() return at once

    def get_url(self) -> None:
        return None

    def close(self) -> None:
        pass

    def on_connect(self, callback):
        return callback

    def on_disconnect(self, callback):
        return callback


@pytest.fixture(autouse=True)
def spy_tunnel(monkeypatch):
    SpyTunnel.created = []
    monkeypatch.setattr(viser._viser, "ViserTunnel", SpyTunnel)
    return SpyTunnel


@pytest.fixture
def bare_server():
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield server
    server.stop()


def ws_url(server: viser.ViserServer, query: str = "") -> str:
    return f"ws://127.0.0.1:{server.get_port()}/{query}"


def own_origin(server: viser.ViserServer) -> str:
    return f"http://127.0.0.1:{server.get_port()}"


async def _open(url: str, origin: str | None, headers: dict | None = None) -> str:
    """Open a viser websocket, read the first message, return its type."""
    async with connect(url, origin=origin, subprotocols=[SUBPROTOCOL], additional_headers=headers, open_timeout=5) as ws:
        raw = await asyncio.wait_for(ws.recv(), timeout=5)
    return type(raw).__name__


def open_ws(url: str, origin: str | None = None, headers: dict | None = None) -> str:
    return asyncio.run(_open(url, origin, headers))


def refused(url: str, origin: str | None = None, headers: dict | None = None) -> tuple[int, str]:
    """Status and body of a websocket handshake that must be refused."""
    with pytest.raises(InvalidStatus) as info:
        open_ws(url, origin, headers)
    response = info.value.response
    return response.status_code, response.body.decode()


def http_get(server: viser.ViserServer, path: str = "/", headers: dict | None = None) -> tuple[int, dict, bytes]:
    connection = http.client.HTTPConnection("127.0.0.1", server.get_port(), timeout=5)
    try:
        connection.request("GET", path, headers=headers or {})
        response = connection.getresponse()
        return response.status, {k.lower(): v for k, v in response.getheaders()}, response.read()
    finally:
        connection.close()


def raw_handshake(server: viser.ViserServer, headers: dict, extra: str = "") -> tuple[int, str]:
    """Send a websocket upgrade request byte for byte (exact headers); return status and body."""
    lines = [
        "GET / HTTP/1.1",
        "Upgrade: websocket",
        "Connection: Upgrade",
        "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==",
        "Sec-WebSocket-Version: 13",
        f"Sec-WebSocket-Protocol: {SUBPROTOCOL}",
        *(f"{k}: {v}" for k, v in headers.items()),
    ]
    head, body = raw_response(server, ("\r\n".join(lines) + "\r\n" + extra + "\r\n").encode())
    return int(head.split()[1]), body


def raw_response(server: viser.ViserServer, request: bytes) -> tuple[str, str]:
    """Send ``request`` byte for byte; return the answer's head (status line and headers) and
    what of its body arrived with it."""
    with socket.create_connection(("127.0.0.1", server.get_port()), timeout=5) as sock:
        sock.sendall(request)
        data = b""
        while b"\r\n\r\n" not in data:
            chunk = sock.recv(65536)
            if not chunk:
                break
            data += chunk
    head, _, body = data.partition(b"\r\n\r\n")
    return head.decode(errors="replace"), body.decode(errors="replace")


# -- the gaps, shown on an unhardened server (so the tests below can fail) ---------------------


def test_unhardened_viser_accepts_a_foreign_origin_and_opens_a_share_tunnel(bare_server, spy_tunnel):
    assert open_ws(ws_url(bare_server), origin="http://evil.example") == "bytes"

    async def ask_for_share() -> None:
        async with connect(ws_url(bare_server), origin="http://evil.example", subprotocols=[SUBPROTOCOL]) as ws:
            await ws.send(msgspec.msgpack.encode({"type": "ShareUrlRequest"}))
            await asyncio.sleep(0.2)

    asyncio.run(ask_for_share())
    assert eventually(lambda: spy_tunnel.created)
    assert spy_tunnel.created == [("share.viser.studio", bare_server.get_port())]


def test_viser_binds_all_interfaces_by_default():
    import inspect

    assert inspect.signature(viser.ViserServer.__init__).parameters["host"].default == "0.0.0.0"


# -- Origin ------------------------------------------------------------------------------------


def test_foreign_origin_gets_403_while_the_pages_own_origin_connects(bare_server):
    guard = harden(bare_server)
    port = bare_server.get_port()
    status, body = refused(ws_url(bare_server), origin="http://evil.example")
    assert status == 403
    assert body == (
        "Forbidden: websocket connections from 'http://evil.example' are not allowed "
        f"(this page's origin is http://127.0.0.1:{port}; use --allow-origin for a reverse proxy).\n"
    )
    assert guard.refusals["origin"] == 1
    assert open_ws(ws_url(bare_server), origin=own_origin(bare_server)) == "bytes"


def test_same_host_other_port_is_a_foreign_origin(bare_server):
    harden(bare_server)
    port = bare_server.get_port()
    # Another local web server (e.g. a dev server on :3000) is a different origin.
    status, _ = refused(ws_url(bare_server), origin=f"http://127.0.0.1:{port + 1}")
    assert status == 403
    status, _ = refused(ws_url(bare_server), origin=f"https://127.0.0.1:{port}")
    assert status == 403


def test_null_origin_is_refused(bare_server):
    harden(bare_server)
    status, body = refused(ws_url(bare_server), origin="null")
    assert status == 403
    assert body.startswith("Forbidden: websocket connections from 'null' are not allowed")


def test_handshake_without_origin_connects(bare_server):
    # Non-browser clients (scripts, the soak test) send no Origin; browsers always do.
    harden(bare_server)
    assert open_ws(ws_url(bare_server), origin=None) == "bytes"


def test_allowed_origin_of_a_reverse_proxy_connects(bare_server):
    guard = harden(bare_server, allowed_origins=["https://Lab.Example.org"])
    assert open_ws(ws_url(bare_server), origin="https://lab.example.org:443") == "bytes"
    status, _ = refused(ws_url(bare_server), origin="https://other.example.org")
    assert status == 403
    assert guard.allowed_origins == frozenset({"https://lab.example.org:443"})


def test_connection_made_before_hardening_is_closed(bare_server):
    async def scenario() -> int:
        async with connect(ws_url(bare_server), origin="http://evil.example", subprotocols=[SUBPROTOCOL]) as ws:
            await asyncio.wait_for(ws.recv(), timeout=5)
            await asyncio.get_running_loop().run_in_executor(None, harden, bare_server)
            with pytest.raises(ConnectionClosed) as info:
                while True:
                    await asyncio.wait_for(ws.recv(), timeout=5)
            return info.value.rcvd.code

    assert asyncio.run(scenario()) == 1008


# -- Host (DNS rebinding) ----------------------------------------------------------------------


def test_rebinding_host_header_gets_403(bare_server):
    guard = harden(bare_server)
    port = bare_server.get_port()
    status, _, body = http_get(bare_server, headers={"Host": f"attacker.example:{port}"})
    assert status == 403
    assert body.decode() == (
        f"Forbidden: this lab only answers to localhost, not to Host 'attacker.example:{port}' "
        "(add the origin with --allow-origin if a reverse proxy forwards it).\n"
    )
    # The rebinding page's websocket would carry matching Origin and Host: still refused.
    status, _ = raw_handshake(bare_server, {"Host": f"attacker.example:{port}", "Origin": f"http://attacker.example:{port}"})
    assert status == 403
    # Two Host headers (request smuggling tricks) are refused, not a server error.
    status, _ = raw_handshake(bare_server, {"Host": f"localhost:{port}"}, extra=f"Host: attacker.example:{port}\r\n")
    assert status == 403
    assert guard.refusals["host"] == 3
    # The same raw request with the lab's own Host and Origin is accepted (101 Switching Protocols).
    status, _ = raw_handshake(bare_server, {"Host": f"localhost:{port}", "Origin": f"http://localhost:{port}"})
    assert status == 101
    assert http_get(bare_server, headers={"Host": f"localhost:{port}"})[0] == 200


def test_non_loopback_bind_accepts_any_host():
    # Bound to all interfaces the lab is reached by the machine's name or address; only the
    # token can protect it there (the CLI generates one).
    guard = Guard(port=8080, loopback_bind=False)
    assert guard.check("/", Headers({"Host": "lab-pc.local:8080"})) is None
    refusal = guard.check("/", Headers({"Host": "lab-pc.local:8080", "Upgrade": "websocket", "Origin": "http://evil.example"}))
    assert refusal is not None and refusal.reason == "origin"


def test_reverse_proxy_preserving_host_passes_the_host_check():
    guard = Guard(port=8080, loopback_bind=True, allowed_origins=["https://lab.example.org"])
    headers = Headers({"Host": "lab.example.org", "Upgrade": "websocket", "Origin": "https://lab.example.org"})
    assert guard.check("/", headers) is None
    assert guard.check("/", Headers({"Host": "other.example.org"})).reason == "host"


# -- share tunnel ------------------------------------------------------------------------------


def test_share_request_from_a_client_opens_no_tunnel(bare_server, spy_tunnel):
    guard = harden(bare_server)

    async def ask_for_share() -> None:
        async with connect(ws_url(bare_server), origin=own_origin(bare_server), subprotocols=[SUBPROTOCOL]) as ws:
            await ws.send(msgspec.msgpack.encode({"type": "ShareUrlRequest"}))
            await asyncio.sleep(0.3)

    asyncio.run(ask_for_share())
    assert eventually(lambda: guard.refusals["share"] == 1)
    time.sleep(0.2)  # viser's handler ran on a pool thread; give a late one the chance to show
    assert spy_tunnel.created == []
    assert bare_server._share_tunnel is None
    # Server-side calls are refused too.
    assert bare_server.request_share_url() is None
    assert spy_tunnel.created == []
    assert guard.refusals["share"] == 2


def test_allow_share_keeps_viser_share_behaviour(bare_server, spy_tunnel):
    harden(bare_server, allow_share=True)
    assert bare_server.request_share_url(verbose=False) is None  # the spy "fails" at once
    assert spy_tunnel.created == [("share.viser.studio", bare_server.get_port())]


# -- token -------------------------------------------------------------------------------------


def test_token_required_for_the_page(bare_server):
    guard = harden(bare_server, token=TOKEN)
    expected = (
        "Forbidden: this lab needs its access token; open the URL that fltve-lab serve printed "
        "(it ends in ?token=...).\n"
    )
    status, _, body = http_get(bare_server, "/")
    assert (status, body.decode()) == (403, expected)
    assert http_get(bare_server, "/?token=wrong-token-value")[0] == 403
    assert http_get(bare_server, f"/?token={TOKEN}x")[0] == 403
    assert guard.refusals["token"] == 3

    status, headers, body = http_get(bare_server, f"/?token={TOKEN}")
    assert status == 200
    assert body.startswith(b"<!doctype html>")
    cookie = f"{token_cookie_name(bare_server.get_port())}={TOKEN}"
    assert headers["set-cookie"] == f"{cookie}; Path=/; HttpOnly; SameSite=Strict"
    assert headers["cache-control"] == "no-store"
    # A reload without the query string works with the cookie alone.
    assert http_get(bare_server, "/", headers={"Cookie": f"other=1; {cookie}"})[0] == 200
    assert http_get(bare_server, "/", headers={"Cookie": f"{token_cookie_name(1)}={TOKEN}"})[0] == 403


def test_token_required_for_the_websocket(bare_server):
    harden(bare_server, token=TOKEN)
    origin = own_origin(bare_server)
    status, body = refused(ws_url(bare_server), origin=origin)
    assert status == 403
    assert body.startswith("Forbidden: this lab needs its access token")
    # What the browser sends after loading the page: the cookie (the client drops the query).
    cookie = {"Cookie": f"{token_cookie_name(bare_server.get_port())}={TOKEN}"}
    assert open_ws(ws_url(bare_server), origin=origin, headers=cookie) == "bytes"
    # What a script may send instead.
    assert open_ws(ws_url(bare_server, f"?token={TOKEN}"), origin=None) == "bytes"
    # The token does not excuse a foreign origin.
    status, _ = refused(ws_url(bare_server), origin="http://evil.example", headers=cookie)
    assert status == 403


def test_page_carries_security_headers(bare_server):
    harden(bare_server)
    status, headers, _ = http_get(bare_server, "/")
    assert status == 200
    assert headers["x-frame-options"] == "DENY"
    port = bare_server.get_port()
    assert headers["content-security-policy"] == (
        f"connect-src 'self' ws://127.0.0.1:{port} wss://127.0.0.1:{port} data: blob:; "
        "frame-ancestors 'none'; base-uri 'self'; form-action 'self'; object-src 'none'"
    )
    assert headers["referrer-policy"] == "no-referrer"
    assert headers["server"] == "fltve-lab"  # no product versions
    assert "set-cookie" not in headers


def test_csp_names_the_host_the_page_was_loaded_from_and_the_allowed_proxy(bare_server):
    harden(bare_server, allowed_origins=["https://lab.example.org"])
    port = bare_server.get_port()
    _, headers, _ = http_get(bare_server, "/", headers={"Host": f"localhost:{port}"})
    connect_src = headers["content-security-policy"].split(";")[0].split()
    assert connect_src == [
        "connect-src", "'self'", f"ws://localhost:{port}", f"wss://localhost:{port}",
        "https://lab.example.org:443", "wss://lab.example.org:443", "data:", "blob:",
    ]


def test_page_urls_that_redirect_the_client_elsewhere_are_refused(bare_server):
    # viser's client connects to ?websocket= and replays ?playbackPath= (App.tsx): a hostile
    # link to the lab with either would run the attacker's scripts in the lab's origin.
    guard = harden(bare_server)
    for query, names in (("?websocket=ws://127.0.0.1:1/", "?websocket="),
                         ("?playbackPath=http://127.0.0.1:1/x.viser", "?playbackPath="),
                         ("?darkMode&websocket=ws://x&playbackPath=y", "?websocket= or ?playbackPath=")):
        status, headers, body = http_get(bare_server, "/" + query)
        assert status == 400
        assert body.decode() == (
            f"Bad request: this lab does not accept {names} in its URL (it would connect the page to "
            "another server); open the URL that fltve-lab serve printed.\n"
        )
        assert headers["x-frame-options"] == "DENY" and "connect-src" in headers["content-security-policy"]
    assert guard.refusals["query"] == 3
    assert http_get(bare_server, "/?darkMode")[0] == 200  # other viser parameters still work


def test_websockets_own_refusals_carry_the_security_headers(bare_server):
    harden(bare_server)
    port = bare_server.get_port()
    # An upgrade without Sec-WebSocket-Key: websockets itself answers 400, after our hooks.
    request = (f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
               "Connection: Upgrade\r\n\r\n").encode()
    head = raw_response(bare_server, request)[0]
    assert head.startswith("HTTP/1.1 400 Bad Request")
    assert "X-Frame-Options: DENY" in head and "Content-Security-Policy: connect-src 'self'" in head
    assert "Server: fltve-lab\r\n" in head and "websockets/" not in head


def test_a_non_ascii_byte_in_the_token_gives_a_clean_403_with_the_headers(bare_server):
    guard = harden(bare_server, token=TOKEN)
    port = bare_server.get_port()
    head = raw_response(bare_server, b"GET /?token=\xff\xfe HTTP/1.1\r\nHost: 127.0.0.1:%d\r\n\r\n" % port)[0]
    assert head.startswith("HTTP/1.1 403 Forbidden")  # was a 500 from UnicodeEncodeError
    assert "X-Frame-Options: DENY" in head
    assert guard.refusals["token"] == 1


def test_a_malformed_cookie_from_another_app_does_not_hide_the_token(bare_server):
    harden(bare_server, token=TOKEN)
    cookie = f"{token_cookie_name(bare_server.get_port())}={TOKEN}"
    # SimpleCookie gives up on the whole header at the first cookie it cannot parse.
    for header in (f'broken="a\\b; {cookie}', f"x=[1,2]; {cookie}", f"=junk; ;; {cookie}; z"):
        assert http_get(bare_server, "/", headers={"Cookie": header})[0] == 200, header
    assert http_get(bare_server, "/", headers={"Cookie": 'broken="a\\b; other=1'})[0] == 403


def test_cookie_values():
    name = "fltve_lab_token_8080"
    assert policy.cookie_values([f'a=1; {name}="q-1"; b', f"{name}=q-2"], name) == ["q-1", "q-2"]
    assert policy.cookie_values(["garbage without equals", f" {name} = v "], name) == ["v"]


def test_an_allowed_origin_matches_its_scheme_and_port_only():
    guard = Guard(port=8080, loopback_bind=True, allowed_origins=["https://lab.example.org"])

    def upgrade(host: str, origin: str):
        return guard.check("/", Headers({"Host": host, "Upgrade": "websocket", "Origin": origin}))

    assert upgrade("lab.example.org", "https://lab.example.org") is None
    assert upgrade("lab.example.org:443", "https://lab.example.org:443") is None
    # Another port of that host is not the proxy: its Host and its own origin are refused.
    assert guard.check("/", Headers({"Host": "lab.example.org:9999"})).reason == "host"
    assert upgrade("lab.example.org:9999", "http://lab.example.org:9999").reason == "host"
    # Through the proxy's host, only the allowed origin itself (not http on port 80).
    refusal = upgrade("lab.example.org", "http://lab.example.org")
    assert refusal.reason == "origin"
    assert "this page's origin is https://lab.example.org:443" in refusal.message


def test_a_client_message_larger_than_the_cap_closes_only_that_connection(bare_server):
    harden(bare_server)

    async def scenario() -> int:
        async with connect(ws_url(bare_server), subprotocols=[SUBPROTOCOL], max_size=None) as ws:
            await asyncio.wait_for(ws.recv(), timeout=5)
            await ws.send(msgspec.msgpack.encode({"type": "ShareUrlRequest", "pad": "x" * security.MAX_MESSAGE_BYTES}))
            with pytest.raises(ConnectionClosed) as info:
                while True:
                    await asyncio.wait_for(ws.recv(), timeout=5)
            return info.value.rcvd.code

    assert asyncio.run(scenario()) == 1009  # "message too big"
    assert open_ws(ws_url(bare_server)) == "bytes"  # others still connect


# -- lifecycle and internals -------------------------------------------------------------------


def test_stop_frees_the_port():
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    harden(server, token=TOKEN)
    port = server.get_port()
    open_ws(ws_url(server, f"?token={TOKEN}"))
    server.stop()
    # Viser silently moves to the next port when its port is taken, so a new server landing
    # on the same port proves the old one let go of it.
    again = viser.ViserServer(host="127.0.0.1", port=port, verbose=False)
    try:
        assert again.get_port() == port
    finally:
        again.stop()
    probe = socket.socket()
    probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as asyncio servers bind
    try:
        probe.bind(("127.0.0.1", port))
    finally:
        probe.close()


def test_harden_twice_is_refused(bare_server):
    harden(bare_server)
    with pytest.raises(HardeningError, match=r"^this viser server is already hardened$"):
        harden(bare_server)


def test_viser_internals_are_where_harden_expects(bare_server):
    """Fails loudly when a viser upgrade moves a hook harden() relies on (tested: 1.1.1)."""
    ws_server = security.find_websocket_server(bare_server)
    assert ws_server.process_request.__name__ == "viser_http_server"
    assert _messages.ShareUrlRequest in bare_server._websock_server._incoming_handlers
    assert "share.viser.studio" in viser._viser.ViserServer.request_share_url.__code__.co_consts
    # The token cookie exists because the client builds its websocket URL without the query.
    import inspect
    from pathlib import Path

    source = Path(inspect.getfile(viser)).parent / "client" / "src" / "App.tsx"
    if source.exists():
        assert 'server = server.split("?")[0];' in source.read_text()


def test_serve_policy_checks_port_token_and_origins_and_tokens_a_network_bind():
    from fltve_lab.lab.policy import serve_policy

    for port in (99999, -1, 8080.0, True):
        with pytest.raises(ConfigurationError) as info:
            serve_policy("127.0.0.1", port)
        assert str(info.value) == f"port must be an integer in 0–65535 (0 lets the OS choose), got {port!r}"
    with pytest.raises(ConfigurationError, match=r"^access token must be 8 to 256 characters"):
        serve_policy("127.0.0.1", 8080, token="short")
    assert serve_policy("127.0.0.1", 0) == ("127.0.0.1", 0, None, False, ())
    network = serve_policy("0.0.0.0", 8080, allowed_origins="https://Lab.Example.org")
    assert network.token_generated and policy.TOKEN_PATTERN.fullmatch(network.token)
    assert network.allowed_origins == ("https://lab.example.org:443",)
    assert serve_policy("0.0.0.0", 8080).token != network.token  # fresh each start
    assert serve_policy("0.0.0.0", 8080, token="mine-1234") == ("0.0.0.0", 8080, "mine-1234", False, ())


def test_harden_refuses_changed_internals(bare_server, monkeypatch):
    ws_server = security.find_websocket_server(bare_server)
    monkeypatch.setattr(ws_server, "process_request", lambda connection, request: None)
    with pytest.raises(HardeningError, match=r"^viser \S+ has the HTTP hook .*, not its viser_http_server; cannot wrap"):
        harden(bare_server)


def test_two_servers_are_hardened_independently(spy_tunnel):
    first = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    second = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        harden(first, token=TOKEN)
        assert http_get(second, "/")[0] == 200
        assert http_get(first, "/")[0] == 403
    finally:
        first.stop()
        second.stop()


# -- helpers -----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "host, expected",
    [
        ("127.0.0.1", True),
        ("127.8.9.10", True),
        ("::1", True),
        ("[::1]", True),
        ("localhost", True),
        ("LOCALHOST.", True),
        ("lab.localhost", True),
        ("0.0.0.0", False),
        ("::", False),
        ("", False),
        ("192.168.1.20", False),
        ("localhost.evil.example", False),
        ("127.0.0.1.nip.io", False),
    ],
)
def test_is_loopback(host, expected):
    assert is_loopback(host) is expected


def test_normalize_origin():
    assert normalize_origin("HTTP://LocalHost") == "http://localhost:80"
    assert normalize_origin("https://lab.example.org/") == "https://lab.example.org:443"
    assert normalize_origin("http://[::1]:8080") == "http://[::1]:8080"
    with pytest.raises(ConfigurationError) as info:
        normalize_origin("https://lab.example.org/lab")
    assert str(info.value) == (
        "allowed origin 'https://lab.example.org/lab' is not of the form scheme://host[:port] "
        "(an origin has no path, query or fragment), e.g. https://lab.example.org"
    )
    for bad, problem in [
        ("*", "the scheme must be http or https"),
        ("https://*.example.org", "wildcards are not allowed"),
        ("ws://lab.example.org", "the scheme must be http or https"),
        ("https://lab.example.org:http", "it needs a host and an optional numeric port"),
    ]:
        with pytest.raises(ConfigurationError, match=problem):
            normalize_origin(bad)


def test_bad_token_is_a_configuration_error(bare_server):
    with pytest.raises(ConfigurationError) as info:
        harden(bare_server, token="short")
    assert str(info.value) == (
        "access token must be 8 to 256 characters from A-Z a-z 0-9 . _ ~ - (got 5); make_token() gives a good one"
    )
    with pytest.raises(ConfigurationError, match="got 12"):
        harden(bare_server, token="has space &x")
    # Nothing was installed by the failed calls.
    assert security.find_websocket_server(bare_server).process_request.__name__ == "viser_http_server"


def test_make_token_is_random_and_url_safe():
    tokens = {make_token() for _ in range(50)}
    assert len(tokens) == 50
    assert all(policy.TOKEN_PATTERN.fullmatch(t) and len(t) == 32 for t in tokens)


def test_page_url():
    assert page_url("127.0.0.1", 8080) == "http://127.0.0.1:8080/"
    assert page_url("::1", 8080, "abc12345") == "http://[::1]:8080/?token=abc12345"


def test_concurrent_handshakes_are_all_decided(bare_server):
    guard = harden(bare_server)
    results: list[str] = []
    lock = threading.Lock()

    def attempt(origin: str) -> None:
        try:
            outcome = open_ws(ws_url(bare_server), origin=origin)
        except InvalidStatus as error:
            outcome = str(error.response.status_code)
        with lock:
            results.append(outcome)

    threads = [threading.Thread(target=attempt, args=(o,)) for o in [own_origin(bare_server), "http://evil.example"] * 4]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(10)
    assert sorted(results) == ["403"] * 4 + ["bytes"] * 4
    assert guard.refusals["origin"] == 4


# -- in a real browser (headless Chromium) ------------------------------------------------------


@pytest.fixture
def chromium():
    from playwright import sync_api

    from headless import launch_chromium

    with sync_api.sync_playwright() as playwright:
        browser = launch_chromium(playwright)
        context = browser.new_context()  # one context: the lab's cookie is visible to later pages
        try:
            yield context
        finally:
            context.close()
            browser.close()


@pytest.fixture
def hostile_site():
    """A web page on another loopback port that tries to script the lab's websocket."""
    import http.server

    pages: dict[str, str] = {}

    class Handler(http.server.BaseHTTPRequestHandler):
        def do_GET(self):
            body = pages.get("/", "").encode()
            self.send_response(200)
            self.send_header("Content-Type", "text/html")
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, *args):
            pass

    site = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    thread = threading.Thread(target=site.serve_forever, daemon=True)
    thread.start()
    yield site, pages
    site.shutdown()
    site.server_close()


@pytest.mark.browser
def test_browser_page_with_token_connects_and_a_hostile_page_is_refused(bare_server, chromium, hostile_site):
    guard = harden(bare_server, token=TOKEN)
    lab = chromium.new_page()
    lab.goto(page_url("127.0.0.1", bare_server.get_port(), TOKEN))
    # The client drops the query string from its websocket URL: only the cookie can carry the
    # token, so a connected client proves the cookie path works in a real browser.
    assert eventually(lambda: len(bare_server.get_clients()) == 1, timeout=20)
    assert guard.refusals == {}

    site, pages = hostile_site
    pages["/"] = (
        "<html><body><script>"
        f"const ws = new WebSocket('ws://127.0.0.1:{bare_server.get_port()}/', ['{SUBPROTOCOL}']);"
        "ws.onopen = () => { document.title = 'OPEN'; };"
        "ws.onerror = () => { document.title = 'REFUSED'; };"
        "</script></body></html>"
    )
    hostile = chromium.new_page()
    hostile.goto(f"http://127.0.0.1:{site.server_address[1]}/")
    hostile.wait_for_function("document.title !== ''", timeout=10_000)
    assert hostile.title() == "REFUSED"
    # Same site (ports do not count), so the browser sent the lab's cookie: the Origin check,
    # not the token, is what stopped it.
    assert guard.refusals == {"origin": 1}
    assert len(bare_server.get_clients()) == 1
