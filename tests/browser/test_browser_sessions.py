"""Sessions in Debian's headless Chromium: two tabs of one browser are two labs (one plays, the
other stays at t = 0 with its own λ), a reload resumes the tab's lab, and in lecture mode a
viewer's tab shows its controls disabled and follows the presenter's λ.

Deselect with ``-m "not browser"``.
"""

from __future__ import annotations

import re

import pytest

pytestmark = pytest.mark.browser

from playwright import sync_api

from headless import launch_chromium


def _time_shown(page) -> float:
    text = page.get_by_text(re.compile(r"^t = [0-9.]+ s")).first.inner_text(timeout=20_000)
    return float(re.search(r"t = ([0-9.]+) s", text).group(1))


def _lam_box(page, value: str):
    """The number box of the λ slider showing ``value`` (the only visible text box with it:
    speed shows 1, width 15, and λ starts at 10)."""
    page.wait_for_function(
        "v => [...document.querySelectorAll(\"input[type='text']\")].some(b => b.offsetParent && b.value === v)",
        arg=value, timeout=20_000)
    boxes = page.locator("input[type='text']")
    return next(boxes.nth(i) for i in range(boxes.count())
                if boxes.nth(i).is_visible() and boxes.nth(i).input_value() == value)


def test_two_tabs_of_one_browser_are_two_labs_and_a_reload_resumes(tmp_path):
    from fltve_lab.lab.app import serve

    lab = serve("planar6", port=0, block=False)
    expect = sync_api.expect
    try:
        with sync_api.sync_playwright() as playwright:
            browser = launch_chromium(playwright)
            context = browser.new_context(viewport={"width": 1400, "height": 900})  # one browser: shared cookies
            first, second = context.new_page(), context.new_page()
            for page in (first, second):
                page.goto(lab.url)
                page.get_by_role("button", name="Play", exact=True).wait_for(timeout=60_000)
            ids = [re.search(r"/s/([^/?]+)/", page.url).group(1) for page in (first, second)]
            assert ids[0] != ids[1], "each tab has its own session link"
            assert len(lab.sessions) == 2
            box = _lam_box(second, "10")
            box.fill("25")
            box.press("Enter")
            expect(second.get_by_text("h = λι = 25 × 0.01 = 0.25", exact=False).first).to_be_visible(timeout=20_000)
            first.get_by_role("button", name="Play", exact=True).click()
            expect(first.get_by_text(re.compile(r"^t = [1-9]\d*\.\d{3} s")).first).to_be_visible(timeout=30_000)
            assert _time_shown(second) == 0.0, "Play in one tab does not run the other tab's lab"
            expect(first.get_by_text("h = λι = 10 × 0.01 = 0.1", exact=False).first).to_be_visible()
            sessions = {s.session_id: s for s in lab.sessions.sessions()}
            assert sessions[ids[1]].engine.settings.lam == 25.0
            # A reload keeps the tab's URL, hence its lab: the clock goes on from where it was.
            before = _time_shown(first)
            first.reload()  # viser's client put ?websocket=<this page's own> in the URL: still this lab
            first.get_by_role("button", name="Play", exact=True).wait_for(timeout=60_000)
            assert re.search(r"/s/([^/?]+)/", first.url).group(1) == ids[0]
            expect(first.get_by_text(re.compile(r"^t = [0-9.]+ s")).first).to_be_visible(timeout=20_000)
            assert _time_shown(first) >= before
            assert len(lab.sessions) == 2
            first.screenshot(path=str(tmp_path / "session.png"))
            browser.close()
    finally:
        lab.stop()


def test_a_lecture_viewer_sees_its_controls_disabled_and_follows_the_presenter():
    from fltve_lab.lab.server import LabServer
    from fltve_lab.lab.settings import LabSettings
    from fltve_lab.model.robots import load_robot

    lab = LabServer(load_robot("planar6"), "127.0.0.1", 0, LabSettings(), 1.0, shared=True,
                    presenter_token="lecturer-token-1", local_presenter=False)
    expect = sync_api.expect
    base = f"http://127.0.0.1:{lab.port}/"
    try:
        with sync_api.sync_playwright() as playwright:
            browser = launch_chromium(playwright)
            presenter = browser.new_context(viewport={"width": 1400, "height": 900}).new_page()
            viewer = browser.new_context(viewport={"width": 1400, "height": 900}).new_page()
            presenter.goto(base + "?presenter=lecturer-token-1")
            presenter.get_by_role("button", name="Play", exact=True).wait_for(timeout=60_000)
            viewer.goto(base)
            expect(viewer.get_by_text("Following the presenter", exact=False).first).to_be_visible(timeout=60_000)
            # The viewer's checkboxes and dropdowns are disabled (the posture task and "keep h
            # when ι changes"; "Show baseline(s)" left alone as view-only); the Run buttons,
            # which viser cannot disable, are hidden.
            expect(viewer.locator("input.mantine-Checkbox-input[disabled]")).to_have_count(2, timeout=20_000)
            expect(viewer.locator("input.mantine-Select-input[disabled]").first).to_be_attached()
            expect(viewer.get_by_role("button", name="Play", exact=True)).to_be_hidden()
            expect(presenter.locator("input.mantine-Checkbox-input[disabled]")).to_have_count(0)
            # viser leaves a slider's number box enabled (its Slider.tsx does not pass
            # `disabled` on): what a viewer types there is refused by the server.
            typed = _lam_box(viewer, "10")
            typed.fill("50")
            typed.press("Enter")
            expect(viewer.get_by_text("Read-only", exact=False).first).to_be_visible(timeout=20_000)
            assert lab.engine.settings.lam == 10.0
            box = _lam_box(presenter, "10")
            box.fill("30")
            box.press("Enter")
            expect(viewer.get_by_text("h = λι = 30 × 0.01 = 0.3", exact=False).first).to_be_visible(timeout=20_000)
            _lam_box(viewer, "30")  # the viewer's box follows the presenter
            assert lab.engine.settings.lam == 30.0
            browser.close()
    finally:
        lab.stop()
