"""Concurrency stress (issue 5): GUI callbacks hammering the engine from many threads while it runs
lose no update and tear none.

The GUI path is :meth:`LabGui.submit` → :meth:`LabEngine.update` (every control's callback
goes through it). Each submission is tagged: submission ``j`` sets λ = 1 + j/1000 1/s, the
width to 5 + j/100 degrees and the posture task to (j odd), so one (λ, width, posture) triple
identifies one submission; a published state mixing two submissions is caught. λ is a live
field and the width a restart field, so every submission exercises both paths of the engine.

Each thread pauses 2 ms between calls, so the calls spread over many engine ticks instead of
landing between two of them, and the interpreter switches threads every 10 µs (instead of 5 ms)
so that they interleave inside calls: a submit that wrote its fields one by one is caught
this way (checked by hand: it fails the watcher within the first submissions).

Checks: every published snapshot is one whole submission, and its joint band is the one that
submission asked for; the settings finally applied are the last submission of one of the
threads (a lost update would leave an earlier one); the controllers' gains equal λι and the
FLTVE task matches the posture flag; refused submissions change nothing; no thread raised.
"""

from __future__ import annotations

import math
import sys
import threading
import time

import numpy as np
import pytest

from fltve_lab.errors import ConfigurationError
from fltve_lab.lab.app import serve
from fltve_lab.lab.engine import LabEngine
from fltve_lab.lab.gui import h_status
from fltve_lab.lab.settings import LabSettings
from fltve_lab.lab.snapshot import LabSnapshot

THREADS = 16
UPDATES = 200
REFUSED_EVERY = 50  # every 50th call of a thread submits λ = -1, which must be refused
PAUSE_S = 0.002  # between two calls of a thread: spreads the 3,200 calls over many engine ticks
SWITCH_INTERVAL_S = 1e-5  # the GIL changes hands every 10 µs: threads interleave inside a call
TIME_LIMIT_S = 20.0  # a thread still running after this long is hung (a liveness bound, not a speed test)


def tagged(j: int) -> dict:
    """The changes of submission ``j``: a unique (λ, width, posture) triple."""
    return {"lam": 1.0 + j / 1000, "width_deg": 5.0 + j / 100, "posture": j % 2 == 1}


def tag_of(settings: LabSettings) -> int:
    """The submission whose λ these settings carry; AssertionError if any field is from another."""
    j = round((settings.lam - 1.0) * 1000)
    assert 0 <= j < THREADS * UPDATES, f"λ = {settings.lam} was never submitted"
    changes = tagged(j)
    observed = {name: getattr(settings, name) for name in changes}
    assert observed == changes, f"torn settings: {observed} mixes submission {j} {changes} with another"
    return j


class Watcher(threading.Thread):
    """Checks every snapshot the engine publishes while the hammering goes on."""

    def __init__(self, engine: LabEngine):
        super().__init__(daemon=True)
        self.engine = engine
        self.done = threading.Event()
        self.seen: list[int] = []
        self.errors: list[BaseException] = []

    def run(self) -> None:
        version = -1
        deadline = time.monotonic() + 2 * TIME_LIMIT_S  # bounded even if the test misbehaves
        while not self.done.is_set() and time.monotonic() < deadline:
            try:
                snapshot = self.engine.wait_for(lambda s, seen=version: s.version > seen, timeout=0.2)
            except TimeoutError:
                continue
            version = snapshot.version
            try:
                check_snapshot(snapshot)
            except BaseException as error:
                self.errors.append(error)
                return
            self.seen.append(version)


def check_snapshot(snapshot: LabSnapshot) -> None:
    """The published settings are one submission (or the start) and the band is theirs."""
    settings = snapshot.settings
    if settings.lam != 10.0:  # the initial settings, before any submission is applied
        tag_of(settings)
    np.testing.assert_allclose(snapshot.upper - snapshot.lower, 2 * math.radians(settings.width_deg), rtol=1e-12)
    assert all(np.all(np.isfinite(arm.state)) for arm in snapshot.arms)


def hammer(submit, counts: dict, errors: list, lock: threading.Lock, thread: int, last: dict) -> None:
    """One GUI-callback thread: UPDATES tagged submissions, every REFUSED_EVERY-th refused."""
    try:
        for i in range(UPDATES):
            j = thread * UPDATES + i
            if i % REFUSED_EVERY == REFUSED_EVERY - 1:
                accepted = submit(lam=-1.0)
                assert accepted is False
                with lock:
                    counts["refused"] += 1
            returned = submit(**tagged(j))
            assert returned is True
            with lock:
                counts["accepted"] += 1
            last[thread] = j
            time.sleep(PAUSE_S)
    except BaseException as error:  # collected, so a failing thread fails the test
        errors.append(error)


def run_threads(submit) -> tuple[dict, dict, float]:
    counts = {"accepted": 0, "refused": 0}
    errors: list[BaseException] = []
    last: dict[int, int] = {}
    lock = threading.Lock()
    threads = [threading.Thread(target=hammer, args=(submit, counts, errors, lock, t, last)) for t in range(THREADS)]
    previous = sys.getswitchinterval()
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    try:
        started = time.perf_counter()
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join(TIME_LIMIT_S)
        elapsed = time.perf_counter() - started
    finally:
        sys.setswitchinterval(previous)
    assert not any(thread.is_alive() for thread in threads), "a GUI-callback thread hung"
    assert errors == []
    return counts, last, elapsed


def check_final(engine: LabEngine, last: dict) -> LabSnapshot:
    """The last submission of some thread is what the engine runs, gains and task included."""
    final = engine.settings
    j = tag_of(final)
    assert j in last.values(), f"the applied submission {j} is not any thread's last ({sorted(last.values())}): lost update"
    snapshot = engine.wait_for(lambda s: s.settings == final, timeout=10)
    engine.pause()
    engine.wait_for(lambda s: not s.playing)
    assert [arm.controller.gain for arm in engine.runtime.arms] == [final.gain, final.gain]
    assert final.gain == final.lam * 0.01
    assert (engine.runtime.arms[0].controller.task is not None) == final.posture
    np.testing.assert_allclose(snapshot.upper - snapshot.lower, 2 * math.radians(final.width_deg), rtol=1e-12)
    return snapshot


def test_engine_updates_from_many_threads_are_neither_lost_nor_torn(planar6):
    engine = LabEngine(planar6, LabSettings(dt=0.01, playing=True)).start()
    watcher = Watcher(engine)
    watcher.start()
    try:
        engine.wait_for(lambda s: s.step > 0, timeout=10)  # stepping while the callbacks hammer

        def submit(**changes) -> bool:  # LabGui.submit without a page: the same engine call
            try:
                returned = engine.update(**changes)
            except ConfigurationError:
                return False
            assert {name: getattr(returned, name) for name in changes} == changes
            return True

        counts, last, elapsed = run_threads(submit)
        snapshot = check_final(engine, last)
        watcher.done.set()
        watcher.join(5)
        assert watcher.errors == []
    finally:
        watcher.done.set()
        engine.stop()
    assert counts == {"accepted": THREADS * UPDATES, "refused": THREADS * (UPDATES // REFUSED_EVERY)}
    assert len(watcher.seen) > 10, "the engine published while it was hammered"
    assert 1 < snapshot.epoch <= THREADS * UPDATES + 1  # width changes restart; bursts coalesce
    print(f"\nengine: {counts['accepted']} accepted + {counts['refused']} refused updates from {THREADS} threads "
          f"in {elapsed:.2f} s; {len(watcher.seen)} snapshots checked; {snapshot.epoch - 1} restarts applied")


def test_gui_callbacks_from_many_threads_through_the_server(planar6):
    lab = serve(planar6, port=0, block=False, shared=True, draw="server", settings=LabSettings(dt=0.01, playing=True))
    watcher = Watcher(lab.engine)
    watcher.start()
    try:
        lab.engine.wait_for(lambda s: s.step > 0, timeout=10)
        counts, last, elapsed = run_threads(lab.gui.submit)  # what every control's callback calls
        final = check_final(lab.engine, last).settings
        watcher.done.set()
        watcher.join(5)
        assert watcher.errors == []
        # The page ends up showing the applied λ and no refusal (the last call was accepted).
        expected = h_status(final)[0]
        deadline = time.monotonic() + 5
        while lab.gui.h_line.content != expected and time.monotonic() < deadline:
            time.sleep(0.05)
        assert lab.gui.h_line.content == expected
        assert lab.gui.refusal is None
    finally:
        watcher.done.set()
        lab.stop()
    assert counts == {"accepted": THREADS * UPDATES, "refused": THREADS * (UPDATES // REFUSED_EVERY)}
    print(f"\nserver: {counts['accepted']} + {counts['refused']} GUI submissions in {elapsed:.2f} s; "
          f"{len(watcher.seen)} snapshots checked")
