"""`fltve-lab serve` as a real subprocess on a free loopback port (issue 5).

It prints the URL; binds 127.0.0.1 by default; with ``--token`` the page needs the token
(403 without, 200 with ``?token=``); a websocket from a foreign Origin gets 403 while the
page's own origin connects; SIGINT stops it cleanly (exit status 0, "stopping" printed) and
frees the port. All traffic goes to 127.0.0.1.
"""

from __future__ import annotations

import os
import re
import select
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request

import pytest
from test_security import SUBPROTOCOL, open_ws  # the same handshake helpers as the security tests
from websockets.exceptions import InvalidStatus

START_TIMEOUT_S = 120.0  # the first start may compile the controllers
URL = re.compile(r"the lab is at (http://\S+)")
TOKEN = "abc12345"  # the shortest kind the lab accepts (8 characters)


def free_port() -> int:
    """A loopback port nothing listens on now (the OS picks it)."""
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def listening_addresses(port: int) -> list[str]:
    """Local IPv4/IPv6 addresses with a socket listening on ``port`` (Linux /proc/net/tcp*)."""
    found = []
    for table, width in (("/proc/net/tcp", 8), ("/proc/net/tcp6", 32)):
        with open(table) as rows:
            next(rows)
            for row in rows:
                local, state = row.split()[1], row.split()[3]
                address, _, hex_port = local.partition(":")
                if state == "0A" and int(hex_port, 16) == port:  # 0A = LISTEN
                    raw = bytes.fromhex(address)
                    # The kernel prints each 32-bit word in host (little-endian) byte order.
                    words = b"".join(raw[i:i + 4][::-1] for i in range(0, len(raw), 4))
                    found.append(socket.inet_ntop(socket.AF_INET if width == 8 else socket.AF_INET6, words))
    return sorted(found)


def port_is_free(port: int) -> bool:
    with socket.socket() as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as asyncio servers bind
        try:
            probe.bind(("127.0.0.1", port))
        except OSError:
            return False
        return True


class ServeProcess:
    """``python -m fltve_lab.cli serve ...`` with its output read line by line, bounded in time."""

    def __init__(self, *args: str):
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.process = subprocess.Popen(
            [sys.executable, "-m", "fltve_lab.cli", "serve", *args],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env,
        )
        self.lines: list[str] = []

    def wait_for_line(self, pattern: re.Pattern, timeout: float) -> re.Match:
        deadline = time.monotonic() + timeout
        stream = self.process.stdout
        assert stream is not None
        while time.monotonic() < deadline:
            ready, _, _ = select.select([stream], [], [], max(0.0, deadline - time.monotonic()))
            if not ready:
                break
            line = stream.readline()
            if not line:  # the process ended
                break
            self.lines.append(line.rstrip("\n"))
            match = pattern.search(line)
            if match:
                return match
        pytest.fail(f"no line matching {pattern.pattern!r} within {timeout} s; output:\n" + "\n".join(self.lines))

    def interrupt(self, timeout: float = 20.0) -> tuple[int, str]:
        """Ctrl+C: SIGINT, then the exit status and the rest of the output."""
        self.process.send_signal(signal.SIGINT)
        rest, _ = self.process.communicate(timeout=timeout)
        return self.process.returncode, rest

    def kill(self) -> None:
        if self.process.poll() is None:
            self.process.kill()
        self.process.communicate(timeout=10)


@pytest.fixture
def start_serve():
    started: list[ServeProcess] = []

    def start(*args: str) -> tuple[ServeProcess, str]:
        process = ServeProcess(*args)
        started.append(process)
        url = process.wait_for_line(URL, START_TIMEOUT_S).group(1)
        return process, url

    yield start
    for process in started:
        process.kill()


def status_of(url: str) -> int:
    try:
        with urllib.request.urlopen(url, timeout=10) as response:
            return response.status
    except urllib.error.HTTPError as error:
        return error.code


def test_serve_prints_the_url_binds_loopback_and_stops_on_sigint(start_serve):
    port = free_port()
    process, url = start_serve("--port", str(port))
    assert url == f"http://127.0.0.1:{port}/"  # --host 127.0.0.1 is the default
    # The URL comes first, before the controllers are built (cold start: the page is served at once).
    assert f"fltve-lab: the lab is at {url}  (robot planar6; Ctrl+C stops)" in process.lines
    assert status_of(url) == 200
    process.wait_for_line(re.compile(r"fltve-lab: controllers ready in \d+\.\d s"), START_TIMEOUT_S)
    assert process.lines.index(f"fltve-lab: the lab is at {url}  (robot planar6; Ctrl+C stops)") < process.lines.index(
        "fltve-lab: preparing the controllers (the first start compiles them); the page shows Play when ready")
    # Bound to 127.0.0.1 only (not 0.0.0.0 or ::), as the kernel's socket table shows.
    assert listening_addresses(port) == ["127.0.0.1"]
    code, rest = process.interrupt()
    assert code == 0, rest
    assert "fltve-lab: stopping" in rest
    assert "Traceback" not in rest
    assert port_is_free(port), "the port is still held after SIGINT"


@pytest.mark.parametrize(
    "args, message",
    [
        (("--token", "abc"), "access token must be 8 to 256 characters from A-Z a-z 0-9 . _ ~ - (got 3); "
                             "make_token() gives a good one"),
        (("--port", "99999"), "port must be an integer in 0–65535 (0 lets the OS choose), got 99999"),
        (("--port", "-1"), "port must be an integer in 0–65535 (0 lets the OS choose), got -1"),
        (("--allow-origin", "ftp://x"), "allowed origin 'ftp://x' is not of the form scheme://host[:port] "
                                        "(the scheme must be http or https), e.g. https://lab.example.org"),
    ],
)
def test_bad_serve_options_are_one_line_before_anything_starts(args, message):
    # "--token abc" would be guessed at once; port 99999 used to end in an OverflowError
    # traceback. Both are refused before a robot loads or viser binds and prints its banner.
    argv = [sys.executable, "-m", "fltve_lab.cli", "serve", "--port", str(free_port()), *args]
    result = subprocess.run(argv, capture_output=True, text=True, timeout=START_TIMEOUT_S)
    assert result.returncode == 2
    assert result.stderr == f"fltve-lab serve: error: {message}\n"
    assert result.stdout == ""  # no "preparing", no viser banner: nothing started


def test_token_is_required_for_the_page(start_serve):
    port = free_port()
    process, url = start_serve("--port", str(port), "--token", TOKEN)
    assert url == f"http://127.0.0.1:{port}/?token={TOKEN}"
    assert status_of(f"http://127.0.0.1:{port}/") == 403
    assert status_of(f"http://127.0.0.1:{port}/?token=abc12346") == 403
    assert status_of(f"http://127.0.0.1:{port}/?token={TOKEN}") == 200
    code, _ = process.interrupt()
    assert code == 0
    assert port_is_free(port)


def test_foreign_origin_websocket_gets_403_and_the_own_origin_connects(start_serve):
    port = free_port()
    process, _ = start_serve("--port", str(port))
    with pytest.raises(InvalidStatus) as info:
        open_ws(f"ws://127.0.0.1:{port}/", origin="http://evil.example")
    assert info.value.response.status_code == 403
    assert info.value.response.body.decode() == (
        "Forbidden: websocket connections from 'http://evil.example' are not allowed "
        f"(this page's origin is http://127.0.0.1:{port}; use --allow-origin for a reverse proxy).\n"
    )
    assert open_ws(f"ws://127.0.0.1:{port}/", origin=f"http://127.0.0.1:{port}") == "bytes"
    code, _ = process.interrupt()
    assert code == 0
    assert port_is_free(port)


def test_a_busy_port_is_refused_with_a_clear_message():
    with socket.socket() as other:
        other.bind(("127.0.0.1", 0))
        other.listen()
        busy = other.getsockname()[1]
        result = subprocess.run(
            [sys.executable, "-m", "fltve_lab.cli", "serve", "--port", str(busy)],
            capture_output=True, text=True, timeout=START_TIMEOUT_S,
        )
    assert result.returncode == 2
    assert result.stderr == (
        f"fltve-lab serve: error: port {busy} on 127.0.0.1 is already in use; stop the other server or choose "
        f"another port (e.g. fltve-lab serve --port {busy + 1})\n"
    )
