"""The ``?websocket=`` takeover (issue 10) in Debian's headless Chromium.

viser's client connects to the websocket named in the page's ``?websocket=`` and runs every
script that server sends, so a hostile page could send the victim's tab to
``http://localhost:PORT/?websocket=ws://attacker/`` and drive the lab from its own origin.
A fake attacker server listens on another loopback port and counts every TCP connection:

* the lab refuses page URLs with ``?websocket=`` / ``?playbackPath=`` (400), also when a
  hostile page on another port navigates there;
* the Content-Security-Policy stops the connection even if such a page were rendered (the
  lab's own page and headers served at the hostile URL, via Playwright's routing);
* the page still renders with no other CSP violation (viser's data:/blob: loads work), and
  Play moves the time the page shows.
"""

from __future__ import annotations

import re
import socket
import threading
from pathlib import Path

import pytest

pytestmark = pytest.mark.browser

from playwright import sync_api

from headless import launch_chromium

SCREENSHOT = Path("/tmp/fltve_lab_issue10_csp.png")


class FakeAttacker:
    """A loopback TCP listener that counts the connections it is offered (any will do)."""

    def __init__(self):
        self.sock = socket.socket()
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen(16)
        self.sock.settimeout(0.2)
        self.port = self.sock.getsockname()[1]
        self.connections = 0
        self.stopping = threading.Event()
        self.thread = threading.Thread(target=self.accept, daemon=True)
        self.thread.start()

    def accept(self) -> None:
        while not self.stopping.is_set():
            try:
                connection, _ = self.sock.accept()
            except (TimeoutError, socket.timeout):
                continue
            except OSError:
                return
            self.connections += 1
            connection.close()

    def close(self) -> None:
        self.stopping.set()
        self.thread.join(2)
        self.sock.close()


@pytest.fixture
def lab():
    from fltve_lab.lab.app import serve

    server = serve("planar6", port=0, block=False, shared=True, draw="server")
    yield server
    server.stop()


@pytest.fixture
def attacker():
    fake = FakeAttacker()
    yield fake
    fake.close()


def test_a_page_url_pointing_the_client_elsewhere_connects_nowhere_and_the_lab_still_works(lab, attacker):
    expect = sync_api.expect
    hostile = f"ws://127.0.0.1:{attacker.port}/"
    with sync_api.sync_playwright() as playwright:
        browser = launch_chromium(playwright)
        try:
            page = browser.new_page(viewport={"width": 1400, "height": 900})
            violations: list[str] = []
            page.on("console", lambda message: violations.append(message.text)
                    if "Content Security Policy" in message.text else None)

            # 1. The server refuses the hostile URL outright, also when another site sends the tab there.
            response = page.goto(f"{lab.url}?websocket={hostile}")
            assert response.status == 400
            assert "does not accept ?websocket=" in page.content()
            response = page.goto(f"{lab.url}?playbackPath=http://127.0.0.1:{attacker.port}/x.viser")
            assert response.status == 400
            page.set_content(f'<a id="go" href="{lab.url}?websocket={hostile}">go</a>')
            with page.expect_navigation():
                page.click("#go")
            assert "does not accept ?websocket=" in page.content()

            # 2. The CSP alone: the lab's own page and headers, rendered at the hostile URL
            #    (Playwright serves them there). First, as a control, with the CSP stripped
            #    from every response: the client then does connect to the attacker.
            def lab_page(keep_csp: bool):
                def handle(route) -> None:  # one argument: Playwright passes the request to a second
                    target = lab.url if "?websocket=" in route.request.url else route.request.url
                    response = route.fetch(url=target)
                    headers = {k: v for k, v in response.headers.items()
                               if keep_csp or k.lower() != "content-security-policy"}
                    route.fulfill(response=response, headers=headers)
                return handle

            #    The control page connects to a listener of its own: its client retries about
            #    every second, and on a loaded machine a retry can arrive after the control
            #    phase ended, so one shared count could blame the CSP page for it.
            control = FakeAttacker()
            try:
                for keep_csp, listener in ((False, control), (True, attacker)):
                    page.route(f"http://127.0.0.1:{lab.port}/**", lab_page(keep_csp))
                    page.goto(f"{lab.url}?websocket=ws://127.0.0.1:{listener.port}/")
                    page.wait_for_timeout(3000)  # the client retries its websocket about every second
                    page.unroute(f"http://127.0.0.1:{lab.port}/**")
                    if keep_csp:
                        assert attacker.connections == 0, "the CSP let the page connect to the attacker"
                    else:
                        assert control.connections > 0, "control: without the CSP the client connects"
                page.goto("about:blank")
            finally:
                control.close()

            # 3. The real lab page: renders with no CSP violation at all, and works.
            violations.clear()
            page.goto(lab.url)
            play = page.get_by_role("button", name="Play", exact=True)
            play.wait_for(timeout=60_000)
            expect(page.locator(".uplot")).to_have_count(3, timeout=20_000)
            expect(page.get_by_text(re.compile(r"t = 0\.000 s")).first).to_be_visible(timeout=20_000)
            play.click()
            expect(page.get_by_text(re.compile(r"t = [1-9]\d*\.\d{3} s")).first).to_be_visible(timeout=30_000)
            page.get_by_role("button", name="Pause", exact=True).click()
            # A value typed into λ's box passes the server's checks and shows in the page.
            boxes = page.locator("input[type='text']")
            lam_box = next(boxes.nth(i) for i in range(boxes.count())
                           if boxes.nth(i).is_visible() and boxes.nth(i).input_value() == "10")
            lam_box.fill("12.5")
            lam_box.press("Enter")
            expect(page.get_by_text("h = λι = 12.5 × 0.01 = 0.125").first).to_be_visible(timeout=20_000)
            assert lab.engine.settings.lam == 12.5 and lab.inputs.refusals == {}
            page.wait_for_timeout(1500)  # let the scene's meshes and the charts draw
            page.screenshot(path=str(SCREENSHOT))
            assert violations == []  # viser's data:/blob: loads and its own websocket are allowed
            # (the client's websocket runs in a worker, whose console Playwright does not
            # report: the attacker's listener above is the evidence for the refused connection)
            assert attacker.connections == 0
            assert lab.engine.latest.time > 1.0
        finally:
            browser.close()
