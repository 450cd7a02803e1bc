"""The continuous-time solution (10), ż = W⁺(z) ν(z, t): the reference the discrete algorithm (18) approximates.

It is built from the pieces of :class:`fltve_lab.control.controllers.FltveController` (kinematics,
band, layer-4 task and W⁺ν solver, via :meth:`~fltve_lab.control.controllers.FltveController.linear_system`
and :mod:`fltve_lab.model.solvers`), with two differences that make it the *continuous* solution:

* ν itself rather than ν̃ = ιν: ``linear_system`` returns ν̃ = ι ν with h = λι in place of λ,
  so a controller built with ι = 1 s and h = λ returns ν exactly;
* the exact l̇_d(t) (:func:`path_rate`, ~1e-12 m/s on the paper's path) instead of the online backward difference.

It starts from z(t₀) = [q(t₀); γ(t₀); θ(t₀)] (no start-up question arises) and is integrated by
scipy's ``solve_ivp`` (DOP853, rtol = atol = 1e-12 by default).
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp

from fltve_lab.control.controllers import FltveController
from fltve_lab.errors import ConfigurationError, DivergenceError
from fltve_lab.model.paths import Path
from fltve_lab.model.robots import Robot, load_robot
from fltve_lab.run.compiled_runs import RATE_STEP, continuous_rate_function
from fltve_lab.run.config import RunConfig, build_controller, build_path, initial_joints
from fltve_lab.model.solvers import home_pull, nearest_solution

__all__ = ["ContinuousSystem", "continuous_history", "continuous_reference", "path_rate"]


def path_rate(path: Path, t: float, step: float = RATE_STEP) -> np.ndarray:
    """l̇_d(t) in m/s ≈ [8 (l_d(t+δ) − l_d(t−δ)) − (l_d(t+2δ) − l_d(t−2δ))] / (12 δ), error O(δ⁴); δ = ``step`` (s).

    This reads the path's future: it is for the reference only, never for a controller.
    """
    near = path.position(t + step) - path.position(t - step)
    far = path.position(t + 2 * step) - path.position(t - 2 * step)
    return (8 * near - far) / (12 * step)


class ContinuousSystem:
    """The right-hand side of (10), ż = W⁺(z) ν(z, t), for one run configuration.

    Args:
        config: Run settings; ``algorithm`` must be "fltve". The band, layer-4 task, solver,
            path and q(t₀) are taken from it exactly as :func:`fltve_lab.run.simulate.simulate` does.
        lam: λ in 1/s; by default the configuration's h/ι.
        robot: A loaded robot; by default ``load_robot(config.robot, config.ee_frame, config.axes)``.
        slack0: γ(t₀) = θ(t₀) (the paper uses 1), scalar or shape (n,).
        path: A desired path l_d(t) to use instead of the configured one (starting anywhere).

    Raises:
        ConfigurationError: The configuration is not FLTVE, has a disturbance, or λ is not positive.
    """

    def __init__(
        self,
        config: RunConfig,
        *,
        lam: float | None = None,
        robot: Robot | None = None,
        slack0: float | np.ndarray = 1.0,
        path: Path | None = None,
    ):
        if config.algorithm != "fltve":
            raise ConfigurationError(
                f"the continuous reference is the FLTVE solution (10); got algorithm {config.algorithm!r}, use 'fltve'"
            )
        if config.disturbance() is not None:
            raise ConfigurationError("the continuous reference is noise-free; set every noise and disturbance to 0")
        self.lam = float(config.gain / config.dt if lam is None else lam)
        if not (np.isfinite(self.lam) and self.lam > 0):
            raise ConfigurationError(f"λ must be a positive number (1/s), got {lam}")
        self.robot = robot if robot is not None else load_robot(config.robot, config.ee_frame, config.axes)
        q0 = initial_joints(config, self.robot)
        configured = build_controller(config, self.robot, q0)
        # ι = 1 s and h = λ turn the controller's ν̃ = ιν into ν; its formula is never used.
        self.controller = FltveController(
            self.robot.kinematics,
            q0,
            dt=1.0,
            gain=self.lam,
            limits=configured.limits,
            task=configured.task,
            slack0=slack0,
            solver=configured.solver,
            home_gain=configured.home_gain,  # c in 1/s; with ι = 1 the pull ι ż_b is ż_b
        )
        self.path = path if path is not None else build_path(config, self.robot, q0)
        self.initial_state = self.controller.state
        self.n = self.robot.kinematics.n_joints

    def nu(self, t: float, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(C, γ, θ, ν) at (t, z): C = [J(q); A(t)] and ν of (9) in the solver's row order."""
        return self.controller.linear_system(z, t, self.path.position(t), path_rate(self.path, t))

    def rate(self, t: float, z: np.ndarray) -> np.ndarray:
        """ż = W⁺(z) ν(z, t), shape (3n,); with a home gain c, ż_b + W⁺(ν − W ż_b)."""
        constraint_rows, gamma, theta, nu = self.nu(t, z)
        controller = self.controller
        pull = home_pull(z[: self.n], controller.home, controller.home_gain) if controller.home_gain != 0 else None
        return nearest_solution(constraint_rows, gamma, theta, nu, pull, solver=controller.solver)

    def integrate(self, times: np.ndarray, rtol: float, atol: float, what: str) -> np.ndarray:
        """z at ``times`` (all after t₀ or all before it: the solution runs from z(t₀) to the last), shape (T, 3n).

        The right-hand side is :meth:`rate` compiled where the kernels cover the settings
        (:func:`fltve_lab.run.compiled_runs.continuous_rate_function`, equal to it to rounding), else :meth:`rate`.

        Raises:
            DivergenceError: DOP853 failed; the message says ``what`` was integrated and why.
        """
        rate = continuous_rate_function(self) or self.rate
        solution = solve_ivp(rate, (0.0, float(times[-1])), self.initial_state, method="DOP853", t_eval=times,
                             rtol=rtol, atol=atol)
        if not solution.success:
            raise DivergenceError(0, float(solution.t[-1]), f"{what} failed: {solution.message}")
        return solution.y.T


def continuous_reference(
    config: RunConfig,
    times: np.ndarray,
    *,
    lam: float | None = None,
    robot: Robot | None = None,
    slack0: float | np.ndarray = 1.0,
    path: Path | None = None,
    rtol: float = 1e-12,
    atol: float = 1e-12,
) -> np.ndarray:
    """Integrate (10) from z(t₀) and sample it at ``times``.

    Args:
        config: Run settings (FLTVE); ι and h only matter through λ = h/ι when ``lam`` is None.
        times: Increasing sample times t ≥ 0 in seconds, shape (T,).
        lam, robot, slack0, path: As for :class:`ContinuousSystem`.
        rtol, atol: Relative and absolute tolerance of DOP853.

    Returns:
        z(t) = [q; γ; θ] at ``times``, shape (T, 3n); q in radians.

    Raises:
        ConfigurationError: Bad ``times`` or configuration.
        DivergenceError: The integrator failed (e.g. the state left every bound).
    """
    times = np.asarray(times, dtype=float)
    if times.ndim != 1 or times.size == 0 or times[0] < 0 or np.any(np.diff(times) < 0):
        raise ConfigurationError("times must be a non-empty increasing 1-D array of seconds >= 0")
    system = ContinuousSystem(config, lam=lam, robot=robot, slack0=slack0, path=path)
    if times[-1] == 0.0:
        return np.tile(system.initial_state, (times.size, 1))
    return system.integrate(times, rtol, atol, "continuous reference (10)")


def continuous_history(
    config: RunConfig, *, robot: Robot | None = None, rtol: float = 1e-12, atol: float = 1e-12
) -> tuple[np.ndarray, np.ndarray]:
    """A start-up consistent with (10): z and l_d at t₋₁, t₋₂, t₋₃ from the continuous solution.

    (10) is integrated backward from z(t₀) at λ = h/ι (the path is defined before t₀ too), so the
    history the multistep formula reads lies on the same solution the run then follows, and the
    backward difference has its four samples from the first step
    (:meth:`fltve_lab.control.controllers.MultistepController.prime`).

    Returns:
        (past states, shape (3, 3n), z(−ι), z(−2ι), z(−3ι); past targets, shape (3, m)).
    """
    system = ContinuousSystem(config, robot=robot, slack0=config.slack0)
    times = -config.dt * np.arange(1, 4)
    targets = np.array([system.path.position(float(t)) for t in times])
    return system.integrate(times, rtol, atol, "continuous history before t₀"), targets
