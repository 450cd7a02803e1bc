"""End to end in Debian's headless Chromium: the page loads with its controls and charts,
Play advances simulated time on the server, the download arrives, a screenshot is written.

Needs ``pip install playwright`` and ``apt-get install chromium`` (never ``playwright install``).
Deselect with ``-m "not browser"``.
"""

from __future__ import annotations

import io
import re
import zipfile
from pathlib import Path

import pytest

pytestmark = pytest.mark.browser

from playwright import sync_api

from headless import launch_chromium




@pytest.fixture
def lab():
    from fltve_lab.lab.app import serve

    server = serve("planar6", port=0, block=False, shared=True, draw="server")
    yield server
    server.stop()


def test_page_shows_controls_and_plots_and_play_advances_server_time(lab, tmp_path: Path):
    expect = sync_api.expect
    with sync_api.sync_playwright() as playwright:
        browser = launch_chromium(playwright)
        try:
            page = browser.new_page(viewport={"width": 1400, "height": 900}, accept_downloads=True)
            page.goto(lab.url)
            play = page.get_by_role("button", name="Play", exact=True)
            play.wait_for(timeout=60_000)
            for text in (
                "λ (1/s)",
                "ι (sampling gap, s)",
                "Limit width ± (°)",
                "Path l_d(t)",
                "Posture task Σq̇ = 0 (layer 4)",
                "Show baseline(s)",
                "Baseline",
                "Tracking error, log₁₀ e (e in m)",
                "Joints against their limits",
                "Joint sum Σq (last link's angle)",
            ):
                expect(page.get_by_text(text, exact=True).first).to_be_visible(timeout=20_000)
            for name in ("Pause", "Step", "Reset", "Download run (CSV)"):
                expect(page.get_by_role("button", name=name, exact=True)).to_be_visible()
            expect(page.locator(".uplot")).to_have_count(3, timeout=20_000)
            assert lab.engine.latest.time == 0.0

            # "Beyond the paper" starts closed; opened, it shows the robot and task controls.
            expect(page.get_by_text("Robot · restarts", exact=True)).to_be_hidden()
            page.get_by_text("Beyond the paper", exact=True).first.click()
            for text in ("Robot · restarts", "Layer-4 task · at once", "Limits q±(t) · restarts", "FLTVE formula · restarts"):
                expect(page.get_by_text(text, exact=True).first).to_be_visible(timeout=20_000)
            # The second tab shows the limit activity: margins and slacks per joint.
            page.get_by_role("tab", name="Limits & slack").click()
            expect(page.get_by_text("Margin to the nearer limit, min(q⁺ − q, q − q⁻) (°)", exact=True)).to_be_visible(timeout=20_000)
            expect(page.get_by_text("q⁺ − q (°)", exact=True)).to_be_visible()
            page.get_by_role("tab", name="Live plots").click()
            expect(page.get_by_text("Tracking error, log₁₀ e (e in m)", exact=True)).to_be_visible(timeout=20_000)

            play.click()
            snapshot = lab.engine.wait_for(lambda s: s.time > 1.5, timeout=30)
            assert snapshot.playing
            # The page shows the server's clock moving (status line "t = 1.234 s").
            expect(page.get_by_text(re.compile(r"t = [1-9]\d*\.\d{3} s")).first).to_be_visible(timeout=20_000)

            shot = tmp_path / "lab.png"
            page.screenshot(path=str(shot))
            assert shot.stat().st_size > 20_000

            # A second tab sees the same lab; closing it changes nothing on the server.
            other = browser.new_page(viewport={"width": 1200, "height": 800})
            other.goto(lab.url)
            expect(other.get_by_text(re.compile(r"t = [1-9]\d*\.\d{3} s")).first).to_be_visible(timeout=60_000)
            other.close()
            before = lab.engine.latest
            after = lab.engine.wait_for(lambda s: s.time > before.time + 0.5, timeout=30)
            assert after.playing and after.epoch == before.epoch

            with page.expect_download(timeout=30_000) as download:
                page.get_by_role("button", name="Download run (CSV)", exact=True).click()
            data = Path(download.value.path()).read_bytes()
            names = zipfile.ZipFile(io.BytesIO(data)).namelist()
            assert sorted(names) == ["conventional.csv", "fltve.csv", "lab.json"]
        finally:
            browser.close()


def test_the_baseline_chosen_in_the_page_runs_with_its_own_readouts(lab):
    """Choosing "both" in the Baseline dropdown restarts with three arms; the readouts show the
    QP arm's own numbers, as the server computed them."""
    expect = sync_api.expect
    with sync_api.sync_playwright() as playwright:
        browser = launch_chromium(playwright)
        try:
            page = browser.new_page(viewport={"width": 1400, "height": 900})
            page.goto(lab.url)
            page.get_by_role("button", name="Play", exact=True).wait_for(timeout=60_000)
            page.locator("input[value='conventional (19)']").first.click()
            page.get_by_role("option", name="both: (19) and QP IK").click()
            lab.engine.wait_for(lambda s: [a.name for a in s.arms] == ["fltve", "conventional", "qp"], timeout=30)
            for _ in range(5):
                page.get_by_role("button", name="Step", exact=True).click()
            snapshot = lab.engine.wait_for(lambda s: s.step == 5, timeout=30)
            qp = snapshot.arms[2]
            expect(page.get_by_text("QP IK (pink)", exact=True).first).to_be_visible(timeout=20_000)
            expect(page.get_by_text(f"{qp.error:.2e} m", exact=True).first).to_be_visible(timeout=20_000)
            assert qp.failure is None and qp.steps == 5
        finally:
            browser.close()
