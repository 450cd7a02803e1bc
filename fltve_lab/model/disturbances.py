"""Disturbances and noise, the paper's stated future work (Section VI).

Two entry points, both seeded so runs repeat exactly:

* measurement noise: the controller evaluates f, J and the limit rows at q̂_k = q_k + n_k,
  n_k ~ N(0, σ_q² I), while its multistep history keeps the commanded joints;
* a disturbance on ν: ν_k ← ν_k + w_k with w_k = c + a sin(2π t_k / P) + N(0, σ_ν² I)
  (units of ν: m/s in the tracking rows, rad/s in the others), so ν̃_k gains ι w_k.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np

from fltve_lab.errors import ConfigurationError

__all__ = ["DISTURBANCE_FIELDS", "Disturbance", "DisturbanceSettings"]


@dataclass(frozen=True)
class DisturbanceSettings:
    """The six disturbance settings, declared and validated once.

    :class:`~fltve_lab.run.config.RunConfig` and the lab's ``LabSettings`` are these settings
    plus their own, so a run and the lab name, default and check the noise alike.

    Args:
        joint_noise_std: σ_q ≥ 0 of the noise on measured joints, radians.
        nu_noise_std, nu_constant, nu_periodic_amplitude, nu_periodic_period: σ_ν ≥ 0, c, a and
            P > 0 (seconds) of w in the module docstring, added to every row of ν.
        seed: Seed of the noise generator, an integer in [0, 2³²) (each controller draws its
            own sequence from it).

    Raises:
        ConfigurationError: A value out of range (or c, a not finite), naming it and the valid range.
    """

    joint_noise_std: float = 0.0
    nu_noise_std: float = 0.0
    nu_constant: float = 0.0
    nu_periodic_amplitude: float = 0.0
    nu_periodic_period: float = 10.0
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("joint_noise_std", "nu_noise_std"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ConfigurationError(f"{name} must be a finite number >= 0, got {value}")
        for name in ("nu_constant", "nu_periodic_amplitude"):
            if not np.isfinite(getattr(self, name)):
                raise ConfigurationError(f"{name} must be finite, got {getattr(self, name)}")
        if not (np.isfinite(self.nu_periodic_period) and self.nu_periodic_period > 0):
            raise ConfigurationError(f"nu_periodic_period must be positive seconds, got {self.nu_periodic_period}")
        if not (isinstance(self.seed, (int, np.integer)) and 0 <= self.seed < 2**32):
            raise ConfigurationError(f"noise seed must be an integer in [0, 2³²), got {self.seed!r}")

    @property
    def active(self) -> bool:
        """Whether anything is added at all."""
        return any((self.joint_noise_std, self.nu_noise_std, self.nu_constant, self.nu_periodic_amplitude))

    def disturbance(self) -> Disturbance | None:
        """A fresh seeded :class:`Disturbance` with these settings, or None when nothing is added."""
        if not self.active:
            return None
        return Disturbance(**{name: getattr(self, name) for name in DISTURBANCE_FIELDS})


DISTURBANCE_FIELDS: tuple[str, ...] = tuple(f.name for f in fields(DisturbanceSettings))  # in declaration order


@dataclass(frozen=True)
class Disturbance(DisturbanceSettings):
    """Seeded measurement noise and additive disturbances on ν: the settings and their generator.

    The settings are fixed (the lab swaps in a fresh instance to change them); the generator
    advances with every draw and :meth:`reset` restarts it.
    """

    _rng: np.random.Generator = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        super().__post_init__()
        self.reset()

    def reset(self) -> None:
        """Restart the seeded noise sequence."""
        object.__setattr__(self, "_rng", np.random.default_rng(self.seed))

    def measure(self, q: np.ndarray) -> np.ndarray:
        """q̂ = q + n, the joints as the controller measures them."""
        if self.joint_noise_std == 0:
            return q
        return q + self._rng.normal(0.0, self.joint_noise_std, size=q.shape)

    def on_nu(self, t: float, size: int) -> np.ndarray | float:
        """w(t), added to ν (shape (size,), or the scalar 0 when there is none)."""
        w: np.ndarray | float = self.nu_constant
        if self.nu_periodic_amplitude:
            w = w + self.nu_periodic_amplitude * np.sin(2 * np.pi * t / self.nu_periodic_period)
        if self.nu_noise_std:
            w = w + self._rng.normal(0.0, self.nu_noise_std, size=size)
        return w
