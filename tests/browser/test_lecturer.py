"""The lab as a lecturer sees it (issue 15), in Debian's headless Chromium.

Each test reads what the page shows: every chart's uPlot x-window against its own data, the
values controls and readouts display after rapid changes, the pixels of the 3-D view after a
robot switch, and the explanation text when FLTVE leaves its band. Driven only through the
page (labels, clicks, keys); waits are for conditions.
"""

from __future__ import annotations

import re

import pytest

pytestmark = pytest.mark.browser

from playwright import sync_api

from headless import launch_chromium
import lab_page
from lab_page import (
    assert_windows_cover_data,
    canvas_pixels,
    charts,
    choose,
    click_run,
    blue_fraction,
    number_box,
    slider_thumb,
    type_number,
    wait_charts,
    wait_time_beyond,
)

expect = sync_api.expect


@pytest.fixture
def lab():
    from fltve_lab.lab.app import serve

    server = serve("planar6", port=0, block=False)
    yield server
    server.stop()


@pytest.fixture
def browser():
    with sync_api.sync_playwright() as playwright:
        chromium = launch_chromium(playwright)
        yield chromium
        chromium.close()


def _open(browser, lab, width: int = 1600, height: int = 1000) -> sync_api.Page:
    page = browser.new_page(viewport={"width": width, "height": height})
    page.goto(lab.url)
    page.get_by_role("button", name="Play", exact=True).wait_for(timeout=90_000)
    return page


def _newest(page: sync_api.Page) -> float:
    return max(c["last"] for c in charts(page) if c["visible"])


def _advanced_beyond(page: sync_api.Page, seconds: float) -> list[dict]:
    """Charts once every visible one has data newer than ``seconds`` (the transition is drawn)."""
    return wait_charts(page, f"c.last > {seconds}")


def test_every_chart_shows_its_newest_data_after_every_transition(lab, browser):
    """Item 1 (and 3): tab switches, a fresh load, a path restart, "Joints shown", a task change
    and a robot switch; after each, every visible chart's x window covers all its data."""
    page = _open(browser, lab)
    type_number(page, "Speed (sim s / wall s)", 4)
    click_run(page, "Play")
    shown = _advanced_beyond(page, 12.0)
    assert_windows_cover_data(shown, "playing")

    page.get_by_role("tab", name="Limits & slack").click()
    newest = _newest(page)
    assert_windows_cover_data(_advanced_beyond(page, newest + 2.0), "on Limits & slack")
    page.get_by_role("tab", name="Live plots").click()
    newest = _newest(page)
    assert_windows_cover_data(_advanced_beyond(page, newest + 2.0), "back on Live plots")

    fresh = _open(browser, lab)  # a fresh load (its own session once tabs have sessions)
    type_number(fresh, "Speed (sim s / wall s)", 4)
    click_run(fresh, "Play")
    assert_windows_cover_data(_advanced_beyond(fresh, 3.0), "fresh load")
    fresh.close()

    choose(page, "Path l_d(t)", "circle (r = 0.5 m)")  # restarts from t = 0
    wait_charts(page, "c.first < 0.5 && c.last > 2.0")
    assert_windows_cover_data(charts(page), "after a path restart")

    choose(page, "Joints shown", "q2 (joint2)")
    newest = _newest(page)
    assert_windows_cover_data(_advanced_beyond(page, newest + 2.0), "after Joints shown")

    page.get_by_text("Beyond the paper", exact=True).first.click()
    choose(page, "Layer-4 task · at once", "lock joint k")
    newest = _newest(page)
    assert_windows_cover_data(_advanced_beyond(page, newest + 2.0), "after a task change")

    choose(page, "Robot · restarts", "planar3")
    expect(page.get_by_text(re.compile(r"FLTVE lab.*planar3"))).to_be_visible(timeout=60_000)
    click_run(page, "Play")
    wait_charts(page, "c.first < 0.5 && c.last > 2.0")
    assert_windows_cover_data(charts(page), "after a robot switch")


def test_a_robot_switch_keeps_both_arms_in_the_switching_tab(lab, browser):
    """Item 3: after each switch the tab that switched shows the arm (pixels of FLTVE's blue,
    the colour no other scene object has) and its header names the robot."""
    page = _open(browser, lab, 1280, 800)
    page.get_by_text("Beyond the paper", exact=True).first.click()
    fltve0 = blue_fraction(canvas_pixels(page))
    # side by side (the default) the view holds two arms, each about 0.6 % of a 1280 × 800 view
    assert fltve0 > 0.003, f"FLTVE arm hardly visible at the start ({fltve0:.4f} of the view)"
    for robot in ("planar3", "planar12", "planar6"):
        choose(page, "Robot · restarts", robot)
        expect(page.get_by_text(re.compile(rf"FLTVE lab · {robot}\b"))).to_be_visible(timeout=60_000)
        page.wait_for_function(
            "() => { const t = window.__viserSceneTree.getState(); return Object.keys(t).some(k => k.includes('/fltve/')); }",
            timeout=60_000,
        )
        pixels = canvas_pixels(page)
        fltve = blue_fraction(pixels)
        assert fltve > 0.25 * fltve0, f"after switching to {robot} the FLTVE arm covers {fltve:.4f} of the view (start {fltve0:.4f})"


def _h_line(page: sync_api.Page) -> str:
    return page.get_by_text(re.compile(r"h = λι = ")).first.inner_text()


def test_fifty_rapid_changes_all_take_effect(lab, browser):
    """Item 2: 10 typed widths, 50 λ key presses and 51 posture clicks as fast as the browser sends them; the
    page ends showing the last of each, in the control and in the engine's own readouts."""
    page = _open(browser, lab, 1280, 800)
    for typed in ("5000", "20000"):  # beyond the slider's 300: refused, and not left shown
        box = number_box(page, "λ (1/s)")
        box.fill(typed)
        expect(page.get_by_text(f"'λ (1/s)': {typed} is outside [0.5, 300]").first).to_be_visible(timeout=30_000)
        expect(box).to_have_value("10")
    click_run(page, "Play")  # the display rewrites controls from the engine all along
    widths = [16 + i for i in range(9)] + [33]
    box = number_box(page, "Limit width ± (°)")
    for width in widths:  # each one restarts both controllers
        box.fill(str(width))
    box.blur()
    thumb = slider_thumb(page, "λ (1/s)")
    thumb.focus()
    for _ in range(50):
        page.keyboard.press("ArrowRight")  # step 0.5: 10 → 35
    posture = page.get_by_label("Posture task Σq̇ = 0 (layer 4)")
    for _ in range(51):
        posture.click()  # on → off in the end
    # The h line is rewritten from the engine's settings: 35 × 0.01 is what the engine runs.
    expect(page.get_by_text(re.compile(r"h = λι = 35 × 0\.01 = 0\.35"))).to_be_visible(timeout=30_000)
    expect(number_box(page, "λ (1/s)")).to_have_value("35")
    expect(posture).not_to_be_checked()
    expect(number_box(page, "Limit width ± (°)")).to_have_value("33")
    page.get_by_text("Beyond the paper", exact=True).first.click()
    expect(page.get_by_text("Layer 4 off: FLTVE has no A q̇ + B q = d row.")).to_be_visible(timeout=30_000)
    # and it stays so: later frames have not put an older value back
    click_run(page, "Pause")
    click_run(page, "Reset")
    click_run(page, "Step")
    expect(page.get_by_text(re.compile(r"step k = 1\b")).first).to_be_visible(timeout=30_000)
    expect(number_box(page, "λ (1/s)")).to_have_value("35")
    expect(number_box(page, "Limit width ± (°)")).to_have_value("33")
    expect(posture).not_to_be_checked()


def test_leaving_the_band_is_explained_and_iota_keeps_h(lab, browser):
    """Item 4: the circle at ±15° with the posture task sends FLTVE out of its band; the page
    says why and what would help. Changing ι keeps h = λι (the paper varies ι at fixed h)."""
    page = _open(browser, lab, 1280, 800)
    choose(page, "ι (sampling gap, s)", "0.1")
    expect(page.get_by_text(re.compile(r"h = λι = 1 × 0\.1 = 0\.1\b"))).to_be_visible(timeout=30_000)
    expect(number_box(page, "λ (1/s)")).to_have_value("1")
    choose(page, "ι (sampling gap, s)", "0.01")
    expect(page.get_by_text(re.compile(r"h = λι = 10 × 0\.01 = 0\.1\b"))).to_be_visible(timeout=30_000)

    choose(page, "Path l_d(t)", "circle (r = 0.5 m)")
    type_number(page, "Speed (sim s / wall s)", 4)
    click_run(page, "Play")
    why = page.get_by_text(re.compile(r"FLTVE left its ±15° band"))
    expect(why).to_be_visible(timeout=90_000)
    text = why.locator("xpath=..").inner_text()  # the paragraph around the bold line
    assert "cannot be met inside this band" in text, text
    assert re.search(r"wider band", text) and re.search(r"posture task off", text), text
    # the suggested preset is one of the page's presets and, applied, keeps FLTVE inside
    choose(page, "Preset", "circle: ±45°, posture on")
    expect(number_box(page, "Limit width ± (°)")).to_have_value("45")
    expect(why).to_be_hidden(timeout=30_000)


def test_a_lam_drag_applies_on_release_and_the_layout_stays_still(lab, browser):
    """Item 5: dragging λ from 10 to 100 changes nothing the controllers run until the slider
    is still (the settle clock is frozen during the drag, so the check does not depend on how
    fast the browser moves); the alert that h = 1 then brings does not move the slider."""
    now = [0.0]
    lab.inputs.clock = lambda: now[0]
    page = _open(browser, lab, 1280, 800)
    type_number(page, "Speed (sim s / wall s)", 1)
    now[0] += 10.0  # the speed applies
    click_run(page, "Play")
    wait_time_beyond(page, 0.5)
    thumb = slider_thumb(page, "λ (1/s)")
    thumb.scroll_into_view_if_needed()
    track = page.locator(f'[id="{lab_page.control_id(page, "λ (1/s)")}"]').bounding_box()
    start = thumb.bounding_box()
    y = start["y"] + start["height"] / 2
    page.mouse.move(start["x"] + start["width"] / 2, y)
    page.mouse.down()
    for lam in range(30, 101, 5):  # λ ∈ [0.5, 300] across the track
        page.mouse.move(track["x"] + track["width"] * (lam - 0.5) / 299.5, y)
        expect(number_box(page, "λ (1/s)")).not_to_have_value("10")  # the slider follows the pointer
    mid = _h_line(page)
    assert "h = λι = 10 × 0.01 = 0.1" in mid, mid  # the value in force has not changed mid-drag
    assert "paused" not in page.get_by_text(re.compile("^state")).first.locator("xpath=..").inner_text()
    page.mouse.up()
    dragged = float(number_box(page, "λ (1/s)").input_value())
    assert 90 <= dragged <= 110, dragged
    before = thumb.bounding_box()["y"]
    now[0] += 1.0  # still for longer than SETTLE_S: the drag's last value applies
    expect(page.get_by_text(re.compile(rf"h = λι = {dragged:g} × 0\.01"))).to_be_visible(timeout=30_000)
    expect(page.get_by_text("outside the stable range").first).to_be_visible(timeout=30_000)
    expect(page.get_by_text(re.compile(r"FLTVE \(18\) paused")).first).to_be_visible(timeout=60_000)
    assert thumb.bounding_box()["y"] == before, "the alert moved the slider under the pointer"
