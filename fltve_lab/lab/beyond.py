"""The "Beyond the paper" folder: robot, layer-4 task presets, moving limits, FLTVE's formula
and disturbances, each labelled with whether it applies at once or restarts from q(t₀).

Collapsed by default, so a lecturer's first view is the paper's experiment. Like the rest of
the panel, callbacks only submit settings (:meth:`~fltve_lab.lab.engine.LabEngine.update`);
:meth:`BeyondControls.update` brings the controls and the A, B, d line back in line with what
the engine runs (e.g. after a refused change), from the display thread.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import viser

from fltve_lab.formulas import FORMULAS
from fltve_lab.lab.inputs import ClientInputs, assign, on_client_update, show_in_force
from fltve_lab.lab.settings import LabSettings, default_width_deg
from fltve_lab.lab.snapshot import LabSnapshot, TaskView
from fltve_lab.model.robots import example_robot_data_root

__all__ = ["BeyondControls", "TASK_LABELS", "LIMIT_LABELS", "FORMULA_LABELS", "NOISE_INPUTS", "lab_robot_choices",
           "task_line", "formula_line"]

BUILTIN_ROBOTS = ("planar6", "planar3", "planar12", "arm7")  # shipped with the package

ERD_ROBOTS = ("panda", "ur3", "ur5", "ur10", "kinova", "xarm7", "z1")
"""example-robot-data arms offered when that package is installed: each tracks the paper's
path, the circle and the 3-D curve at the 30° default band (kinova from its own start pose
:data:`fltve_lab.model.robots.KINOVA_Q0`; the URDF's default pose diverged within seconds)."""

TASK_LABELS = {"posture": "posture Σq̇ = 0", "lock": "lock joint k", "couple": "couple joints i, j", "none": "none"}
"""Layer-4 presets in the page (``lock`` and ``couple`` take their joints from the selectors)."""

LIMIT_LABELS = {
    "constant": "constant q(t₀) ± w",
    "shrinking": "shrinking ±w → ±w/2 (τ = 10 s)",
    "oscillating": "oscillating: centre ± w/3 (P = 20 s)",
}
"""Band shapes q±(t) of :func:`fltve_lab.model.limits.make_limits`, w = the limit width."""

FORMULA_LABELS = {"paper": "paper's (18)", "conventional": "conventional (19)'s", "euler": "Euler forward"}
"""FLTVE's discretisation formulas (:data:`fltve_lab.formulas.FORMULAS`)."""

NOISE_INPUTS = {
    "joint_noise_std": ("σ_q joints (rad)", 0.0, 0.1, 1e-6),
    "nu_noise_std": ("σ_ν on ν", 0.0, 1.0, 1e-6),
    "nu_constant": ("c, constant on ν", -1.0, 1.0, 1e-4),
    "nu_periodic_amplitude": ("a, periodic on ν", 0.0, 1.0, 1e-4),
    "nu_periodic_period": ("P, its period (s)", 0.1, 100.0, 0.1),
    "seed": ("Noise seed", 0, 2**31 - 1, 1),
}
"""Disturbance inputs: (label, min, max, step) per :data:`~fltve_lab.model.disturbances.DISTURBANCE_FIELDS`."""

NOTE = (
    "<small>The paper's future work, on the core's building blocks. **Restart from q(t₀)**: robot, "
    "limits q±(t), FLTVE formula. **At once**: layer-4 task (`controller.task`), disturbances "
    "(`controller.disturbance`, a fresh seeded sequence). A new robot also resets the limit width "
    "(15° planar, 30° spatial).</small>"
)

NOISE_NOTE = (
    "<small>q̂ = q + N(0, σ_q²) is what every controller measures; w(t) = c + a sin(2πt/P) + N(0, σ_ν²) "
    "is added to every row of ν (every controller, each its own seeded draws).</small>"
)


def lab_robot_choices(current: str) -> tuple[str, ...]:
    """Robots in the dropdown: the shipped ones, the example-robot-data arms if installed, and
    ``current`` (e.g. a URDF path given to ``serve``) if it is none of those."""
    choices = list(BUILTIN_ROBOTS)
    if example_robot_data_root() is not None:
        choices += ERD_ROBOTS
    if current not in choices:
        choices.insert(0, current)
    return tuple(choices)


def _row(values: np.ndarray) -> str:
    return "[" + " ".join(f"{v:g}" for v in values) + "]"


def task_line(task: TaskView) -> str:
    """One line: the layer-4 task A q̇ + B q = d in force (its first row)."""
    if task.A.shape[0] == 0:
        return "<small>Layer 4 off: FLTVE has no A q̇ + B q = d row.</small>"
    b = "0" if not np.any(task.B) else _row(task.B[0])
    d = "0" if not np.any(task.d) else _row(task.d)
    return f"<small>A q̇ + B q = d with A = {_row(task.A[0])}, B = {b}, d = {d}: holds {task.quantity}.</small>"


def formula_line(settings: LabSettings) -> str:
    """FLTVE's formula, its order and the h range where it is stable, and where h is now."""
    formula = FORMULAS[settings.formula]
    state = "inside" if formula.is_stable_gain(settings.gain) else "**outside**"
    return f"<small>{formula.describe()}; h = {settings.gain:.4g} is {state}.</small>"


class BeyondControls:
    """The folder's controls; built inside the caller's GUI container, from the engine's
    ``settings`` and first ``snapshot`` (robot, task).

    Args:
        submit: Sends settings changes to the engine (first argument: the client that asked,
            which is told of a refusal, or None); returns False if they were refused.
        on_width: Sets the page's limit-width slider (degrees) when a new robot resets it.
        inputs: The client-input checks (as :class:`~fltve_lab.lab.views.LabView`'s).
    """

    def __init__(
        self,
        server: viser.ViserServer,
        settings: LabSettings,
        snapshot: LabSnapshot,
        submit: Callable[..., bool],
        on_width: Callable[[float], None],
        inputs: ClientInputs | None = None,
    ):
        gui = server.gui
        self._inputs = inputs
        self._submit, self._on_width = submit, on_width
        self._n = snapshot.robot.n
        self._robot_name = snapshot.robot.name
        joints = self._joint_options(self._n)
        kind, k, i, j = self._task_selectors(settings.task_name)
        with gui.add_folder("Beyond the paper", expand_by_default=False):
            gui.add_markdown(NOTE)
            self.robot = gui.add_dropdown("Robot · restarts", lab_robot_choices(self._robot_name),
                                          initial_value=self._robot_name,
                                          hint="Spatial arms track x, y, z (m = 3) through pinocchio; paths are placed by the core")
            self.task = gui.add_dropdown("Layer-4 task · at once", tuple(TASK_LABELS.values()),
                                         initial_value=TASK_LABELS[kind], hint="A q̇ + B q = d: FLTVE layer 4 and QP IK's equality (not the conventional (19))")
            self.lock_joint = gui.add_dropdown("Locked joint k", joints, initial_value=k, visible=kind == "lock")
            self.couple_first = gui.add_dropdown("Coupled joint i", joints, initial_value=i, visible=kind == "couple")
            self.couple_second = gui.add_dropdown("Coupled joint j", joints, initial_value=j, visible=kind == "couple",
                                                  hint="q̇_i − q̇_j = 0: q_i − q_j stays constant")
            self.task_line = gui.add_markdown(task_line(snapshot.task))
            self.limits = gui.add_dropdown("Limits q±(t) · restarts", tuple(LIMIT_LABELS.values()),
                                           initial_value=LIMIT_LABELS[settings.limits],
                                           hint="Their rates q̇± enter ν (layers 2, 3); the joints plot draws the moving band")
            self.formula = gui.add_dropdown("FLTVE formula · restarts", tuple(FORMULA_LABELS.values()),
                                            initial_value=FORMULA_LABELS[settings.formula],
                                            hint="The conventional controller keeps its own (19)")
            self.formula_line = gui.add_markdown(formula_line(settings))
            with gui.add_folder("Disturbances · at once", expand_by_default=False):
                self.noise = {
                    name: gui.add_number(label, type(low)(getattr(settings, name)), min=low, max=high, step=step)
                    for name, (label, low, high, step) in NOISE_INPUTS.items()
                }
                gui.add_markdown(NOISE_NOTE)
        self._connect()

    @staticmethod
    def _joint_options(n: int) -> tuple[str, ...]:
        return tuple(str(i + 1) for i in range(n))

    def _task_selectors(self, name: str) -> tuple[str, str, str, str]:
        """(kind, k, i, j) selector values for a task name; joints default to 1, 1, 2 (clipped to n)."""
        kind, _, argument = name.partition(":")
        k, i, j = "1", "1", str(min(2, self._n))
        if kind == "lock":
            k = argument
        elif kind == "couple":
            i, j = argument.split(",")
        return kind, k, i, j

    def _send_task(self, client: viser.ClientHandle | None, changed, value: str) -> None:
        """The task the selectors describe, ``changed`` (one of them) now at the client's ``value``."""
        task, k, i, j = (value if control is changed else control.value
                         for control in (self.task, self.lock_joint, self.couple_first, self.couple_second))
        kind = next(key for key, label in TASK_LABELS.items() if label == task)
        self.lock_joint.visible = kind == "lock"
        self.couple_first.visible = self.couple_second.visible = kind == "couple"
        if kind == "lock":  # joints as the selectors' 1-based strings
            self._submit(client, task=f"lock:{k}")
        elif kind == "couple":
            if i != j:  # else wait for two different joints
                self._submit(client, task=f"couple:{i},{j}")
        else:
            self._submit(client, task=None, posture=kind == "posture")

    def _send_robot(self, client: viser.ClientHandle | None, name: str) -> None:
        # name: one of the dropdown's options (ClientInputs refuses others)
        width = default_width_deg(name.startswith("planar"))
        if self._submit(client, robot=name, width_deg=width):
            self._on_width(width)

    def _connect(self) -> None:
        limits = {label: key for key, label in LIMIT_LABELS.items()}
        formulas = {label: key for key, label in FORMULA_LABELS.items()}
        on_client_update(self._inputs, self.robot, lambda e, v: self._send_robot(e.client, v))
        for control in (self.task, self.lock_joint, self.couple_first, self.couple_second):
            on_client_update(self._inputs, control, lambda e, v, control=control: self._send_task(e.client, control, v))
        on_client_update(self._inputs, self.limits, lambda e, v: self._submit(e.client, limits=limits[v]))
        on_client_update(self._inputs, self.formula, lambda e, v: self._submit(e.client, formula=formulas[v]))
        for name, control in self.noise.items():
            cast = int if name == "seed" else float
            on_client_update(self._inputs, control,
                             lambda e, v, name=name, cast=cast: self._submit(e.client, **{name: cast(v)}))

    def update(self, snapshot: LabSnapshot, requested: LabSettings, mark: int | None = None) -> None:
        """Follow the engine: joint selectors for a new robot, the task line, refused changes
        (display thread only; only what differs is sent to the page).

        Writing a control runs its callbacks at once, in this thread: call this while ``submit``
        refuses every change (:meth:`LabGui.update` does), so that they send nothing."""
        if snapshot.robot.n != self._n:
            self._n = snapshot.robot.n
            joints = self._joint_options(self._n)
            for control in (self.lock_joint, self.couple_first, self.couple_second):
                control.options = joints
        kind, k, i, j = self._task_selectors(requested.task_name)
        values = [(self.task, TASK_LABELS[kind]), (self.lock_joint, k), (self.couple_first, i),
                  (self.couple_second, j), (self.robot, requested.robot or snapshot.robot.name),
                  (self.limits, LIMIT_LABELS[requested.limits]), (self.formula, FORMULA_LABELS[requested.formula])]
        values += [(control, type(control.value)(getattr(requested, name))) for name, control in self.noise.items()]
        for control, value in values:
            show_in_force(self._inputs, control, value, mark)
        assign(self.lock_joint, "visible", kind == "lock")
        assign(self.couple_first, "visible", kind == "couple")
        assign(self.couple_second, "visible", kind == "couple")
        assign(self.task_line, "content", task_line(snapshot.task))
        assign(self.formula_line, "content", formula_line(requested))
