"""Model records shared by control and identification (no control code here).

GravityModel: the support torque f(theta) = c_sin sin(theta) + c_cos cos(theta) + c0
+ c_lin theta [N m], the torque the actuator must give to hold the limb still at theta.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import overload

import numpy as np

from jointlab.errors import JointlabError


@dataclass(frozen=True)
class GravityModel:
    """Support torque model f(theta) [N m]; c_sin, c_cos, c0 in N m, c_lin in N m/rad."""

    c_sin: float = 0.0
    c_cos: float = 0.0
    c0: float = 0.0
    c_lin: float = 0.0

    def __post_init__(self) -> None:
        for n in ("c_sin", "c_cos", "c0", "c_lin"):
            v = getattr(self, n)
            if not math.isfinite(v):
                raise JointlabError(f"GravityModel.{n}={v!r} must be finite")

    @overload
    def __call__(self, theta: float) -> float: ...
    @overload
    def __call__(self, theta: np.ndarray) -> np.ndarray: ...

    def __call__(self, theta: float | np.ndarray) -> float | np.ndarray:
        """f(theta) [N m] for theta [rad] (float or array)."""
        return (self.c_sin * np.sin(theta) + self.c_cos * np.cos(theta) + self.c0
                + self.c_lin * theta)

    def scaled(self, factor: float) -> GravityModel:
        """The same model times ``factor`` (a model error of factor - 1)."""
        return GravityModel(self.c_sin * factor, self.c_cos * factor, self.c0 * factor,
                            self.c_lin * factor)

    @classmethod
    def fit(cls, theta: np.ndarray, support_torque: np.ndarray,
            terms: tuple[str, ...] = ("c_sin", "c_cos", "c0")) -> GravityModel:
        """Least-squares fit of the chosen terms to samples (theta [rad], torque [N m])."""
        theta = np.asarray(theta, dtype=float).ravel()
        y = np.asarray(support_torque, dtype=float).ravel()
        if theta.shape != y.shape or theta.size < len(terms):
            raise JointlabError(f"gravity fit needs at least {len(terms)} samples of equal length")
        if not (np.all(np.isfinite(theta)) and np.all(np.isfinite(y))):
            raise JointlabError("gravity fit: samples contain NaN or inf")
        basis = {"c_sin": np.sin(theta), "c_cos": np.cos(theta), "c0": np.ones_like(theta),
                 "c_lin": theta}
        unknown = set(terms) - set(basis)
        if unknown:
            raise JointlabError(f"unknown gravity terms {sorted(unknown)}; valid: {list(basis)}")
        X = np.column_stack([basis[t] for t in terms])
        coef, *_ = np.linalg.lstsq(X, y, rcond=None)
        return cls(**{t: float(c) for t, c in zip(terms, coef, strict=True)})
