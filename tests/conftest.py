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

from doubles import FakeClock
from fltve_lab.lab.engine import LabEngine
from fltve_lab.lab.settings import LabSettings
from fltve_lab.model.robots import Robot, load_robot

settings.register_profile("ci", derandomize=True, database=None, print_blob=True)
settings.register_profile("fresh", database=None, print_blob=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))


@pytest.fixture(scope="session")
def planar6() -> Robot:
    """The paper's six-link planar arm (1 m links, q(t₀) of Section V), loaded once per session."""
    return load_robot("planar6")


@pytest.fixture
def fake_clock() -> FakeClock:
    """A fresh :class:`~doubles.FakeClock` at t = 1000 s."""
    return FakeClock()


@pytest.fixture
def make_engine(planar6):
    """``make(robot=None, **settings)``: a started :class:`LabEngine` (planar6 by default),
    stopped after the test; every engine's thread must have ended by then."""
    engines: list[LabEngine] = []

    def make(robot: Robot | None = None, **settings) -> LabEngine:
        engine = LabEngine(robot or planar6, LabSettings(**settings)).start()
        engines.append(engine)
        return engine

    yield make
    for engine in engines:
        engine.stop()
    assert all(not engine.running for engine in engines)


@pytest.fixture
def server():
    """A bare viser server on loopback, port chosen by the OS (no lab in it), stopped after."""
    import viser  # only the tests that ask for it import viser

    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield server
    server.stop()
