"""Tasks of the priority levels below the mandatory one.

Each task contributes one acceleration equality ``A qddot_c = b`` (eq. 12):

* :class:`TrackingTask`: level 2, reference tracking of the coordination
  vector, either the kinematic controller of eq. (39) (default, as in the
  paper's simulations) or the switching law of eq. (35);
* :class:`JointDamping`: level 3, ``qddot_c = -K_3,red qdot`` (eq. 40);
* :class:`SlidingModeTask`: sliding-mode conditioned constraints at any level
  (the mandatory level 1 is one of these; Section 3 allows soft constraints at
  lower levels too).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from tpsm_envs._checks import is_number, nonnegative, positive, real_array, shown
from tpsm_envs.errors import ConfigurationError
from tpsm_envs.kinematics.rotations import wrap_angle
from tpsm_envs.supervisor.constraints import Constraint, ConstraintRows, Context

__all__ = [
    "JointDamping",
    "LevelRows",
    "Path",
    "ReferenceSample",
    "SlidingModeTask",
    "Task",
    "TrackingTask",
]


class Task(ABC):
    """One priority level ``A qddot_c = b`` below the mandatory level."""

    name: str = "task"

    @abstractmethod
    def equations(self, ctx: Any) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(A (m, n), b (m,))`` at the context's state (``ctx``: the system's
        :class:`~tpsm_envs.supervisor.constraints.Context`; a subclass may annotate its own
        context class, which is why this signature says ``Any``)."""


class JointDamping(Task):
    """Level 3 of the paper: stop unnecessary joint motion, eq. (40).

    Args:
        gain: ``K_3,red`` [1/s].
    """

    name = "joint_damping"

    def __init__(self, gain: float) -> None:
        self.gain = nonnegative("gain", gain)

    def equations(self, ctx: Context):
        n = ctx.q.size
        return np.eye(n), -self.gain * ctx.qdot


@dataclass(frozen=True)
class LevelRows:
    """The rows of a sliding-mode level evaluated at one tick.

    Attributes:
        phi: All rows' sliding functions, shape (m,).
        sigma: All rows' constraint functions, shape (m,).
        lg: ``L_g phi`` of all rows, shape (m, n).
        equality: Equality mask, shape (m,).
        moving: Mask of the rows of moving constraints
            (:attr:`ConstraintRows.moving`), shape (m,); None: none moves.
    """

    phi: NDArray[np.float64]
    sigma: NDArray[np.float64]
    lg: NDArray[np.float64]
    equality: NDArray[np.bool_]
    moving: NDArray[np.bool_] | None = None

    def equations(
        self, active: NDArray[np.bool_], sign: NDArray[np.float64], u_plus: float | NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``A = L_g phi`` and ``b = -u+ * sign`` of the active rows, eqs. (19), (27);
        ``u_plus`` is one amplitude or one per row, shape (m,)."""
        amplitude = np.broadcast_to(np.asarray(u_plus, dtype=float), sign.shape)
        return self.lg[active], -(amplitude * sign)[active]


class SlidingModeTask(Task):
    """Sliding-mode conditioning of a set of constraints, eqs. (18)-(19), (27)-(28).

    Active rows are the inequalities with ``phi > 0`` plus every equality; each
    active row asks ``L_g phi_i qddot_c = -u+`` (inequality) or
    ``-sign(phi_i) u+`` (equality, the two-sided sliding regime of Section 4.2).
    The mandatory level of :class:`~tpsm_envs.supervisor.Supervisor` refines the
    choice of active rows and signs with a one-step prediction; used as a lower
    level, this class applies the rule above as written.

    Args:
        constraints: The constraint groups of this level.
        u_plus: The switching amplitude ``u+`` (unit of phi per second).
        name: Level name.
    """

    def __init__(self, constraints: Iterable[Constraint], u_plus: float, name: str = "level1") -> None:
        iterable = isinstance(constraints, Iterable) and not isinstance(constraints, Constraint)
        constraints = list(constraints) if iterable else []  # a generator too
        if not constraints:
            raise ConfigurationError("constraints", "a sliding-mode level needs a list of at least one constraint")
        bad = [c for c in constraints if not isinstance(c, Constraint)]
        if bad:
            raise ConfigurationError("constraints", f"must be Constraint objects, got {type(bad[0]).__name__}")
        u_plus = positive("u_plus", u_plus)
        names = [c.name for c in constraints]
        if len(set(names)) != len(names):
            raise ConfigurationError("constraints", f"group names must be unique, got {names}")
        self.constraints = list(constraints)
        self.u_plus = float(u_plus)
        self.name = name
        self.equality = np.concatenate([np.full(c.size, c.equality) for c in self.constraints])
        self.row_names = [r for c in self.constraints for r in c.row_names]
        self.groups = {}
        start = 0
        for c in self.constraints:
            self.groups[c.name] = slice(start, start + c.size)
            start += c.size
        self.size = start

    def rows(self, ctx: Context) -> LevelRows:
        """Evaluate all rows at the context's state."""
        return self.stack([c.evaluate(ctx) for c in self.constraints])

    def stack(self, evals: Sequence[ConstraintRows]) -> LevelRows:
        """The level's rows from its constraints' evaluations, in order."""
        return LevelRows(
            phi=np.concatenate([e.phi for e in evals]),
            sigma=np.concatenate([e.sigma for e in evals]),
            lg=np.vstack([e.lg for e in evals]),
            equality=self.equality,
            moving=np.concatenate([np.broadcast_to(np.asarray(e.moving, dtype=bool), e.phi.shape) for e in evals])
            if any(np.any(e.moving) for e in evals)
            else None,
        )

    def equations(self, ctx: Context):
        r = self.rows(ctx)
        active = r.equality | (r.phi > 0.0)
        return r.equations(active, np.where(r.equality, np.sign(r.phi), 1.0), self.u_plus)


class Path(Protocol):
    """A reference path ``v_ref(s)`` for ``s`` in ``[0, s_end]``, ``s_end`` a finite number > 0.

    Entries that the tracking task marks ``angular`` may be returned wrapped (a jump
    of 2 pi between samples is taken the short way round, :meth:`TrackingTask.path_step`).
    """

    s_end: float

    def __call__(self, s: float) -> NDArray[np.float64]: ...


@dataclass(frozen=True)
class ReferenceSample:
    """The reference at one tick (the Appendix's discrete-time derivatives).

    Attributes:
        v_ref: ``v_ref(s)`` plus any set-point offset, shape (k,).
        vdot_ref: First difference of ``v_ref(s)``, shape (k,).
        vddot_ref: Second difference, shape (k,).
    """

    v_ref: NDArray[np.float64]
    vdot_ref: NDArray[np.float64]
    vddot_ref: NDArray[np.float64]


class TrackingTask:
    """Level 2: tracking of the coordination vector ``v(p(q))`` (Section 5.4).

    Args:
        coordination: ``ctx -> (v (k,), J_pq (k, n))``, eqs. (6)-(7).
        path: The reference path ``v_ref(s)``.
        weights: Diagonal of ``W_2``, shape (k,).
        kp: ``K_2,p`` [1/s^2]; kv: ``K_2,v`` [1/s] (eq. 37).
        angular: Mask of the entries of v that are angles; their error is
            wrapped into [-pi, pi), and so is the path's change over a sample
            where it jumps by more than pi, shape (k,).
        mode: ``"kinematic"`` for eq. (39) (the paper's simulations) or
            ``"switching"`` for the sliding-mode law of eq. (35).
        u_plus: ``u_2+`` of eq. (35), > 0 (used in the switching mode only).
        approach_time: ``K_2,1`` of eq. (30) [s], > 0 (used in the switching mode only).
    """

    name = "tracking"

    def __init__(
        self,
        coordination: Callable[[Any], tuple[NDArray[np.float64], NDArray[np.float64]]],
        path: Path,
        weights: ArrayLike,
        kp: float,
        kv: float,
        angular: ArrayLike | None = None,
        mode: str = "kinematic",
        u_plus: float = 10.0,
        approach_time: float = 0.1,
    ) -> None:
        if not callable(coordination):
            kind = type(coordination).__name__
            raise ConfigurationError("coordination", f"must be a function ctx -> (v, J_pq), got {kind}")
        if not callable(path) or not is_number(getattr(path, "s_end", None)):
            raise ConfigurationError("path", "must be callable, v_ref(s), with a number attribute s_end")
        if not (np.isfinite(path.s_end) and path.s_end > 0):
            raise ConfigurationError("path", f"s_end must be a finite number > 0, got {shown(path.s_end)}")
        self.coordination = coordination
        self.path = path
        arr = real_array(weights)
        if arr is None or arr.ndim > 1:
            raise ConfigurationError("weights", f"must be numbers, one per coordinate (k,), got {shown(weights)}")
        self.weights = arr.ravel()
        k = self.weights.size
        if not np.all(np.isfinite(self.weights)) or np.any(self.weights < 0):
            raise ConfigurationError("weights", f"must be finite and >= 0, got {shown(weights)}")
        for name, val in (("kp", kp), ("kv", kv)):
            nonnegative(name, val)
        if mode not in ("kinematic", "switching"):
            raise ConfigurationError("mode", f"must be 'kinematic' (eq. 39) or 'switching' (eq. 35), got {mode!r}")
        # Checked in either mode: the kinematic mode does not use them, but the fast
        # engine packs both, and a bad value is a mistake worth naming now.
        positive("u_plus", u_plus)
        positive("approach_time", approach_time)
        self.kp, self.kv = float(kp), float(kv)
        raw = np.zeros(k, dtype=bool) if angular is None else np.asarray(angular)
        if raw.ndim > 1 or raw.dtype.kind not in "biuf" or not np.all((raw == 0) | (raw == 1)):
            raise ConfigurationError(
                "angular", f"must be a mask of {k} booleans (True for an angle; not indices), got {shown(angular)}"
            )
        self.angular = raw.astype(bool).ravel()
        if self.angular.size != k:
            raise ConfigurationError("angular", f"needs {k} entries, got {self.angular.size}")
        self.mode = mode
        self.u_plus = float(u_plus)
        self.approach_time = float(approach_time)
        self.size = k

    def error(self, v_ref: NDArray[np.float64], v: NDArray[np.float64]) -> NDArray[np.float64]:
        """Tracking error ``e = v_ref - v`` (eq. 29), angles wrapped."""
        e = v_ref - v
        return np.where(self.angular, wrap_angle(e), e)

    def path_step(self, v_now: NDArray[np.float64], v_prev: NDArray[np.float64]) -> NDArray[np.float64]:
        """The path's change over one sample, ``v_ref(s_k) - v_ref(s_k-1)``, shape (k,).

        An angle entry that jumps by more than pi is taken the short way round, so a
        path that returns its angles wrapped (into [-pi, pi), say) gives the same
        derivatives as its continuous form; other entries are the plain difference.
        """
        d = v_now - v_prev
        jumped = self.angular & (np.abs(d) > np.pi)
        return np.where(jumped, wrap_angle(d), d) if jumped.any() else d

    def equations(
        self,
        ctx: Context,
        v: NDArray[np.float64],
        jac: NDArray[np.float64],
        jac_dot: NDArray[np.float64],
        ref: ReferenceSample,
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Level-2 rows.

        Returns:
            ``(A_2, b_2, e, e_dot)``: for eq. (39),
            ``A_2 = W_2 J_pq``, ``b_2 = W_2 (vddot_ref + K_2,v e_dot + K_2,p e - Jdot_pq qdot)``;
            for eq. (35) divided by ``-K_2,1``, ``A_2 = W_2 J_pq``,
            ``b_2 = W_2 sign(e + K_2,1 e_dot) u_2+ / K_2,1``: the same solution with an
            exact pseudoinverse, and with the damped one (eq. 14) the rows of eq. (39), so
            a level-2 damping acts alike in both modes (on eq. 35's own rows, ``K_2,1``
            times smaller, a damping of 0.3 kept a tenth of the switching command).
        """
        e = self.error(ref.v_ref, v)
        edot = ref.vdot_ref - jac @ ctx.qdot
        w = self.weights[:, None]
        if self.mode == "kinematic":
            vddot_c = ref.vddot_ref + self.kv * edot + self.kp * e
            return w * jac, self.weights * (vddot_c - jac_dot @ ctx.qdot), e, edot
        # eq. (35) divided by -K_2,1: the same solution with an exact pseudoinverse, and
        # the rows of eq. (39), so that a level-2 damping means the same in both modes
        phi2 = e + self.approach_time * edot
        return w * jac, self.weights * np.sign(phi2) * (self.u_plus / self.approach_time), e, edot
