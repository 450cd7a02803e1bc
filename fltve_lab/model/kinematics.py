"""Forward kinematics f(q) and Jacobians J(q) = ∂f/∂q for the tracking layer of the FLTVE.

The controllers need only the :class:`Kinematics` protocol: the tracked end-effector position f(q)
(the paper's f(η), first layer of (1)) and J(q) (first block row of W in (8)), by the closed-form
:class:`PlanarArm` (the paper's Section V robot) or :class:`UrdfKinematics` (pinocchio, any URDF).
:func:`planar_urdf` writes the planar arm's URDF, for rendering and to cross-check the two.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Protocol, Sequence, runtime_checkable

import numpy as np
import pinocchio as pin

from fltve_lab.errors import ConfigurationError, FrameNotFound, RobotError
from fltve_lab.model.urdf_safety import check_urdf_text, read_urdf_file
from fltve_lab.numerics.planar import planar_kinematics, planar_positions

_AXES = "xyz"


@runtime_checkable
class Kinematics(Protocol):
    """What the controllers need from a robot.

    Attributes:
        n_joints: Number of joints n (length of q).
        task_dim: Number of tracked position axes m (length of f(q)).
        joint_names: Names of the n joints, in the order of q (match the URDF joint names).
    """

    n_joints: int
    task_dim: int
    joint_names: tuple[str, ...]

    def position(self, q: np.ndarray) -> np.ndarray:
        """End-effector position f(q), shape (m,), in metres."""
        ...

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """Jacobian J(q) = ∂f/∂q, shape (m, n), in metres per radian (or per metre)."""
        ...

    def position_and_jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Both f(q) and J(q), computed in one pass."""
        ...

    def link_points(self, q: np.ndarray) -> np.ndarray:
        """Joint origins then the end effector, shape (n + 1, 3), world frame, metres."""
        ...


def _as_joints(q: np.ndarray, n: int) -> np.ndarray:
    """Return q as a float array of shape (n,) or raise ConfigurationError."""
    q = np.asarray(q, dtype=float)
    if q.shape != (n,):
        raise ConfigurationError(f"joint vector q must have shape ({n},), got {q.shape}")
    return q


class NonFiniteKinematics(ArithmeticError):
    """The kinematics returned NaN or inf (caught by :meth:`MultistepController.step`)."""


def checked_kinematics(kinematics: Kinematics, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """f(q) and J(q), or NonFiniteKinematics if either has a NaN or an inf, before any LAPACK routine
    sees them: an inf in J sends OpenBLAS's SVD into an endless loop, so this keeps a step from hanging."""
    position, jacobian = kinematics.position_and_jacobian(q)
    if not (np.all(np.isfinite(position)) and np.all(np.isfinite(jacobian))):
        raise NonFiniteKinematics("kinematics returned a non-finite f(q) or J(q) (NaN or inf)")
    return position, jacobian


def end_effector_positions(kinematics: Kinematics, qs: np.ndarray) -> np.ndarray:
    """f(q) for many joint vectors qs of shape (K, n) → (K, m), metres; batched where the model allows."""
    if hasattr(kinematics, "positions"):
        return kinematics.positions(qs)
    return np.array([kinematics.position(q) for q in qs])


class PlanarArm:
    """Planar N-link arm, all joints about z, links along x, base at the origin.

    With absolute link angles φ_i = Σ_{j≤i} q_j (radians) and link lengths l_i (metres):
    f(q) = [Σ l_i cos φ_i, Σ l_i sin φ_i] and
    J[:, j] = [−Σ_{i≥j} l_i sin φ_i, Σ_{i≥j} l_i cos φ_i].

    Args:
        link_lengths: l_1..l_N in metres (N ≥ 2, all positive and finite, else ConfigurationError).
    """

    task_dim = 2

    def __init__(self, link_lengths: Sequence[float]):
        lengths = np.array(link_lengths, dtype=float).reshape(-1)
        if lengths.size < 2:
            raise ConfigurationError(f"a planar arm needs at least 2 links, got {lengths.size}")
        if not np.all(np.isfinite(lengths) & (lengths > 0)):
            raise ConfigurationError(f"link lengths must be positive and finite, got {lengths.tolist()}")
        lengths.setflags(write=False)
        self.link_lengths: np.ndarray = lengths
        self.n_joints: int = int(lengths.size)
        self.joint_names: tuple[str, ...] = tuple(f"joint{i + 1}" for i in range(self.n_joints))

    def position(self, q: np.ndarray) -> np.ndarray:
        """End-effector position f(q) = [x, y] in metres for joint angles q (radians)."""
        return self.position_and_jacobian(q)[0]

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """Jacobian ∂f/∂q, shape (2, n), metres per radian."""
        return self.position_and_jacobian(q)[1]

    def position_and_jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """f(q) (metres) and J(q) (metres per radian) by the compiled kernel every run uses."""
        position, rows = np.empty(2), np.empty(2 * self.n_joints)
        planar_kinematics(self.link_lengths, _as_joints(q, self.n_joints), position, rows)
        return position, rows.reshape(2, self.n_joints)

    def positions(self, qs: np.ndarray) -> np.ndarray:
        """f(q) for many configurations at once: qs of shape (K, n) → (K, 2), metres."""
        qs = np.asarray(qs, dtype=float)
        if qs.ndim != 2 or qs.shape[1] != self.n_joints:
            raise ConfigurationError(f"joint trajectory must have shape (K, {self.n_joints}), got {qs.shape}")
        tips = np.empty((qs.shape[0], 2))
        planar_positions(self.link_lengths, np.ascontiguousarray(qs), tips)
        return tips

    def link_points(self, q: np.ndarray) -> np.ndarray:
        """Base, joint 2..N origins and end effector, shape (n + 1, 3), metres (z = 0)."""
        # Joint origins: running sums of the link vectors l_i e^{iφ_i} from the base.
        heads = np.cumsum(self.link_lengths * np.exp(1j * np.cumsum(_as_joints(q, self.n_joints))))
        points = np.zeros((self.n_joints + 1, 3))
        points[1:, 0] = heads.real
        points[1:, 1] = heads.imag
        return points


def parse_axes(axes: str) -> list[int]:
    """Indices of the tracked world axes ``axes``, a non-empty subset of "xyz" in order: [0, 1] for "xy".

    Raises:
        ConfigurationError: If ``axes`` is empty, repeats or reorders axes, or has other letters.
    """
    indices = [_AXES.find(axis) for axis in axes] if isinstance(axes, str) else [-1]
    if not indices or -1 in indices or indices != sorted(set(indices)):
        raise ConfigurationError(f"axes must be a non-empty subset of 'xyz' in order (e.g. 'xy', 'xyz'), got {axes!r}")
    return indices


class UrdfKinematics:
    """Kinematics of a URDF robot via pinocchio, tracking a frame's position on chosen axes.

    f(q) is the translation of ``ee_frame`` in the model's world (the URDF root link) on the
    tracked axes; J(q) is the matching rows of the translational part of the frame Jacobian in
    pinocchio's LOCAL_WORLD_ALIGNED convention (world axes, origin at the frame), which is
    exactly ∂f/∂q.

    Only joints that move ``ee_frame`` (its supporting chain) are kept; any other joint (e.g.
    gripper fingers) is locked at 0 clipped into its limits and named in ``locked_joints``.
    Continuous joints take an angle in radians like revolute ones.

    Not thread-safe: each call reuses one preallocated pinocchio ``Data``. A thread that
    evaluates kinematics beside the engine (e.g. for display) needs its own instance.

    Args:
        urdf: URDF text, or a path to a ``.urdf`` file. Checked by :mod:`fltve_lab.model.urdf_safety`
            first (a file by ``read_urdf_file``, mesh paths included); no mesh is parsed.
        ee_frame: Name of the end-effector frame (a link or joint name of the URDF).
        axes: Tracked world axes, a non-empty subset of "xyz" in order.

    Attributes:
        lower_limits, upper_limits: The URDF's joint limits, radians or metres (±inf if none,
            e.g. continuous joints).
        model, frame_id: The reduced pinocchio model and the index of ``ee_frame`` in it.
        rows: The tracked world axes as indices into (x, y, z).

    Raises:
        RobotError: If the URDF cannot be read or built, has unsupported joints, or no joint
            moves ``ee_frame``.
        FrameNotFound: If ``ee_frame`` is not a frame of the model (lists the frames).
        ConfigurationError: If ``axes`` is invalid.
    """

    def __init__(self, urdf: str | Path, ee_frame: str, axes: str = "xy"):
        self._axes = parse_axes(axes)
        is_path = isinstance(urdf, Path) or "<" not in urdf
        full = build_model(read_urdf_file(urdf) if is_path else urdf)
        if not full.existFrame(ee_frame):
            raise FrameNotFound(ee_frame, [frame.name for frame in full.frames])
        self.model, self.locked_joints = _reduce_to_chain(full, ee_frame)
        if self.model.nv == 0:
            raise RobotError(f"no movable joint moves frame {ee_frame!r}; choose a frame further along the arm")
        self._check_joint_types()
        self.data = self.model.createData()
        self.frame_id: int = self.model.getFrameId(ee_frame)
        self.ee_frame = ee_frame
        self.n_joints: int = int(self.model.nv)
        self.task_dim: int = len(self._axes)
        self.joint_names: tuple[str, ...] = tuple(self.model.names[1:])
        self.rows: np.ndarray = np.array(self._axes)
        self._unbounded = [j.idx_q for j in self.model.joints[1:] if j.nq == 2]
        self._config = pin.neutral(self.model)
        self.lower_limits, self.upper_limits = self._limits()

    def _check_joint_types(self) -> None:
        for name, joint in zip(self.model.names[1:], self.model.joints[1:]):
            if joint.nv != 1 or joint.nq not in (1, 2):
                raise RobotError(
                    f"joint {name!r} is of type {joint.shortname()}; "
                    "only revolute, continuous and prismatic joints are supported"
                )

    def _limits(self) -> tuple[np.ndarray, np.ndarray]:
        lower = np.full(self.n_joints, -np.inf)
        upper = np.full(self.n_joints, np.inf)
        for joint in self.model.joints[1:]:
            if joint.nq == 1:
                lower[joint.idx_v] = self.model.lowerPositionLimit[joint.idx_q]
                upper[joint.idx_v] = self.model.upperPositionLimit[joint.idx_q]
        lower[np.abs(lower) >= 1e300] = -np.inf
        upper[np.abs(upper) >= 1e300] = np.inf
        lower.setflags(write=False)
        upper.setflags(write=False)
        return lower, upper

    def configuration(self, q: np.ndarray) -> np.ndarray:
        """Pinocchio configuration for joint values q (cos/sin pairs for continuous joints).

        The returned array may be an internal buffer, overwritten by the next call.
        """
        q = _as_joints(q, self.n_joints)
        if not self._unbounded:
            return q
        for joint in self.model.joints[1:]:
            _write_angle(self._config, joint, q[joint.idx_v])
        return self._config

    def position(self, q: np.ndarray) -> np.ndarray:
        """End-effector position on the tracked axes, shape (m,), metres, world frame."""
        pin.forwardKinematics(self.model, self.data, self.configuration(q))
        placement = pin.updateFramePlacement(self.model, self.data, self.frame_id)
        return placement.translation[self.rows]

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """Jacobian ∂f/∂q, shape (m, n), LOCAL_WORLD_ALIGNED translational rows."""
        return self.position_and_jacobian(q)[1]

    def position_and_jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """f(q) and J(q) from one kinematic pass along the end effector's chain.

        ``computeFrameJacobian`` runs the forward pass over the frame's supporting joints and
        updates ``data.oMf`` for the frame, so the position comes for free.
        """
        jac6 = pin.computeFrameJacobian(
            self.model, self.data, self.configuration(q), self.frame_id, pin.LOCAL_WORLD_ALIGNED
        )
        jac6 = np.reshape(jac6, (6, self.n_joints))  # eigenpy returns 1-D for n = 1
        return self.data.oMf[self.frame_id].translation[self.rows], jac6[self.rows]

    def link_points(self, q: np.ndarray) -> np.ndarray:
        """Joint origins (model order) then the end-effector frame, shape (n + 1, 3), metres."""
        pin.forwardKinematics(self.model, self.data, self.configuration(q))
        placement = pin.updateFramePlacement(self.model, self.data, self.frame_id)
        points = [self.data.oMi[i].translation for i in range(1, self.model.njoints)]
        return np.array(points + [placement.translation]).reshape(self.n_joints + 1, 3)


class JointPlacements:
    """Placements ``T_parent_child`` of URDF joints' child links in their parents, for rendering.

    Pinocchio's frame kinematics on the full model (``oMf[parent]⁻¹ · oMf[child]`` per joint), the
    controllers' kinematics, not a second one; undriven joints are held as :class:`UrdfKinematics` locks them.

    Not thread-safe (one preallocated ``Data``): one instance per thread that renders.

    Args:
        urdf_text: The robot's (checked) URDF text.
        joints: (joint name, parent link, child link) of every rendered joint frame, in order.
        driven: Names of the joints in the order of the controllers' q.

    Raises:
        RobotError: The URDF does not build, or a link or driven joint is not in it.
    """

    def __init__(self, urdf_text: str, joints: Sequence[tuple[str, str, str]], driven: Sequence[str]):
        self.model = build_model(urdf_text)
        self.data = self.model.createData()
        frames = {frame.name: index for index, frame in enumerate(self.model.frames)}
        missing = sorted({link for _, parent, child in joints for link in (parent, child)} - set(frames))
        if missing:
            raise RobotError(f"links {missing} of the rendered URDF are not frames of its pinocchio model")
        self._pairs = [(frames[parent], frames[child]) for _, parent, child in joints]
        self._slots: list[tuple[int, int]] = []  # (index in q, pinocchio joint id)
        for index, name in enumerate(driven):
            if not self.model.existJointName(name):
                raise RobotError(f"driven joint {name!r} is not in the URDF")
            self._slots.append((index, self.model.getJointId(name)))
        driven_ids = {joint_id for _, joint_id in self._slots}
        self._config = _rest_configuration(self.model, [j for j in range(1, self.model.njoints) if j not in driven_ids])

    def local(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Each rendered joint's child link in its parent's frame at the controllers' q (``driven`` order).

        Returns:
            (wxyz, xyz): unit quaternions (k × 4, scalar first) and translations (k × 3, metres).
        """
        for index, joint_id in self._slots:
            _write_angle(self._config, self.model.joints[joint_id], q[index])
        pin.framesForwardKinematics(self.model, self.data, self._config)
        placements = self.data.oMf
        wxyz = np.empty((len(self._pairs), 4))
        xyz = np.empty((len(self._pairs), 3))
        for row, (parent, child) in enumerate(self._pairs):
            relative = placements[parent].actInv(placements[child])
            x, y, z, w = pin.Quaternion(relative.rotation).coeffs()
            wxyz[row] = (w, x, y, z)
            xyz[row] = relative.translation
        return wxyz, xyz


def build_model(text: str) -> pin.Model:
    """Pinocchio model (no geometry, so no mesh is read) of URDF text, checked by
    :func:`~fltve_lab.model.urdf_safety.check_urdf_text` first.

    Raises:
        RobotError: With a one-line reason if the text is refused or pinocchio rejects it.
    """
    check_urdf_text(text)
    try:
        return pin.buildModelFromXML(text)
    except (ValueError, RuntimeError) as err:
        lines = str(err).strip().splitlines() or [type(err).__name__]
        raise RobotError(f"URDF could not be built into a pinocchio model: {lines[0]}") from None


def _rest_configuration(model: pin.Model, joint_ids: Sequence[int]) -> np.ndarray:
    """Pinocchio's neutral configuration with each one-coordinate joint of ``joint_ids`` at 0 clipped
    into its limits: where a joint nobody drives is held."""
    config = pin.neutral(model)
    for joint in (model.joints[j] for j in joint_ids):
        if joint.nq == 1:
            lower, upper = model.lowerPositionLimit[joint.idx_q], model.upperPositionLimit[joint.idx_q]
            config[joint.idx_q] = min(max(0.0, lower), upper)
    return config


def _write_angle(config: np.ndarray, joint, angle: float) -> None:
    """A joint's value into a pinocchio configuration: (cos, sin) for a continuous joint."""
    if joint.nq == 2:
        config[joint.idx_q] = math.cos(angle)
        config[joint.idx_q + 1] = math.sin(angle)
    else:
        config[joint.idx_q] = angle


def _reduce_to_chain(model: pin.Model, ee_frame: str) -> tuple[pin.Model, tuple[str, ...]]:
    """Lock every joint that does not support ``ee_frame``; return the model and locked names."""
    parent = model.frames[model.getFrameId(ee_frame)].parentJoint
    support = set(model.supports[parent])
    locked = [j for j in range(1, model.njoints) if j not in support]
    if not locked:
        return model, ()
    reduced = pin.buildReducedModel(model, locked, _rest_configuration(model, locked))
    return reduced, tuple(model.names[j] for j in locked)


_PALETTE = (
    ("link_a", "0.20 0.45 0.80 1"),
    ("link_b", "0.95 0.55 0.15 1"),
    ("joint", "0.15 0.15 0.18 1"),
    ("base", "0.55 0.57 0.60 1"),
    ("tip", "0.85 0.15 0.20 1"),
)


def _num(value: float) -> str:
    return format(value, ".12g")


def planar_urdf(n: int, link_length: float = 1.0) -> str:
    """URDF text (deterministic) of the n-link (n ≥ 2) arm :class:`PlanarArm` ([link_length] * n), metres.

    Revolute joints "joint1".."jointN" about z, links along x (a box per link, a dark cylinder at
    each joint, alternating link colours), a fixed joint "ee_joint" to the end-effector link "ee"
    at the tip. URDF joint limits are ±2π radians; the controller's limits are its own.

    Raises:
        ConfigurationError: If n < 2 or link_length is not positive and finite.
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 2:
        raise ConfigurationError(f"a planar arm needs an integer n >= 2 links, got {n!r}")
    if not (math.isfinite(link_length) and link_length > 0):
        raise ConfigurationError(f"link_length must be positive and finite, got {link_length!r}")
    length, half, base = _num(link_length), _num(link_length / 2), _num(0.3 * link_length)
    width, radius = _num(0.08 * link_length), _num(0.07 * link_length)
    limit = _num(2 * math.pi)
    lines = [
        '<?xml version="1.0"?>',
        f"<!-- Planar {n}-link arm, generated by fltve_lab.model.kinematics.planar_urdf({n}, {length}). -->",
        f'<robot name="planar{n}">',
    ]
    lines += [f'  <material name="{name}"><color rgba="{rgba}"/></material>' for name, rgba in _PALETTE]
    lines += [
        '  <link name="base">',
        f'    <visual><geometry><box size="{base} {base} {_num(0.06 * link_length)}"/></geometry>'
        '<material name="base"/></visual>',
        "  </link>",
    ]
    for i in range(1, n + 1):
        parent = "base" if i == 1 else f"link{i - 1}"
        origin = "0 0 0" if i == 1 else f"{length} 0 0"
        colour = "link_a" if i % 2 else "link_b"
        lines += [
            f'  <link name="link{i}">',
            f'    <visual><origin xyz="{half} 0 0"/><geometry><box size="{length} {width} {width}"/></geometry>'
            f'<material name="{colour}"/></visual>',
            f'    <visual><geometry><cylinder radius="{radius}" length="{_num(0.12 * link_length)}"/></geometry>'
            '<material name="joint"/></visual>',
            "  </link>",
            f'  <joint name="joint{i}" type="revolute">',
            f'    <parent link="{parent}"/><child link="link{i}"/>',
            f'    <origin xyz="{origin}"/><axis xyz="0 0 1"/>',
            f'    <limit lower="-{limit}" upper="{limit}" effort="100" velocity="10"/>',
            "  </joint>",
        ]
    lines += [
        '  <link name="ee">',
        f'    <visual><geometry><sphere radius="{_num(0.06 * link_length)}"/></geometry>'
        '<material name="tip"/></visual>',
        "  </link>",
        '  <joint name="ee_joint" type="fixed">',
        f'    <parent link="link{n}"/><child link="ee"/><origin xyz="{length} 0 0"/>',
        "  </joint>",
        "</robot>",
    ]
    return "\n".join(lines) + "\n"
