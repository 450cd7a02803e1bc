"""The lecturer's first view, second round (issue 15): side-by-side arms, the drag target's
reachable region, accessible names and tooltips, framing at 1024 × 768, the paused readout.

Each test reads what the page shows (pixels of the 3-D canvas, positions projected with the
camera the tab itself reports, text, Playwright's accessibility tree); waits poll for a
condition with generous timeouts (the machine is shared), never for a fixed time.
"""

from __future__ import annotations

import re

import numpy as np
import pytest

pytestmark = pytest.mark.browser

from playwright import sync_api

from headless import launch_chromium
import lab_page
import io

from PIL import Image

from lab_page import blue_mask, choose, click_run, project, purple_mask, wait_time_beyond

expect = sync_api.expect
CANVAS_JS = ("() => { const c = [...document.querySelectorAll('canvas')].find(c => c.width > 0 && !c.closest('.uplot'));"
             " return c.getBoundingClientRect().toJSON(); }")


@pytest.fixture(scope="module")
def lab():
    from fltve_lab.lab.app import serve

    server = serve("planar6", port=0, block=False)
    yield server
    server.stop()


@pytest.fixture(scope="module")
def browser():
    with sync_api.sync_playwright() as playwright:
        chromium = launch_chromium(playwright)
        yield chromium
        chromium.close()


@pytest.fixture
def tabs():
    """Tabs a test opens, closed after it (software WebGL in every open tab would slow the next)."""
    opened: list = []
    yield opened
    for page in opened:
        page.close()


def _open(browser, lab, width: int, height: int, tabs: list):
    """A fresh tab (its own session), its session's view and the server's handle of the tab."""
    known = set(lab.server.get_clients())
    page = browser.new_page(viewport={"width": width, "height": height})
    tabs.append(page)
    page.set_default_timeout(120_000)  # software WebGL on a shared machine: clicks can wait long
    page.goto(lab.url)
    page.get_by_role("button", name="Play", exact=True).wait_for(timeout=120_000)
    client = next(c for i, c in lab.server.get_clients().items() if i not in known)
    session = next(session for session in lab.sessions.sessions() if client.client_id in session.views)
    return page, session.views[client.client_id], client, session.engine


def _framed(page, view, client, timeout: float = 60_000) -> dict:
    """Wait until the tab has reported its canvas and the lab has framed the arms for it."""
    page.wait_for_function(CANVAS_JS.replace("return c.getBoundingClientRect().toJSON();", "return c.width > 0;"),
                           timeout=timeout)
    rect = page.evaluate(CANVAS_JS)
    expected = rect["width"] / rect["height"]
    deadline = 0
    while True:  # poll the server's state (no wall-clock assertion: the loop only waits)
        scene, framed = view.scene, view.scene.framed
        if scene.view_shape is not None and framed is not None and framed[1] is not None \
                and abs(framed[1] / expected - 1) < 0.03 \
                and np.linalg.norm(np.asarray(client.camera.position) - framed[0]) < 1e-3 * np.linalg.norm(framed[0]):
            return rect
        deadline += 1
        assert deadline < timeout / 100, (f"the lab never framed the arms for a {expected:.3f} canvas: it framed for "
                                          f"{framed and framed[1]} (reported {scene.view_shape}), the camera is at "
                                          f"{client.camera.position}, the lab put it at {framed and framed[0]}")
        page.wait_for_timeout(100)


def _view_pixels(page, rect: dict) -> np.ndarray:
    """The 3-D view's pixels (H × W × 3), clipped from a page screenshot at the canvas' place
    (the page's own compositing, notifications over the canvas included)."""
    clip = {key: rect[key] for key in ("x", "y", "width", "height")}
    return np.asarray(Image.open(io.BytesIO(page.screenshot(clip=clip, timeout=120_000))).convert("RGB"))


def _tips(view, engine) -> np.ndarray:
    """The arms' end effectors where the scene draws them (m; FLTVE first)."""
    snapshot = engine.latest
    return np.array([arm.link_points[-1] + offset for arm, offset in zip(snapshot.arms, view.scene.arm_offsets())])


def _arm_points(view, engine) -> np.ndarray:
    snapshot = engine.latest
    return np.vstack([arm.link_points + offset for arm, offset in zip(snapshot.arms, view.scene.arm_offsets())])


def test_side_by_side_shows_both_arms_apart_at_t0_and_overlay_puts_them_together(lab, browser, tabs):
    """Item 1: at t = 0 the overlay shows one arm (the conventional ghost on FLTVE); side by
    side, the default, shows two, labelled, their tips hundreds of pixels apart."""
    page, view, client, engine = _open(browser, lab, 1600, 1000, tabs)
    rect = _framed(page, view, client)
    expect(page.locator(f'[id="{lab_page.control_id(page, "Baseline arms")}"]')).to_have_value("side by side")
    tips = project(_tips(view, engine), client.camera, rect["width"], rect["height"])
    apart = float(np.linalg.norm(tips[0] - tips[1]))
    assert apart >= 250, f"side by side, the tips are only {apart:.0f} px apart"
    pixels = _view_pixels(page, rect)
    blue, purple = blue_mask(pixels), purple_mask(pixels)
    assert blue.mean() > 0.004 and purple.mean() > 0.004, (blue.mean(), purple.mean())
    centres = [np.mean(np.nonzero(mask)[1]) for mask in (blue, purple)]
    assert centres[1] - centres[0] >= 250, f"the purple arm's pixels are centred {centres[1] - centres[0]:.0f} px right of the blue"
    for arm, tip in zip(("FLTVE (18)", "conventional (19)"), tips):
        assert 0 <= tip[0] <= rect["width"] and 0 <= tip[1] <= rect["height"], f"{arm}'s tip off the view: {tip}"
    # everything of the baseline moved with it: its limit marks, trace and its own path and target
    offset = view.scene.arm_offsets()[1]
    assert offset[0] > 2.0 and view.scene.copies[0].visible
    np.testing.assert_allclose(view.scene.copies[0].position, offset)
    traces = view.scene.traces  # each lifted alike over the grid; FLTVE's stands at the origin
    np.testing.assert_allclose(np.subtract(traces[1].position, traces[0].position), offset)

    choose(page, "Baseline arms", "overlay")
    page.wait_for_function("() => true")
    for _ in range(600):
        if not np.any(view.scene.arm_offsets()[1]):
            break
        page.wait_for_timeout(100)
    rect = _framed(page, view, client)
    tips = project(_tips(view, engine), client.camera, rect["width"], rect["height"])
    assert np.linalg.norm(tips[0] - tips[1]) < 1.0, "overlaid, the arms coincide at t = 0"
    assert not view.scene.copies[0].visible


def test_dragging_the_target_outside_the_band_warns_before_release(lab, browser, tabs):
    """Item 2: the green dots show what FLTVE reaches inside ±15° with the posture task; a
    1.3 m drag to the right leaves them, and the page says so while the button is still down."""
    page, view, client, engine = _open(browser, lab, 1600, 1000, tabs)
    choose(page, "Path l_d(t)", "drag target (gizmo)")
    for _ in range(600):
        if view.scene.region is not None and view.scene.gizmo.visible:
            break
        page.wait_for_timeout(100)
    rect = _framed(page, view, client)
    region = view.scene.region
    target = np.asarray(engine.latest.target_scene, dtype=float)
    assert region.reachable(target[:2]), "the start target is inside the band's region"
    assert not region.reachable(target[:2] + [1.3, 0.0]), "1.3 m to the right is outside it (±15°, posture on)"
    start = np.asarray(view.scene.gizmo.position, dtype=float)
    for attempt in range(3):  # a press that misses the gizmo's arrow orbits the camera instead: press again
        grab, goal = project(np.array([target + [0.4, 0, 0], target + [1.7, 0, 0]]), client.camera, rect["width"], rect["height"])
        grab, goal = grab + [rect["x"], rect["y"]], goal + [rect["x"], rect["y"]]
        page.mouse.move(*grab)
        page.mouse.down()
        page.mouse.move(*goal, steps=12)
        for _ in range(50):  # the server hears of the drag when the client sends the gizmo's pose
            if np.linalg.norm(np.asarray(view.scene.gizmo.position, dtype=float) - start) > 0.5:
                break
            page.wait_for_timeout(100)
        else:  # project again from the camera the tab now reports (the missed press may have moved it)
            page.mouse.up()
            page.wait_for_timeout(500)
            continue
        break
    assert np.linalg.norm(np.asarray(view.scene.gizmo.position, dtype=float) - start) > 0.5, \
        f"three presses at the gizmo's x arrow did not drag it (it stays at {view.scene.gizmo.position})"
    warning = page.get_by_text("Target outside FLTVE's reach inside its band")
    expect(warning).to_be_visible(timeout=60_000)  # the button is still down
    # The text follows the gizmo at the panel's refresh rate: wait for the one of its last position.
    for _ in range(300):
        shown = float(re.search(r"([\d.]+) m beyond the green dots",
                                page.get_by_text("m beyond the green dots").inner_text()).group(1))
        expected = region.distance(np.asarray(view.scene.gizmo.position, dtype=float)[:2])
        if abs(shown - expected) <= 0.006:
            break
        page.wait_for_timeout(100)
    np.testing.assert_allclose(shown, expected, atol=0.006)
    page.mouse.up()
    page.mouse.move(*grab)  # back inside: the warning goes
    page.mouse.down()
    start = project(np.asarray(view.scene.gizmo.position, dtype=float)[None] + [0.4, 0, 0], client.camera,
                    rect["width"], rect["height"])[0] + [rect["x"], rect["y"]]
    page.mouse.up()
    page.mouse.move(*start)
    page.mouse.down()
    page.mouse.move(*grab, steps=12)
    expect(warning).to_have_count(0, timeout=60_000)
    page.mouse.up()


def test_sliders_and_number_boxes_have_names_and_a_press_closes_a_tooltip(lab, browser, tabs):
    """Item 3: viser's sliders had no accessible name (aria-label=""), their number boxes none,
    and a tooltip stayed over the control after a click."""
    page, view, client, engine = _open(browser, lab, 1600, 1000, tabs)
    for label in ("Speed (sim s / wall s)", "λ (1/s)", "Home gain c (1/s)", "Limit width ± (°)"):
        slider = page.get_by_role("slider", name=label, exact=True)
        expect(slider).to_have_count(1, timeout=60_000)
        box = page.get_by_role("textbox", name=f"{label}, value", exact=True)
        expect(box).to_have_count(1)
        expect(box).to_have_value(slider.get_attribute("aria-valuenow"))
    expect(page.get_by_role("checkbox", name="Posture task Σq̇ = 0 (layer 4)")).to_have_count(1)
    posture = page.get_by_role("checkbox", name="Posture task Σq̇ = 0 (layer 4)")
    tooltip = page.locator(".mantine-Tooltip-tooltip", has_text="Layer 4 of FLTVE")
    posture.hover()
    expect(tooltip).to_be_visible(timeout=30_000)
    posture.click()
    expect(tooltip).to_be_hidden(timeout=30_000)
    posture.click()  # back on: the lab's own state is as before
    # another control's tooltip still opens after the press
    page.get_by_role("checkbox", name="Keep h = λι when ι changes").hover()
    expect(page.locator(".mantine-Tooltip-tooltip", has_text="The paper varies ι at a fixed h")).to_be_visible(timeout=30_000)


def _relative_luminance(rgb: tuple[float, float, float]) -> float:
    """WCAG 2 relative luminance of an sRGB colour (0–255 channels)."""
    linear = [c / 12.92 if c <= 0.03928 else ((c + 0.055) / 1.055) ** 2.4 for c in np.asarray(rgb) / 255.0]
    return 0.2126 * linear[0] + 0.7152 * linear[1] + 0.0722 * linear[2]


def test_control_labels_meet_the_normal_text_contrast(lab, browser, tabs):
    """Medium item: viser draws control labels in Mantine's "dimmed" grey (3.3:1 on the white
    panel); a lecture's back row needs at least WCAG AA's 4.5:1 for text of this size."""
    page, view, client, engine = _open(browser, lab, 1600, 1000, tabs)
    expect(page.get_by_role("slider", name="λ (1/s)", exact=True)).to_have_count(1, timeout=60_000)
    for label in ("λ (1/s)", "Speed (sim s / wall s)", "Path l_d(t)", "Posture task Σq̇ = 0 (layer 4)"):
        colour = page.locator("label[for]", has_text=label).first.evaluate("e => getComputedStyle(e).color")
        rgb = tuple(float(v) for v in re.findall(r"[\d.]+", colour)[:3])
        ratio = (1.0 + 0.05) / (_relative_luminance(rgb) + 0.05)  # on the panel's white
        assert ratio >= 4.5, f"{label!r} is drawn in {colour}: contrast {ratio:.2f}:1 on white"


def test_at_1024x768_every_arm_lies_inside_the_3d_view(lab, browser, tabs):
    """Item 4: the 336-px view between the panels used to cut the arm off; now the camera is
    framed for the tab's own canvas and the arms stand one below the other there."""
    page, view, client, engine = _open(browser, lab, 1024, 768, tabs)
    rect = _framed(page, view, client)
    assert rect["width"] < 0.5 * rect["height"], rect  # the narrow view this is about
    points = project(_arm_points(view, engine), client.camera, rect["width"], rect["height"])
    low, high = points.min(axis=0), points.max(axis=0)
    assert low[0] >= 0 and low[1] >= 0 and high[0] <= rect["width"] and high[1] <= rect["height"], (
        f"the arms span x {low[0]:.0f}..{high[0]:.0f}, y {low[1]:.0f}..{high[1]:.0f} in a "
        f"{rect['width']:.0f} × {rect['height']:.0f} view")
    assert high[1] - low[1] >= 0.5 * rect["height"], "the arms fill the view's height"
    pixels = _view_pixels(page, rect)
    edge = np.zeros(pixels.shape[:2], bool)
    edge[:, :3] = edge[:, -3:] = True
    assert not np.any((blue_mask(pixels) | purple_mask(pixels)) & edge), "an arm touches the view's side"
    assert purple_mask(pixels).mean() > 0.002 and blue_mask(pixels).mean() > 0.002
    # the third chart is on the page (the plot panel scrolls)
    third = page.locator(".uplot").nth(2)
    third.scroll_into_view_if_needed()
    expect(third).to_be_in_viewport()


def test_the_readout_says_paused_while_the_lab_is_paused(lab, browser, tabs):
    """Item 5: the readout's state row said "running" while the clock stood still."""
    page, view, client, engine = _open(browser, lab, 1280, 800, tabs)
    row = page.get_by_role("row").filter(has_text=re.compile(r"^\s*state"))
    expect(row).to_have_text(re.compile(r"^\s*state\s*paused\s*paused\s*$"), timeout=60_000)
    click_run(page, "Play")
    wait_time_beyond(page, 0.2)
    expect(row).to_have_text(re.compile(r"^\s*state\s*running\s*running\s*$"), timeout=60_000)
    click_run(page, "Pause")
    expect(row).to_have_text(re.compile(r"^\s*state\s*paused\s*paused\s*$"), timeout=60_000)
    assert not engine.settings.playing
