"""Test doubles and helpers shared by the lab's tests (their fixtures are in conftest.py).

* :class:`FakeClock`: the wall clock the engines, their pacing and the sessions' timeouts read,
  moved by hand, so no test depends on how fast the machine is;
* :class:`FaultyKinematics`: a robot's kinematics whose f(q), J(q) fail on demand;
* :func:`eventually`: poll a condition that another thread (the engine, the display) makes true;
* :func:`deliver`: a client's value for a control, through the lab's input checks, as it arrives.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from viser import _messages

from fltve_lab.lab.inputs import ClientInputs, uuid_of

FAULT = "injected kinematics failure"
"""The message of the RuntimeError a :class:`FaultyKinematics` raises."""


class FakeClock:
    """A wall clock (seconds) that moves only when a test moves it."""

    def __init__(self, now: float = 1000.0):
        self.now = float(now)

    def __call__(self) -> float:
        return self.now

    def advance(self, seconds: float) -> float:
        """Move the clock ``seconds`` forward; returns the new time."""
        self.now += seconds
        return self.now


class FaultyKinematics:
    """A robot's kinematics whose f(q), J(q) fail on demand; else passed through.

    Not a PlanarArm, so the compiled back end calls it every step (its faults reach the step).

    Args:
        inner: The kinematics to wrap.
        fail_after: Raise ``RuntimeError(FAULT)`` once this many f(q), J(q) evaluations are done
            (None: never).

    Attributes:
        mode: None (pass through), "raise" (RuntimeError), "nan position" or "nan jacobian".
        calls: f(q), J(q) evaluations so far.
        fail_after: As the argument; settable.
    """

    def __init__(self, inner, fail_after: int | None = None):
        self.inner = inner
        self.n_joints, self.task_dim, self.joint_names = inner.n_joints, inner.task_dim, inner.joint_names
        self.mode: str | None = None
        self.calls = 0
        self.fail_after = fail_after

    def position(self, q):
        return self.inner.position(q)

    def jacobian(self, q):
        return self.position_and_jacobian(q)[1]

    def link_points(self, q):
        return self.inner.link_points(q)

    def position_and_jacobian(self, q):
        self.calls += 1
        if self.mode == "raise" or (self.fail_after is not None and self.calls > self.fail_after):
            raise RuntimeError(FAULT)
        position, jacobian = self.inner.position_and_jacobian(q)
        if self.mode == "nan position":
            position = np.full_like(position, np.nan)
        if self.mode == "nan jacobian":
            jacobian = np.full_like(jacobian, np.nan)
        return position, jacobian


def eventually(predicate: Callable[[], bool], timeout: float = 10.0) -> bool:
    """Whether ``predicate()`` becomes true within ``timeout`` seconds (polled every 50 ms).

    For state another thread publishes (a page element, a thread's end); the timeout only bounds
    a failing test, it is never what a passing test measures.
    """
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.05)
    return predicate()


def deliver(server, inputs: ClientInputs, handle: Any, client_id: int, value: Any) -> None:
    """What viser's event loop runs when client ``client_id`` sets ``handle`` to ``value``:
    the server-wide GUI's handler, as :meth:`ClientInputs.install` put it in front of viser's."""
    message = _messages.GuiUpdateMessage(uuid_of(handle), {"value": value})
    asyncio.run_coroutine_threadsafe(inputs.handle_gui_update(client_id, message), server.get_event_loop()).result(timeout=5)
