"""Shared test configuration.

Hypothesis profiles (chosen by the ``HYPOTHESIS_PROFILE`` environment variable):

* ``default``: random examples, failures remembered in ``.hypothesis/`` (local development);
* ``ci``: ``derandomize=True`` (the examples are a function of each test alone, so every CI run
  tries the same ones) and no example database, so a failure found once is not carried into the
  next run as a permanent one; ``.ci/run`` selects it;
* ``fresh``: random examples and no database, to check a property over many fresh seeds
  (``HYPOTHESIS_PROFILE=fresh python -m pytest tests/test_properties.py --hypothesis-seed=N``).
"""

import os

import pytest
from hypothesis import settings

from fltve_lab.model.robots import Robot, load_robot

settings.register_profile("ci", derandomize=True, database=None, print_blob=True)
settings.register_profile("fresh", database=None, print_blob=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))


@pytest.fixture(scope="session")
def planar6() -> Robot:
    """The paper's six-link planar arm (1 m links, q(t₀) of Section V), loaded once per session."""
    return load_robot("planar6")


class FakeClock:
    """A wall clock (seconds) that moves only when a test moves it: what the lab's engines,
    pacing and session timeouts read instead of the machine's clock, so no test depends on how
    fast the machine is."""

    def __init__(self, now: float = 1000.0):
        self.now = float(now)

    def __call__(self) -> float:
        return self.now

    def advance(self, seconds: float) -> float:
        """Move the clock ``seconds`` forward; returns the new time."""
        self.now += seconds
        return self.now


@pytest.fixture
def fake_clock() -> FakeClock:
    """A fresh :class:`FakeClock` at t = 1000 s."""
    return FakeClock()
