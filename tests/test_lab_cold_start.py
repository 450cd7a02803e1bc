"""Cold start (issue 9): the page is served before the controllers exist, says it is preparing
them, and gets its controls (Play included) once the engine is built; a failure to build is
shown in the page while the server keeps serving.

The engine's build is held on an Event (an injected factory), so nothing depends on how long
numba takes to compile.
"""

from __future__ import annotations

import asyncio
import threading
import urllib.request

from doubles import eventually
from wire import Tab

from fltve_lab.lab.engine import LabEngine
from fltve_lab.lab.server import PREPARING_NOTICE, LabServer
from fltve_lab.lab.settings import LabSettings


def page(lab: LabServer) -> Tab:
    """What a tab opening the page now is shown: viser's replay of the page, read over the wire."""
    async def read() -> Tab:
        tab = Tab(f"http://127.0.0.1:{lab.port}", "/", {})
        await tab.connect()
        assert await tab.until(lambda: tab.replayed, timeout=10)
        await tab.close()
        return tab

    return asyncio.run(read())


def markdown_texts(lab: LabServer) -> list[str]:
    """Text of every markdown element on the page now."""
    return [control.content for control in page(lab).controls.values() if control.kind == "GuiMarkdownMessage"]


def button_labels(lab: LabServer) -> set[str]:
    """Labels of the page's buttons, those of button groups (Play, Pause, Step, Reset) included."""
    labels: set[str] = set()
    for control in page(lab).controls.values():
        if control.kind == "GuiButtonMessage":
            labels.add(control.label)
        elif control.kind == "GuiButtonGroupMessage":
            labels.update(control.props["options"])
    return labels


class HeldFactory:
    """Builds a LabEngine only once released (stands in for a slow first compilation)."""

    def __init__(self, error: Exception | None = None):
        self.release = threading.Event()
        self.error = error

    def __call__(self, robot, settings, *, path_scale):
        assert self.release.wait(30)
        if self.error is not None:
            raise self.error
        return LabEngine(robot, settings, path_scale=path_scale)


def test_the_page_is_served_while_preparing_and_play_appears_when_ready(planar6):
    factory = HeldFactory()
    lab = LabServer(planar6, "127.0.0.1", 0, LabSettings(), 1.0, background=True, engine_factory=factory, shared=True, draw="server")
    try:
        with urllib.request.urlopen(lab.url, timeout=5) as response:
            assert response.status == 200 and b"<html" in response.read().lower()
        assert not lab.ready.is_set()
        assert PREPARING_NOTICE in markdown_texts(lab)
        assert PREPARING_NOTICE.startswith("**Preparing the controllers …**")
        assert "Play" not in button_labels(lab)
        factory.release.set()
        assert lab.wait_ready(30)
        assert lab.startup_error is None and lab.prepare_s is not None
        assert PREPARING_NOTICE not in markdown_texts(lab)
        assert {"Play", "Pause", "Step", "Reset"} <= button_labels(lab)
        lab.engine.step(3)
        snapshot = lab.engine.wait_for(lambda snap: snap.step == 3)
        assert snapshot.step == 3
    finally:
        factory.release.set()
        lab.stop()


def test_a_failed_preparation_is_shown_in_the_page_and_the_server_keeps_serving(planar6):
    factory = HeldFactory(error=RuntimeError("LLVM ran out of memory"))
    lab = LabServer(planar6, "127.0.0.1", 0, LabSettings(), 1.0, background=True, engine_factory=factory, shared=True, draw="server")
    try:
        factory.release.set()
        assert lab.wait_ready(30)
        assert lab.startup_error == "RuntimeError: LLVM ran out of memory"
        assert "**The lab could not start:** RuntimeError: LLVM ran out of memory" in markdown_texts(lab)
        with urllib.request.urlopen(lab.url, timeout=5) as response:
            assert response.status == 200
    finally:
        lab.stop()


def test_stopping_while_preparing_builds_nothing_and_frees_the_port(planar6):
    factory = HeldFactory()
    lab = LabServer(planar6, "127.0.0.1", 0, LabSettings(), 1.0, background=True, engine_factory=factory, shared=True, draw="server")
    lab.stop()
    factory.release.set()
    assert eventually(lambda: not lab.preparing, 30), "the preparing thread ends once the factory returns"
    assert not hasattr(lab, "engine")
    assert not lab.ready.is_set()
