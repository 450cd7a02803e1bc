"""Fault injection into the core controllers (the lab engine's part comes with the engine).

The contract every case checks: a step either completes with a finite state, or raises
:class:`~fltve_lab.errors.DivergenceError` (an :class:`~fltve_lab.errors.FltveError`) with a
message, leaves the last good state and step index untouched, and :meth:`reset` recovers.
Cases: an exception inside the kinematics, NaN and inf from the kinematics, a singular Jacobian
(straight arm q = 0), slacks at zero, a target far outside the workspace, joint-limit width 0.
Every case runs on both controllers and, for FLTVE, both solvers. A bug (an exception that is
not a numerical failure) propagates as itself, the state untouched, rather than being disguised
as a divergence.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap

import numpy as np
import pytest

from fltve_lab.control.controllers import ConventionalController, FltveController, MultistepController
from fltve_lab.errors import ConfigurationError, DivergenceError
from fltve_lab.model.kinematics import PlanarArm
from fltve_lab.model.limits import ConstantBand
from fltve_lab.model.tasks import PostureTask

Q0 = np.array([3 * np.pi / 4, -np.pi / 2, -np.pi / 4, np.pi / 6, np.pi / 3, -np.pi / 6])
ARM = PlanarArm([1.0] * 6)
WARM_UP = 5
FAULT_MESSAGE = "pinocchio: frame placement failed"


class FaultyKinematics:
    """A planar arm whose f(q), J(q) can be made to fail on demand (``mode``)."""

    def __init__(self, inner: PlanarArm):
        self.inner = inner
        self.n_joints = inner.n_joints
        self.task_dim = inner.task_dim
        self.joint_names = inner.joint_names
        self.mode: str | None = None

    def position(self, q):
        return self.position_and_jacobian(q)[0]

    def jacobian(self, q):
        return self.position_and_jacobian(q)[1]

    def link_points(self, q):
        return self.inner.link_points(q)

    def position_and_jacobian(self, q):
        position, jacobian = self.inner.position_and_jacobian(q)
        if self.mode == "raise":
            raise RuntimeError(FAULT_MESSAGE)
        if self.mode == "nan position":
            position = np.full_like(position, np.nan)
        if self.mode == "nan jacobian":
            jacobian = np.full_like(jacobian, np.nan)
        return position, jacobian


KINDS = [("fltve", "structured"), ("fltve", "pinv"), ("conventional", None)]
CASES = [pytest.param(kind, solver, id=f"{kind}-{solver or 'lstsq'}") for kind, solver in KINDS]


def make(kind: str, solver: str | None, kinematics=ARM, q0=Q0, width: float = np.pi / 12, **extra) -> MultistepController:
    if kind == "conventional":
        return ConventionalController(kinematics, q0, dt=0.01, gain=0.1)
    return FltveController(
        kinematics, q0, dt=0.01, gain=0.1, limits=ConstantBand(q0, width), task=PostureTask(),
        solver=solver, **extra,
    )


def run_contract(controller: MultistepController, target: np.ndarray, steps: int) -> DivergenceError | None:
    """Step; every state finite; a failure keeps the last good state. Returns the failure."""
    for _ in range(steps):
        good, index = controller.state, controller.step_index
        try:
            controller.step(target)
        except DivergenceError as error:
            assert str(error).startswith(f"diverged at step {index} (t = ")
            assert error.reason
            np.testing.assert_array_equal(controller.state, good)
            assert controller.step_index == index
            assert np.all(np.isfinite(good))
            return error
        assert np.all(np.isfinite(controller.state))
    return None


def assert_reset_recovers(controller: MultistepController, q0: np.ndarray, target: np.ndarray) -> None:
    controller.reset()
    assert controller.step_index == 0
    np.testing.assert_array_equal(controller.q, q0)
    for _ in range(3):
        assert np.all(np.isfinite(controller.step(target)))


def warmed_up(kind, solver):
    kinematics = FaultyKinematics(PlanarArm([1.0] * 6))
    controller = make(kind, solver, kinematics=kinematics)
    target = ARM.position(Q0) + np.array([0.01, 0.01])
    for _ in range(WARM_UP):
        controller.step(target)
    return kinematics, controller, target


@pytest.mark.parametrize("kind, solver", CASES)
def test_exception_in_the_kinematics_propagates_and_keeps_the_last_good_state(kind, solver):
    kinematics, controller, target = warmed_up(kind, solver)
    good = controller.state
    kinematics.mode = "raise"
    # A fault that is not numerical is not a divergence: it propagates as itself (the lab's
    # engine pauses the arm and shows it), and nothing was half-written.
    with pytest.raises(RuntimeError, match=f"^{FAULT_MESSAGE}$"):
        controller.step(target)
    np.testing.assert_array_equal(controller.state, good)
    assert controller.step_index == WARM_UP
    kinematics.mode = None
    controller.step(target)  # the fault cleared: the run continues from the good state
    assert controller.step_index == WARM_UP + 1
    assert_reset_recovers(controller, Q0, target)


@pytest.mark.parametrize("kind, solver", CASES)
def test_nan_position_from_the_kinematics_is_a_divergence(kind, solver):
    kinematics, controller, target = warmed_up(kind, solver)
    kinematics.mode = "nan position"
    error = run_contract(controller, target, 1)
    assert str(error) == "diverged at step 5 (t = 0.05 s): kinematics returned a non-finite f(q) or J(q) (NaN or inf)"
    kinematics.mode = None
    assert_reset_recovers(controller, Q0, target)


@pytest.mark.parametrize("kind, solver", CASES)
def test_nan_jacobian_from_the_kinematics_is_a_divergence(kind, solver):
    kinematics, controller, target = warmed_up(kind, solver)
    kinematics.mode = "nan jacobian"
    error = run_contract(controller, target, 1)
    assert error is not None
    assert error.reason == "kinematics returned a non-finite f(q) or J(q) (NaN or inf)"
    kinematics.mode = None
    assert_reset_recovers(controller, Q0, target)


_INF_JACOBIAN_SCRIPT = textwrap.dedent(
    """
    import sys
    import numpy as np
    from fltve_lab.control.controllers import FltveController
    from fltve_lab.errors import DivergenceError
    from fltve_lab.model.kinematics import PlanarArm
    from fltve_lab.model.limits import ConstantBand

    class InfJacobian(PlanarArm):
        def position_and_jacobian(self, q):
            position, jacobian = super().position_and_jacobian(q)
            return position, np.where(jacobian == 0, 1.0, jacobian) * np.inf

    arm = InfJacobian([1.0] * 6)
    q0 = np.array([3 * np.pi / 4, -np.pi / 2, -np.pi / 4, np.pi / 6, np.pi / 3, -np.pi / 6])
    controller = FltveController(arm, q0, dt=0.01, gain=0.1, limits=ConstantBand(q0, 0.26))
    print("ready", flush=True)
    try:
        controller.step(PlanarArm([1.0] * 6).position(q0))
    except DivergenceError as error:
        print("divergence:", error.reason, flush=True)
    """
)


def test_inf_jacobian_is_a_divergence_not_a_hang():
    # In a child process: the bug is an endless loop inside LAPACK, which no thread can stop.
    child = subprocess.Popen([sys.executable, "-c", _INF_JACOBIAN_SCRIPT], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        try:
            out, _ = child.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            pytest.fail("FltveController.step() did not return within 60 s for an inf Jacobian")
        assert out.splitlines() == ["ready", "divergence: kinematics returned a non-finite f(q) or J(q) (NaN or inf)"]
    finally:
        child.kill()
        child.wait()


@pytest.mark.parametrize("kind, solver", CASES)
@pytest.mark.parametrize("offset", [[-0.1, 0.1], [-0.1, 0.0]], ids=["sideways", "radial"])
def test_singular_jacobian_of_a_straight_arm(kind, solver, offset):
    q0 = np.zeros(6)  # stretched along x: J has rank 1, the radial direction is lost
    controller = make(kind, solver, q0=q0)
    target = ARM.position(q0) + np.array(offset)
    run_contract(controller, target, 500)
    assert_reset_recovers(controller, q0, ARM.position(q0))


@pytest.mark.parametrize("kind, solver", CASES[:2])
def test_slacks_at_zero_are_refused_as_a_start(kind, solver):
    # Zero slack is a fixed point of (18): W's slack columns vanish, so γ̇ = θ̇ = 0 for ever and
    # the run silently stalls (seen: tracking stuck at 0.042 m). The controller refuses it.
    with pytest.raises(ConfigurationError, match=r"slack0 \(γ\(t₀\) = θ\(t₀\)\) must be nonzero"):
        make(kind, solver, slack0=0.0)
    with pytest.raises(ConfigurationError, match="must be nonzero"):
        make(kind, solver, slack0=np.array([1.0, 1.0, 0.0, 1.0, 1.0, 1.0]))


@pytest.mark.parametrize("kind, solver", CASES)
def test_target_far_outside_the_workspace(kind, solver):
    controller = make(kind, solver)
    target = np.array([100.0, 100.0])  # the arm reaches 6 m
    error = run_contract(controller, target, 50)
    assert error is not None and error.step == 0
    assert "jumped by more than" in error.reason
    np.testing.assert_array_equal(controller.q, Q0)
    assert_reset_recovers(controller, Q0, ARM.position(Q0))


@pytest.mark.parametrize("kind, solver", CASES[:2])
@pytest.mark.parametrize("offset", [[0.0, 0.0], [0.05, 0.05]], ids=["target-met", "target-moved"])
def test_limit_width_zero(kind, solver, offset):
    controller = make(kind, solver, width=0.0)
    target = ARM.position(Q0) + np.array(offset)
    assert run_contract(controller, target, 400) is None
    # Degrades, not dies: the joint sum (layer 4) still holds while the empty band is violated.
    assert abs(controller.q.sum() - Q0.sum()) < 1e-12
    assert np.max(np.abs(controller.q - Q0)) < 0.25
    assert_reset_recovers(controller, Q0, target)


def test_non_finite_target_is_refused_before_any_work():
    controller = make("fltve", "structured")
    for bad in ([np.nan, 0.0], [np.inf, 0.0], [1.0, 2.0, 3.0]):
        with pytest.raises(DivergenceError) as info:
            controller.step(np.array(bad))
        assert str(info.value) == "diverged at step 0 (t = 0 s): desired point is not 2 finite numbers"
    assert controller.step_index == 0
    np.testing.assert_array_equal(controller.q, Q0)
