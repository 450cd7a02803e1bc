"""Reading and driving the lab's page in Playwright the way a person does (issue 15).

Everything here goes through the page: controls are found by their visible labels, values
are read from what the page shows (uPlot's own scales and data through viser's
``window.__viserTestpoints.uplots``, text, pixels of the 3-D canvas). Waits are for
conditions, never fixed sleeps.
"""

from __future__ import annotations

import io
import re

import numpy as np
from PIL import Image
from playwright import sync_api

CHARTS_JS = """() => {
  const registry = (window.__viserTestpoints || {}).uplots || {};
  return Object.values(registry).map((point) => {
    const chart = point.chart;
    const xs = chart.data[0];
    return {
      title: (chart.root.querySelector('.u-title') || {}).textContent || '',
      min: chart.scales.x.min, max: chart.scales.x.max,
      first: xs.length ? xs[0] : null, last: xs.length ? xs[xs.length - 1] : null,
      points: xs.length, width: chart.width, visible: chart.root.offsetParent !== null,
    };
  });
}"""
"""Every mounted chart: its x-scale window, the x extent of its data, and whether it is shown."""


def charts(page: sync_api.Page) -> list[dict]:
    """The page's uPlot charts (see :data:`CHARTS_JS`)."""
    return page.evaluate(CHARTS_JS)


def wait_charts(page: sync_api.Page, predicate_js: str, timeout: float = 60_000) -> list[dict]:
    """Wait until every *visible* chart satisfies ``predicate_js`` (a JS expression of ``c``,
    the chart's dict from :data:`CHARTS_JS`), then return all charts."""
    page.wait_for_function(
        f"() => {{ const cs = ({CHARTS_JS})().filter(c => c.visible); return cs.length > 0 && cs.every(c => {predicate_js}); }}",
        timeout=timeout,
    )
    return charts(page)


def assert_windows_cover_data(shown: list[dict], context: str) -> None:
    """Every visible chart's x window contains all of its data, newest sample included."""
    visible = [c for c in shown if c["visible"]]
    assert visible, f"{context}: no chart visible"
    for chart in visible:
        assert chart["points"] >= 1, f"{context}: {chart['title']!r} has no data"
        window = (chart["min"], chart["max"])
        data = (chart["first"], chart["last"])
        assert window[0] <= data[0] + 1e-9 and data[1] <= window[1] + 1e-9, (
            f"{context}: {chart['title']!r} shows x in [{window[0]:.3f}, {window[1]:.3f}] "
            f"but its data spans [{data[0]:.3f}, {data[1]:.3f}]"
        )


def control_id(page: sync_api.Page, label: str) -> str:
    """The DOM id of the control whose label reads ``label`` (viser: ``<label for=uuid>``)."""
    page.locator("label", has_text=re.compile(f"^{re.escape(label)}$")).first.wait_for(timeout=60_000)
    return page.evaluate(
        "(text) => [...document.querySelectorAll('label')].find(l => l.textContent === text).htmlFor", label
    )


def number_box(page: sync_api.Page, label: str) -> sync_api.Locator:
    """The number box beside the slider labelled ``label``."""
    return page.locator(f'[id="{control_id(page, label)}"]').locator("xpath=..").locator("input:not([type=hidden])")


def slider_thumb(page: sync_api.Page, label: str) -> sync_api.Locator:
    """The draggable thumb of the slider labelled ``label`` (role slider)."""
    return page.locator(f'[id="{control_id(page, label)}"]').get_by_role("slider")


def type_number(page: sync_api.Page, label: str, value: float) -> None:
    """Type ``value`` into a slider's number box and leave it (Enter, then blur)."""
    box = number_box(page, label)
    box.fill(f"{value:g}")
    box.press("Enter")
    box.blur()


def choose(page: sync_api.Page, label: str, option: str) -> None:
    """Pick ``option`` in the dropdown labelled ``label``."""
    select = page.locator(f'[id="{control_id(page, label)}"]')
    select.scroll_into_view_if_needed()
    select.click()
    item = page.get_by_role("option", name=option, exact=True)
    item.scroll_into_view_if_needed()
    item.click()


def click_run(page: sync_api.Page, name: str) -> None:
    page.get_by_role("button", name=name, exact=True).click()


def shown_time(page: sync_api.Page) -> float:
    """Simulated time the status line shows ("t = 1.234 s")."""
    text = page.get_by_text(re.compile(r"t = -?\d+\.\d{3} s")).first.inner_text()
    return float(re.search(r"t = (-?\d+\.\d{3}) s", text).group(1))


def wait_time_beyond(page: sync_api.Page, seconds: float, timeout: float = 60_000) -> None:
    """Wait until the status line shows a simulated time beyond ``seconds``."""
    page.wait_for_function(
        "(s) => { const m = document.body.innerText.match(/t = (-?\\d+\\.\\d{3}) s/); return m && parseFloat(m[1]) > s; }",
        arg=seconds, timeout=timeout,
    )


def canvas_pixels(page: sync_api.Page) -> np.ndarray:
    """The 3-D view's pixels (H × W × 3, uint8), from a screenshot of its canvas."""
    canvas = page.locator("canvas").first
    return np.asarray(Image.open(io.BytesIO(canvas.screenshot())).convert("RGB"))


def blue_fraction(pixels: np.ndarray) -> float:
    """Fraction of clearly blue pixels (FLTVE's arm, lit and shaded): B well above R and G.
    The grid, the background, the green path and the orange/red markers are not blue."""
    r, g, b = (pixels[..., i].astype(int) for i in range(3))
    return float(np.mean((b - r > 40) & (b - g > 15)))


def purple_fraction(pixels: np.ndarray) -> float:
    """Fraction of the conventional (19) ghost's pale purple (its colour at 40 % opacity over
    the light background, e.g. (232, 215, 242)): B and R above G, and not FLTVE's blue."""
    return float(np.mean(purple_mask(pixels)))


def blue_mask(pixels: np.ndarray) -> np.ndarray:
    """The pixels :func:`blue_fraction` counts."""
    r, g, b = (pixels[..., i].astype(int) for i in range(3))
    return (b - r > 40) & (b - g > 15)


def purple_mask(pixels: np.ndarray) -> np.ndarray:
    """The pixels :func:`purple_fraction` counts."""
    r, g, b = (pixels[..., i].astype(int) for i in range(3))
    return (b - g > 12) & (r - g > 8) & ~blue_mask(pixels)


def project(points: np.ndarray, camera, width: float, height: float) -> np.ndarray:
    """Pixel coordinates (k × 2, x right, y down) of world points (k × 3, m) in a canvas of
    ``width`` × ``height`` CSS px seen by a viser camera (``position``, ``look_at``,
    ``up_direction``, vertical ``fov`` in rad), as three.js' perspective camera projects them."""
    position = np.asarray(camera.position, dtype=float)
    forward = np.asarray(camera.look_at, dtype=float) - position
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, np.asarray(camera.up_direction, dtype=float))
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    relative = np.asarray(points, dtype=float) - position
    depth = relative @ forward
    tan_v = np.tan(0.5 * float(camera.fov))
    tan_h = tan_v * width / height
    x = (relative @ right) / (depth * tan_h)
    y = (relative @ up) / (depth * tan_v)
    return np.column_stack([(x + 1) * 0.5 * width, (1 - y) * 0.5 * height])
