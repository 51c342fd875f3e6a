"""Constraints of the sliding-mode levels (paper, Sections 4.2, 5.3, 6.4).

Sign convention (DESIGN): an inequality is ``phi <= 0``, an equality ``phi = 0``.

* :class:`PositionConstraint` is a constraint ``sigma(q, t) <= 0`` (or ``= 0``) on
  the configuration. It is raised to relative degree one in the joint
  acceleration by eq. (24), ``phi = sigma + K * d(sigma)/dt``, where
  ``d(sigma)/dt = grad(sigma) . qdot + d(sigma)/dt|_explicit`` (Section 6.4 for
  moving constraints), and has ``L_g phi = K grad(sigma)`` (eqs. 22, 26, 28).
* :class:`SpeedConstraint` depends on the joint speed directly, ``phi(q, qdot)``,
  with ``L_g phi = d(phi)/d(qdot)`` (eq. 22 and the remark after eq. 26).

A constraint object is a *group* of rows (for example the six workspace rows of
eq. 51); groups are what the active-set reports and plots name.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from tpsm_envs._checks import as_flag, integer_at_least, is_number, real_array, shown
from tpsm_envs.errors import ConfigurationError

__all__ = [
    "Constraint",
    "ConstraintRows",
    "Context",
    "FunctionConstraint",
    "JointPositionLimits",
    "JointSpeedLimits",
    "PositionConstraint",
    "SpeedConstraint",
]


class Context(Protocol):
    """What constraints and tasks read at one tick.

    A scenario's context caches the kinematics for one ``(q, qdot, t)``; it
    must at least carry these three attributes.
    """

    q: NDArray[np.float64]
    qdot: NDArray[np.float64]
    t: float


@dataclass(frozen=True)
class ConstraintRows:
    """Evaluated rows of one constraint group.

    Attributes:
        phi: Sliding functions, shape (m,).
        lg: ``L_g phi = d(phi)/d(qdot)``, shape (m, n).
        sigma: The original constraint functions (``phi`` itself for speed
            constraints), shape (m,).
        moving: Which rows the robot cannot keep while it comes to rest: a
            nonzero explicit time derivative at this state (a moving
            constraint, Section 6.4: it moves whether the robot does or not),
            or a speed row that ``qdot = 0`` does not meet (:class:`SpeedConstraint`).
            The safe stop's brake does not keep them. False (none), True (all),
            or a mask of shape (m,).
    """

    phi: NDArray[np.float64]
    lg: NDArray[np.float64]
    sigma: NDArray[np.float64]
    moving: bool | NDArray[np.bool_] = False


def _positive_vector(value: ArrayLike, size: int, name: str) -> NDArray[np.float64]:
    arr = real_array(value)
    if arr is None or arr.size not in (1, size) or arr.ndim > 1:
        raise ConfigurationError(name, f"must be one number or {size} numbers (one per row), got {shown(value)}")
    arr = np.broadcast_to(arr.ravel(), (size,)).copy()
    if not np.all(np.isfinite(arr)) or np.any(arr <= 0.0):
        raise ConfigurationError(name, f"must be finite and > 0, got {shown(value)}")
    return arr


class Constraint(ABC):
    """A group of level-1 (or any sliding-mode level) constraint rows.

    Args:
        name: Group name used in reports, e.g. ``"x_max"``.
        size: Number of rows m.
        equality: True for ``phi = 0`` rows (two-sided sliding), False for
            ``phi <= 0``.
        row_names: Optional label per row; default ``name[i]`` (i = 0..m-1),
            or just ``name`` for a one-row group.
    """

    def __init__(self, name: str, size: int, equality: bool = False, row_names: list[str] | None = None) -> None:
        self.size = integer_at_least(f"{name}.size", size, 1)
        self.name = name
        self.equality = as_flag(f"{name}.equality", equality)
        if row_names is None:
            row_names = [name] if size == 1 else [f"{name}[{i}]" for i in range(size)]
        names = list(row_names) if isinstance(row_names, Iterable) and not isinstance(row_names, str) else None
        if names is None or not all(isinstance(r, str) for r in names):
            raise ConfigurationError(f"{name}.row_names", f"must be a list of {size} strings, got {row_names!r}")
        if len(names) != size:
            raise ConfigurationError(f"{name}.row_names", f"needs {size} labels, got {len(names)}")
        self.row_names = names  # a copy: the caller's list may change

    @abstractmethod
    def evaluate(self, ctx: Any) -> ConstraintRows:
        """Rows ``phi``, ``L_g phi`` and ``sigma`` at the context's state (``ctx``: as in
        :meth:`PositionConstraint.compute`)."""

    def _check_shapes(self, results: Iterable[tuple[str, Any, tuple[int, ...]]]) -> None:
        """Refuse a :meth:`compute` result of the wrong shape, on every tick, before any
        broadcasting could hide it: ``results`` holds ``(what, value or None, expected shape)``."""
        for what, value, shape in results:
            if value is not None and np.shape(value) != shape:
                raise ConfigurationError(
                    self.name, f"compute() returned a {what} of shape {np.shape(value)}, expected {shape}"
                )

    def __repr__(self) -> str:
        kind = "equality" if self.equality else "inequality"
        return f"{type(self).__name__}(name={self.name!r}, size={self.size}, {kind})"


class PositionConstraint(Constraint):
    """``sigma(q, t) <= 0`` (or ``= 0``), conditioned by eq. (24).

    Subclasses implement :meth:`compute`.

    Args:
        name, size, equality, row_names: See :class:`Constraint`.
        approach_time: ``K_1,i`` of eq. (24), scalar or shape (m,), [s]. The
            time constant of the approach to ``sigma = 0`` (Section 6.2).
    """

    def __init__(
        self,
        name: str,
        size: int,
        approach_time: ArrayLike,
        equality: bool = False,
        row_names: list[str] | None = None,
    ) -> None:
        super().__init__(name, size, equality, row_names)
        self.approach_time = _positive_vector(approach_time, self.size, f"{name}.approach_time")

    @abstractmethod
    def compute(self, ctx: Any) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64] | None]:
        """``(sigma (m,), grad sigma (m, n), explicit d(sigma)/dt (m,) or None)``.

        ``ctx`` is the system's context (a :class:`Context`; a subclass may annotate
        its own context class, which is why this signature says ``Any``)."""

    def evaluate(self, ctx: Context) -> ConstraintRows:
        sigma, grad, dsdt = self.compute(ctx)
        m, n = self.size, ctx.q.size
        self._check_shapes((("sigma", sigma, (m,)), ("gradient", grad, (m, n)), ("time derivative", dsdt, (m,))))
        rate = grad @ ctx.qdot
        if dsdt is not None:
            rate = rate + dsdt
        k = self.approach_time
        # Row by row, as the compiled engine: a row of a moving group whose own rate is
        # exactly 0 at this state does not move (the brake may keep it).
        moving = np.asarray(dsdt) != 0.0 if dsdt is not None and np.any(dsdt != 0.0) else False
        return ConstraintRows(phi=sigma + k * rate, lg=k[:, None] * grad, sigma=sigma, moving=moving)


class AbsoluteLimit(PositionConstraint):
    """``|g(q)| - limit <= 0``, conditioned as two smooth one-sided rows.

    ``|g|`` is not differentiable at ``g = 0``, and eq. (24) applied to it makes
    phi jump there by ``2 K |g_dot|`` in one sample (Section 6.3: "the constraint
    functions must be differentiable"): crossing ``g = 0`` faster than
    ``limit / K`` would then activate the row out of nowhere. The same feasible
    set is ``g - limit <= 0`` and ``-g - limit <= 0``, both smooth; they lie
    ``2 limit`` apart, so at most one can be active, and this single row
    carries the one with the larger phi::

        phi = |g + K g_dot| - limit,   L_g phi = K sign(g + K g_dot) grad(g)

    which is continuous. ``sigma`` stays ``|g| - limit`` (the constraint
    itself); :meth:`compute` returns it and its gradient where defined.

    Subclasses implement :meth:`value`.

    Args:
        name: Group name.
        limit: The bound on ``|g|`` (> 0).
        approach_time: ``K`` of eq. (24) [s].
    """

    def __init__(self, name: str, limit: float, approach_time: ArrayLike) -> None:
        super().__init__(name, 1, approach_time)
        if not (is_number(limit) and np.isfinite(limit) and limit > 0):
            raise ConfigurationError(f"{name}.limit", f"must be finite and > 0, got {limit!r}")
        self.limit = float(limit)

    @abstractmethod
    def value(self, ctx: Any) -> tuple[float, NDArray[np.float64]]:
        """``(g, grad g (n,))`` at the context's configuration (``ctx``: as in
        :meth:`PositionConstraint.compute`)."""

    def compute(self, ctx: Context):
        g, grad = self.value(ctx)
        sign = 1.0 if g >= 0 else -1.0
        return np.array([abs(g) - self.limit]), (sign * grad)[None, :], None

    def evaluate(self, ctx: Context) -> ConstraintRows:
        g, grad = self.value(ctx)
        k = self.approach_time[0]
        ahead = g + k * float(grad @ ctx.qdot)
        side = 1.0 if ahead >= 0 else -1.0
        return ConstraintRows(
            phi=np.array([side * ahead - self.limit]),
            lg=(side * k) * grad[None, :],
            sigma=np.array([abs(g) - self.limit]),
        )


class SpeedConstraint(Constraint):
    """A constraint ``phi(q, qdot, t) <= 0`` on the joint speed (relative degree one).

    Subclasses implement :meth:`compute` returning ``(phi, d(phi)/d(qdot))``.
    A row that the robot at rest would not meet, ``phi(q, 0) != 0`` for an
    equality or ``> 0`` for an inequality (``phi(q, 0)`` taken to first order,
    ``phi - L_g phi qdot``, exact for a constraint affine in ``qdot``), counts as
    moving (:attr:`ConstraintRows.moving`): after a safe stop the brake does not
    keep it, since a robot that keeps it cannot come to rest (Section 5.3.1),
    e.g. an equality that makes the tool follow a conveyor.
    """

    @abstractmethod
    def compute(self, ctx: Any) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(phi (m,), d(phi)/d(qdot) (m, n))`` (``ctx``: as in :meth:`PositionConstraint.compute`)."""

    def evaluate(self, ctx: Context) -> ConstraintRows:
        phi, lg = self.compute(ctx)
        self._check_shapes((("phi", phi, (self.size,)), ("d(phi)/d(qdot)", lg, (self.size, ctx.q.size))))
        phi, lg = np.asarray(phi, dtype=float), np.asarray(lg, dtype=float)
        with np.errstate(invalid="ignore", over="ignore"):
            carried = lg @ np.asarray(ctx.qdot, dtype=float)
            at_rest = phi - carried
            if self.equality:  # zero up to the round-off of the subtraction
                moving = np.abs(at_rest) > 1e-9 * (np.abs(phi) + np.abs(carried))
            else:
                moving = at_rest > 0.0
        return ConstraintRows(phi=phi, lg=lg, sigma=phi, moving=moving if np.any(moving) else False)


class FunctionConstraint(PositionConstraint):
    """A position constraint from plain functions, for robots without a scenario class.

    Args:
        name: Group name.
        sigma: ``sigma(q, t) -> (m,)``.
        gradient: ``gradient(q, t) -> (m, n)``.
        size: Number of rows m.
        approach_time: ``K`` of eq. (24), [s].
        equality: Equality rows if True.
        time_derivative: Optional ``d(sigma)/dt|_explicit (q, t) -> (m,)`` for
            moving constraints (Section 6.4).
        row_names: Optional label per row (see :class:`Constraint`).
    """

    def __init__(
        self,
        name: str,
        sigma: Callable[[NDArray[np.float64], float], ArrayLike],
        gradient: Callable[[NDArray[np.float64], float], ArrayLike],
        size: int,
        approach_time: ArrayLike,
        equality: bool = False,
        time_derivative: Callable[[NDArray[np.float64], float], ArrayLike] | None = None,
        row_names: list[str] | None = None,
    ) -> None:
        super().__init__(name, size, approach_time, equality, row_names)
        for label, fn in (("sigma", sigma), ("gradient", gradient), ("time_derivative", time_derivative)):
            if fn is not None and not callable(fn):
                raise ConfigurationError(f"{name}.{label}", f"must be a function of (q, t), got {type(fn).__name__}")
        self._sigma, self._gradient, self._dt = sigma, gradient, time_derivative

    def _shaped(self, label: str, value: ArrayLike, shape: tuple[int, ...]) -> NDArray[np.float64]:
        """A function's result as ``shape``; one row may also come flat (a one-row group)."""
        arr = np.asarray(value, dtype=float)
        if arr.shape != shape and not (self.size == 1 and arr.size == int(np.prod(shape)) and arr.ndim <= len(shape)):
            raise ConfigurationError(f"{self.name}.{label}", f"returned shape {arr.shape}, expected {shape}")
        return arr.reshape(shape)

    def compute(self, ctx: Context):
        q, t, m = ctx.q, ctx.t, self.size
        sigma = self._shaped("sigma", self._sigma(q, t), (m,))
        grad = self._shaped("gradient", self._gradient(q, t), (m, q.size))
        dsdt = None if self._dt is None else self._shaped("time_derivative", self._dt(q, t), (m,))
        return sigma, grad, dsdt


class JointPositionLimits(PositionConstraint):
    """``lower <= q <= upper`` on selected joints, as ``2k`` inequality rows: first
    ``q_j - upper_j <= 0`` (rows ``name.max[j]``), then ``lower_j - q_j <= 0`` (``name.min[j]``).

    Args:
        joints: Indices of the limited joints (k distinct integers >= 0; the
            supervisor checks them against the system's joint count at the start).
        lower, upper: Limits, one value or shape (k,), [rad].
        approach_time: ``K`` of eq. (24), one value or one per row (2k), [s];
            default 0.1 s, the paper's ``K_1,i`` (Section 7.3 iii).
        name: Group name.
    """

    lower: NDArray[np.float64]  # shape (k,) [rad]
    upper: NDArray[np.float64]

    def __init__(self, joints, lower, upper, approach_time: ArrayLike = 0.1, name: str = "joint_limits") -> None:
        raw = np.atleast_1d(np.asarray(joints))
        integral = raw.dtype.kind in "iu" or (
            raw.dtype.kind == "f" and np.all(np.isfinite(raw) & (raw == np.round(raw)))
        )
        if raw.ndim != 1 or raw.size == 0 or not integral or np.any(raw < 0) or np.unique(raw).size != raw.size:
            raise ConfigurationError(f"{name}.joints", f"must be distinct joint indices >= 0, got {joints!r}")
        self.joints = raw.astype(int)
        k = self.joints.size
        for side, value in (("lower", lower), ("upper", upper)):
            arr = real_array(value)
            if arr is None or arr.ndim > 1 or arr.size not in (1, k) or not np.all(np.isfinite(arr)):
                many = f" or {k} numbers (one per joint)" if k > 1 else ""
                raise ConfigurationError(
                    f"{name}.{side}",
                    f"must be one finite number{many}, got {shown(value)} (an infinite limit made phi = -inf, "
                    "which the supervisor stops on as non-finite; for a one-sided limit use a FunctionConstraint)",
                )
            setattr(self, side, np.broadcast_to(arr.ravel(), (k,)).copy())
        if np.any(~(self.lower < self.upper)):
            raise ConfigurationError(f"{name}.lower", "every lower limit must be below its upper limit")
        rows = [f"{name}.max[{j}]" for j in self.joints] + [f"{name}.min[{j}]" for j in self.joints]
        super().__init__(name, 2 * k, approach_time, False, rows)

    def compute(self, ctx: Context):
        if self.joints.max() >= ctx.q.size:
            raise ConfigurationError(
                f"{self.name}.joints", f"joint {self.joints.max()} does not exist in a system of {ctx.q.size} joints"
            )
        qj = ctx.q[self.joints]
        sigma = np.concatenate([qj - self.upper, self.lower - qj])
        grad = np.zeros((self.size, ctx.q.size))
        k = self.joints.size
        grad[np.arange(k), self.joints] = 1.0
        grad[k + np.arange(k), self.joints] = -1.0
        return sigma, grad, None


class JointSpeedLimits(SpeedConstraint):
    """``|qdot_j| <= limit_j`` as ``2n`` rows ``phi = +-qdot_j - limit_j`` (Section 2).

    Args:
        limits: Speed limit per joint, shape (n,), or one value for all
            ``n_joints`` joints, [rad/s].
        name: Group name.
        n_joints: Number of joints n, needed when ``limits`` is one value.
    """

    def __init__(self, limits: ArrayLike, name: str = "joint_speed", n_joints: int | None = None) -> None:
        arr = real_array(limits)
        if arr is None:
            raise ConfigurationError(f"{name}.limits", f"must be numbers, got {shown(limits)}")
        if n_joints is not None:
            integer_at_least(f"{name}.n_joints", n_joints, 1)
        if arr.ndim == 0:
            if n_joints is None:
                raise ConfigurationError(
                    f"{name}.limits", "one value needs n_joints (the number of joints), or give one limit per joint"
                )
            arr = np.full(int(n_joints), float(arr))
        elif n_joints is not None and arr.size != n_joints:
            raise ConfigurationError(f"{name}.limits", f"has {arr.size} values for n_joints = {n_joints}")
        if arr.ndim > 1:
            raise ConfigurationError(
                f"{name}.limits", f"must be one value or one per joint (n,), got shape {arr.shape}"
            )
        self.limits = arr.ravel()
        if not np.all(np.isfinite(self.limits)) or np.any(self.limits <= 0):
            raise ConfigurationError(f"{name}.limits", f"must be finite and > 0, got {limits!r}")
        n = self.limits.size
        rows = [f"{name}.max[{j}]" for j in range(n)] + [f"{name}.min[{j}]" for j in range(n)]
        super().__init__(name, 2 * n, False, rows)

    def compute(self, ctx: Context):
        n = self.limits.size
        if ctx.qdot.size != n:
            raise ConfigurationError(f"{self.name}.limits", f"has {n} limits for a system of {ctx.qdot.size} joints")
        phi = np.concatenate([ctx.qdot - self.limits, -ctx.qdot - self.limits])
        lg = np.vstack([np.eye(n), -np.eye(n)])
        return phi, lg
