"""The coordination supervisor: one tick of the paper's Appendix, generalised.

The reference implementation. Readable NumPy, one tick per call; it is the
specification any compiled fast path must reproduce (DESIGN, contracts).

One tick (Appendix, with the equations it implements):

1. evaluate the mandatory constraints ``phi_1``, ``L_g phi_1`` (eqs. 22-28);
2. speed auto-regulation ``u_AR``, ``f_AR``, ``sdot`` (eqs. 42-44), advance s;
3. the reference and its discrete-time derivatives, ``Jdot_pq`` by differences;
4. level 1: active rows ``A_1 = K_1 grad(sigma_1)``, ``b_1 = -u_1+`` (eqs. 27-28),
   two-sided (``-sign(phi) u_1+``) for equalities;
5. level 2: the kinematic controller (eq. 39) or the switching law (eq. 35);
6. lower levels (level 3: eq. 40);
7. the priority solve (eq. 13) with damped solutions (eq. 14);
8. the safe-stop check of Section 5.3.1: if the solution does not meet the
   level-1 rows, or a level-1 row is beyond the allowed excursion, the
   supervisor latches an abort, stops the path and brakes.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from tpsm_envs._checks import (
    amplitude_ceiling,
    as_flag,
    damping_levels,
    is_number,
    nonnegative,
    positive,
    real_array,
    shown,
)
from tpsm_envs.errors import ConfigurationError, InfeasibleStartError
from tpsm_envs.supervisor.autoregulation import repeated_violation, update_speed_factor
from tpsm_envs.supervisor.constraints import Context
from tpsm_envs.supervisor.linalg import DEFAULT_RTOL, priority_solve
from tpsm_envs.supervisor.tasks import ReferenceSample, SlidingModeTask, Task, TrackingTask

#: The largest float: the joint brake is held within it.
_FLOAT_MAX = np.finfo(float).max

__all__ = [
    "AbortReason",
    "Command",
    "Supervisor",
    "SupervisorConfig",
    "SupervisorState",
    "TickInfo",
]


class AbortReason:
    """Reasons of a safe stop (Section 5.3.1), as reported in ``TickInfo.reason``."""

    NONE = ""
    #: The priority solve could not meet the level-1 rows (L_g phi_1 rank-deficient).
    LEVEL1_INFEASIBLE = "level1_infeasible"
    #: A level-1 row went beyond the allowed excursion (u_1+ too small, eq. 20).
    EXCURSION = "excursion"
    #: A non-finite number appeared in the state or the constraints.
    NONFINITE = "nonfinite"

    ALL = (LEVEL1_INFEASIBLE, EXCURSION, NONFINITE)


#: The default excursion limit of the safe stop, in chattering bands ``T_s u_1+`` (eq. 41).
EXCURSION_BANDS = 10.0


def require_command(command: object) -> None:
    """Raise ConfigurationError('command') unless ``command`` is a :class:`Command`."""
    if not isinstance(command, Command):
        raise ConfigurationError("command", f"must be a Command(speed, offset), got {type(command).__name__}")


@dataclass(frozen=True)
class SupervisorConfig:
    """Settings of the supervisor that are not part of a constraint or task.

    Attributes:
        sample_time: ``T_s``, the supervisor's sampling period [s].
        damping: ``lambda`` of eq. (14): one value for every level's solution
            (the paper), or one per level (level 1, level 2, lower levels) [-].
        projector_rtol: Relative rank tolerance of the exact pseudoinverse in
            the null-space projectors of eq. (13) [-].
        autoregulation: Enable eq. (42); off, ``f_AR`` just follows the
            commanded speed (:class:`Command`) at the rate of eq. (43).
        sdot_max: ``sdot_max`` of eq. (44) [1/s].
        tau_ar: ``tau_AR`` of eq. (43) [s].
        count_equalities: Whether eq. (42) also counts equality rows, as
            violated when ``|phi|`` leaves the band on two samples in a row (see
            :func:`~tpsm_envs.supervisor.autoregulation.repeated_violation`).
        band_tolerance: Relative slack on the chattering band ``T_s u_1+``
            (eq. 41) wherever the band is tested.
        switching: How level 1 picks its active rows and equality signs.
            ``"current"``: the literal rule, on ``phi(k)`` (eqs. 18, 19, 27).
            ``"predictive"``: on the one-step linear extrapolation of phi
            (Section 6.1), ``phi(k+1) ~ phi(k) + [phi(k) - phi(k-1) - T_s L_g phi
            qddot_c(k-1)] + T_s L_g phi qddot_c``: an inequality joins the active
            set as soon as the tentative command would carry it past zero, and
            an equality switches on the sign the drift alone would give it.
            When the rows so added cannot all be met (dependent rows with
            conflicting targets, as a joint-speed row and a position row of the
            same joints), they are added again one at a time, the largest
            predicted phi(k+1) first, before level 1 counts as infeasible.
            See docs/reproduction.md for why and for the two side by side.
        max_amplitude: Ceiling of the level-1 switching amplitude, in multiples
            of ``u_1+`` (>= 1). An active row asks ``L_g phi qddot_c = -sign
            u``, with ``u = u_1+`` (eq. 27) unless its drift over the last sample
            (the measured ``phi(k) - phi(k-1) - T_s L_g phi qddot_c(k-1)``, the
            ``L_f phi`` of eq. 20 plus any disturbance) pushes it the other way
            faster than ``u_1+`` takes back: then ``u = sign drift / T_s``, which
            holds phi where it is, up to ``max_amplitude u_1+``. Eq. (20) is then
            violated and the literal law would let the row leave the band (an
            ``excursion`` safe stop); 1 is the law as written. See
            docs/reproduction.md.
        level1_tolerance: The safe stop triggers when an active level-1 row is
            met worse than this fraction of ``u_1+`` (``|A_1 x - b_1| > tol u_1+``).
        max_excursion: The safe stop triggers when a level-1 ``phi`` exceeds
            this value (inequalities) or its magnitude does (equalities), in
            the unit of phi. ``None`` (default): ten chattering bands,
            ``10 T_s u_1+`` (eq. 41); ``math.inf`` disables this check.
        brake_gain: Joint-speed decay rate of the brake manoeuvre after a
            safe stop [1/s]; faster than ``1 / K_1`` keeps the inequalities
            inside while braking (see ``Supervisor._brake``).
        stop_speed: Joint speed below which a braking system counts as
            stopped [rad/s]. It must exceed the joint-speed chatter that the
            sliding regime itself causes, about ``T_s u_1+ / |L_g phi_1|``
            (0.01-0.02 rad/s in the paper's scenarios).
    """

    sample_time: float
    damping: float | tuple[float, ...] = 0.01
    projector_rtol: float = DEFAULT_RTOL
    autoregulation: bool = True
    sdot_max: float = 1.0
    tau_ar: float = 0.05
    count_equalities: bool = True
    band_tolerance: float = 0.05
    switching: str = "predictive"
    max_amplitude: float = 5.0
    level1_tolerance: float = 0.5
    max_excursion: float | None = None
    brake_gain: float = 50.0
    stop_speed: float = 0.05

    def __post_init__(self) -> None:
        positive("sample_time", self.sample_time)
        damping_levels(self.damping)
        for flag in ("autoregulation", "count_equalities"):
            object.__setattr__(self, flag, as_flag(flag, getattr(self, flag)))
        nonnegative("projector_rtol", self.projector_rtol)
        nonnegative("band_tolerance", self.band_tolerance)
        positive("sdot_max", self.sdot_max)
        positive("tau_ar", self.tau_ar)
        tol = positive("level1_tolerance", self.level1_tolerance)
        if tol >= 1.0:
            raise ConfigurationError("level1_tolerance", f"must be in (0, 1), got {tol}")
        if self.switching not in ("current", "predictive"):
            raise ConfigurationError("switching", f"must be 'current' or 'predictive', got {self.switching!r}")
        object.__setattr__(self, "max_amplitude", amplitude_ceiling(self.max_amplitude))
        limit = self.max_excursion
        if limit is not None and not (is_number(limit) and limit > 0 and not np.isnan(limit)):
            raise ConfigurationError(
                "max_excursion", f"must be a number > 0 (math.inf: no excursion stop), got {self.max_excursion!r}"
            )
        positive("brake_gain", self.brake_gain)
        positive("stop_speed", self.stop_speed)


@dataclass
class SupervisorState:
    """Everything the supervisor remembers between ticks.

    Attributes:
        t: Time of the next tick [s].
        s: Path parameter.
        f_ar: Speed factor of eq. (43), in [0, 1].
        phi_prev: Level-1 phi at the previous tick, shape (m1,).
        v_ref_prev: ``v_ref(s)`` at the previous tick, shape (k,).
        vdot_ref_prev: Its discrete derivative at the previous tick, shape (k,).
        jac_prev: ``J_pq`` at the previous tick, shape (k, n).
        qddot_prev: The command sent at the previous tick, shape (n,).
        lgx_prev: ``L_g phi_1 qddot_c`` of every level-1 row at the previous
            tick, shape (m1,): the part of ``phi(k) - phi(k-1)`` due to the
            command, which the predictive switching removes to estimate the drift.
        aborted: A safe stop has been latched.
        reason: Why (one of :class:`AbortReason`).
        ticks: Ticks run so far.
        stop_rows: The level-1 rows behind the latched stop, shape (m1,) bool
            (:attr:`TickInfo.stop_rows` of the tick that latched it); None while no stop
            is latched.
    """

    t: float
    s: float
    f_ar: float
    phi_prev: NDArray[np.float64]
    v_ref_prev: NDArray[np.float64]
    vdot_ref_prev: NDArray[np.float64]
    jac_prev: NDArray[np.float64]
    qddot_prev: NDArray[np.float64]
    lgx_prev: NDArray[np.float64]
    aborted: bool = False
    reason: str = AbortReason.NONE
    ticks: int = 0
    stop_rows: NDArray[np.bool_] | None = None

    def copy(self) -> SupervisorState:
        """A deep copy."""
        return copy.deepcopy(self)


@dataclass(frozen=True)
class Command:
    """What a higher layer (an RL agent, a user) may set at a tick.

    Attributes:
        speed: Commanded fraction of ``sdot_max`` in [0, 1]: the ceiling of
            ``f_AR`` (``sdot = f_AR sdot_max``, eq. 44). ``f_AR`` approaches it at
            the integrator's rate ``1 / tau_AR`` (eq. 43), and the
            auto-regulation may hold it lower, never higher: the path can be
            slowed, never sped up.
        offset: Offset added to ``v_ref(s)`` in the position error of eq. (39),
            shape (k,) or None. It moves the set point of the level-2
            controller; the feed-forward terms still come from the path.
    """

    speed: float = 1.0
    offset: NDArray[np.float64] | None = None

    def __post_init__(self) -> None:
        if not is_number(self.speed):  # not a bool, not a numeric string
            raise ConfigurationError("speed", f"must be a number in [0, 1], got {shown(self.speed)}")
        speed = float(self.speed)
        if not (0.0 <= speed <= 1.0):  # also rejects NaN
            raise ConfigurationError("speed", f"must be in [0, 1] (a fraction of sdot_max), got {shown(self.speed)}")
        object.__setattr__(self, "speed", speed)
        if self.offset is not None:
            off = real_array(self.offset)
            if off is None or off.ndim != 1 or not np.all(np.isfinite(off)):
                raise ConfigurationError("offset", f"must be a finite vector of numbers, got {shown(self.offset)}")
            object.__setattr__(self, "offset", off)


@dataclass(frozen=True)
class TickInfo:
    """What happened in one tick.

    Attributes:
        qddot: The commanded joint acceleration ``qddot_c``, shape (n,), [rad/s^2].
        phi, sigma: Level-1 rows at this tick, shape (m1,).
        active: Level-1 active set, shape (m1,).
        e, edot: Tracking error and its rate, shape (k,).
        s, sdot, f_ar: Path state after this tick's update.
        u_ar: Eq. (42)'s decision at this tick: -1 where it asks the path to slow
            down, else +1. Reported with ``autoregulation`` off too, where it is
            a diagnosis (u1+ too small for the speed) that ``f_ar`` does not follow.
        aborted, reason: Safe-stop state after this tick.
        level1_residual: ``max |A_1 x - b_1|`` over the active rows of the solve
            whose command this tick sends. On the tick a safe stop latches that
            is the brake's solve (Section 5.3.1), and ``active`` its rows; the
            cause is in ``stop_rows`` and ``stop_residual``.
        amplitude: The largest level-1 switching amplitude asked of an active
            row, in multiples of ``u_1+``: 1 where eq. (27) as written is
            enough, more where ``SupervisorConfig.max_amplitude`` raised it
            (1 on a tick whose command holds no level-1 row: a non-finite
            tick or the pure joint-space brake).
        stop_rows: On the tick a safe stop latches, the level-1 rows that caused
            it, shape (m1,) bool (names: ``supervisor.level1.row_names``): for
            ``level1_infeasible`` the active set of the solve that missed level 1;
            for ``excursion`` the rows beyond the excursion limit; for
            ``nonfinite`` the rows whose phi or L_g phi is not finite (none when
            the state or a lower level was). None on every other tick.
        stop_residual: On that tick, ``max |A_1 x - b_1|`` of the tick's own
            solve, before the brake replaced it (``level1_infeasible``: above
            ``level1_tolerance * u_1+``; inf for ``nonfinite``); NaN on every
            other tick.
    """

    qddot: NDArray[np.float64]
    phi: NDArray[np.float64]
    sigma: NDArray[np.float64]
    active: NDArray[np.bool_]
    e: NDArray[np.float64]
    edot: NDArray[np.float64]
    s: float
    sdot: float
    f_ar: float
    u_ar: float
    aborted: bool
    reason: str
    level1_residual: float
    amplitude: float = 1.0
    stop_rows: NDArray[np.bool_] | None = None
    stop_residual: float = float("nan")


@dataclass
class Supervisor:
    """The coordination supervisor of the paper (Fig. 2), robot-agnostic.

    Args:
        context: ``(q, qdot, t) -> ctx``: builds the per-tick context (the
            scenario's cached kinematics) that constraints and tasks read.
        level1: The mandatory constraints with their sliding-mode amplitude.
        tracking: The level-2 reference tracking task.
        lower: Tasks of levels 3, 4, ... (each its own level), e.g.
            ``[JointDamping(K3)]``.
        config: The :class:`SupervisorConfig`.
    """

    context: Callable[[NDArray[np.float64], NDArray[np.float64], float], Context]
    level1: SlidingModeTask
    tracking: TrackingTask
    lower: Sequence[Task] = field(default_factory=list)
    config: SupervisorConfig = field(default_factory=lambda: SupervisorConfig(sample_time=1e-3))

    def __post_init__(self) -> None:
        for name, value, kind in (
            ("level1", self.level1, SlidingModeTask),
            ("tracking", self.tracking, TrackingTask),
            ("config", self.config, SupervisorConfig),
        ):
            if not isinstance(value, kind):
                raise ConfigurationError(name, f"must be a {kind.__name__}, got {type(value).__name__}")
        if not callable(self.context):
            kind = type(self.context).__name__
            raise ConfigurationError("context", f"must be callable (q, qdot, t) -> ctx, got {kind}")
        if isinstance(self.lower, Task) or not isinstance(self.lower, Sequence):
            raise ConfigurationError(
                "lower", f"must be a list of tasks (one per level below 2), got {type(self.lower).__name__}"
            )
        self.lower = list(self.lower)
        for task in self.lower:
            if not (isinstance(task, Task) or callable(getattr(task, "equations", None))):
                kind = type(task).__name__
                raise ConfigurationError("lower", f"must be tasks with equations(ctx) (e.g. JointDamping), got {kind}")
        lams = np.atleast_1d(np.asarray(self.config.damping, dtype=float))
        n_levels = 2 + len(self.lower)
        if lams.size > n_levels:
            raise ConfigurationError(
                "damping", f"got {lams.size} values for {n_levels} priority levels: give one, or at most one per level"
            )
        #: lambda per level (a shorter list repeats its last value).
        self.damping = np.array([lams[min(i, lams.size - 1)] for i in range(n_levels)])
        eq = self.level1.equality
        self._counted_ineq = ~eq
        self._counted_eq = eq if self.config.count_equalities else None
        self._built = True

    def __setattr__(self, name: str, value: Any) -> None:
        """A field set after construction (``sup.config = replace(sup.config, ...)``) is
        validated, and what is derived from the fields is derived again; a bad value is
        refused and the supervisor keeps the old one. Engines copy what they need from
        the supervisor when they are built: set fields before building one."""
        state = self.__dict__
        if not state.get("_built") or state.get("_validating") or name not in self.__dataclass_fields__:
            object.__setattr__(self, name, value)  # construction, or a __post_init__ setting fields
            return
        old = state[name]
        object.__setattr__(self, name, value)
        state["_validating"] = True
        try:
            self.__post_init__()
        except Exception:
            object.__setattr__(self, name, old)
            self.__post_init__()
            raise
        finally:
            state["_validating"] = False

    @property
    def band(self) -> float:
        """Chattering band of level 1, ``T_s u_1+`` (eq. 41)."""
        return self.config.sample_time * self.level1.u_plus

    @property
    def band_limit(self) -> float:
        """The band with its tolerance, ``(1 + band_tolerance) T_s u_1+``."""
        return (1.0 + self.config.band_tolerance) * self.band

    @property
    def excursion_limit(self) -> float:
        """The level-1 excursion that latches the safe stop (``inf``: never), unit of phi."""
        limit = self.config.max_excursion
        return EXCURSION_BANDS * self.band if limit is None else float(limit)

    # ------------------------------------------------------------------ start
    def initial_state(
        self,
        q: ArrayLike,
        qdot: ArrayLike | None = None,
        s: float = 0.0,
        t: float = 0.0,
        f_ar: float = 0.0,
        check: bool = True,
        sigma_tolerance: float = 1e-3,
        parameter: str = "q0",
        speed_parameter: str = "qdot0",
    ) -> SupervisorState:
        """The supervisor state before the first tick.

        The Appendix's memories start as: ``phi_prev = phi(q0, qdot0)``,
        ``v_ref,prev = v_ref(s0)``, ``vdot_ref,prev = 0``, ``J_pq,prev = J_pq(q0)``,
        and the previous command is zero.

        Args:
            q: Start configuration, shape (n,), [rad].
            qdot: Start joint speed (default zero), shape (n,), [rad/s].
            s: Start path parameter, in ``[0, s_end]``.
            t: Start time [s].
            f_ar: Start speed factor of eq. (43), in [0, 1]. The default 0
                starts the path at rest, like the robots; eq. (43) brings it to
                the commanded speed in ``tau_AR`` (1 jumps to full speed at the
                first tick, which makes ``vddot_ref`` spike for one sample).
            check: Refuse a start outside level 1 (Section 3.1: "it is assumed
                that the starting state of the MRS belongs to Phi_1"), and one
                where a constraint, the path, the coordination or a lower task
                gives a non-finite number. False starts anywhere (the first tick
                then decides, e.g. a ``nonfinite`` safe stop).
            sigma_tolerance: Allowed ``|sigma|`` of equality rows at the start.
            parameter: Name of the start configuration's parameter, for errors.
            speed_parameter: Name of the start speed's parameter, for errors:
                the one an infeasible start names when the configuration
                alone, at rest, would be inside level 1.

        Raises:
            ConfigurationError: A start value is out of range or not finite, or a
                constraint, the tracking task or a lower task returns arrays of
                the wrong shape for this system, or (with ``check``) non-finite
                numbers at the start (the error names which).
            InfeasibleStartError: The start violates a level-1 constraint.
        """
        for name, value, low, high in (
            ("f_ar", f_ar, 0.0, 1.0),
            ("s", s, 0.0, float(self.tracking.path.s_end)),
            ("t", t, -np.inf, np.inf),
        ):
            if not is_number(value):
                raise ConfigurationError(name, f"must be a number, got {shown(value)}")
            if not (np.isfinite(value) and low <= value <= high):
                where = "finite" if name == "t" else f"in [{low:g}, {high:g}]"
                raise ConfigurationError(name, f"must be {where}, got {shown(value)}")
        q_arr = real_array(q)
        qdot_arr = None if qdot is None else real_array(qdot)
        if q_arr is None:
            raise ConfigurationError(parameter, f"must be numbers, got {shown(q)}")
        if qdot is not None and qdot_arr is None:
            raise ConfigurationError(speed_parameter, f"must be numbers, got {shown(qdot)}")
        q0, qdot0 = q_arr, np.zeros_like(q_arr) if qdot_arr is None else qdot_arr
        if q0.ndim != 1:
            raise ConfigurationError(parameter, f"must be a vector, got shape {q0.shape}")
        if qdot0.shape != q0.shape:
            raise ConfigurationError(
                speed_parameter, f"must have the shape of {parameter}, {q0.shape}, got {qdot0.shape}"
            )
        for name, start in ((parameter, q0), (speed_parameter, qdot0)):
            if not np.all(np.isfinite(start)):
                raise ConfigurationError(name, f"start state must be finite, got {start.tolist()}")
        try:
            ctx = self.context(q0, qdot0, t)
        except Exception as exc:  # e.g. a start of the wrong size for the robots' kinematics
            raise ConfigurationError(
                "context", f"failed on the start state ({parameter} of shape {q0.shape}): {type(exc).__name__}: {exc}"
            ) from exc
        for name, start in (("q", q0), ("qdot", qdot0)):
            got = getattr(ctx, name, None)
            if not isinstance(got, np.ndarray) or got.shape != start.shape:
                raise ConfigurationError(
                    "context",
                    f"must return an object whose .{name} is an array of shape {start.shape} (the start's {name}), "
                    f"got {type(ctx).__name__} with .{name} = {shown(got)}",
                )
        evals, v_ref, jac = self._check_shapes(ctx, float(s), finite=check)
        rows = self.level1.stack(evals)
        if check:
            eq = self.level1.equality

            def outside(r) -> NDArray[np.bool_]:
                return np.where(eq, np.abs(r.sigma) > sigma_tolerance, (r.sigma > 0.0) | (r.phi > 0.0))

            bad = outside(rows)
            if np.any(bad):
                names = [
                    f"{self.level1.row_names[i]} (sigma={rows.sigma[i]:.4g}, phi={rows.phi[i]:.4g})"
                    for i in np.flatnonzero(bad)
                ]
                message = "start state is outside level 1: " + ", ".join(names)
                # Would the configuration at rest be inside? Then the speed is at fault.
                rest = np.zeros_like(q0)
                if np.any(qdot0 != rest) and not np.any(outside(self.level1.rows(self.context(q0, rest, t)))):
                    message += f" ({parameter} at rest would be inside: the speed takes it out)"
                    raise InfeasibleStartError(speed_parameter, message)
                raise InfeasibleStartError(parameter, message)
        return SupervisorState(
            t=float(t),
            s=float(s),
            f_ar=float(f_ar),
            phi_prev=rows.phi.copy(),
            v_ref_prev=v_ref.copy(),
            vdot_ref_prev=np.zeros_like(v_ref, dtype=float),
            jac_prev=np.array(jac, dtype=float),
            qddot_prev=np.zeros_like(q0),
            lgx_prev=np.zeros_like(rows.phi),
        )

    def _check_shapes(self, ctx: Context, s: float, finite: bool = True):
        """Evaluate every constraint and task once; a wrong shape is named, not a NumPy error.

        ``finite``: refuse non-finite results too (with ``check``: such a start would
        only latch a ``nonfinite`` stop at the first tick).

        Returns:
            The level-1 constraints' evaluations, ``v_ref(s)`` (k,) and ``J_pq`` (k, n),
            for :meth:`initial_state` to use instead of evaluating them again.
        """
        n = ctx.q.size

        def fail(what: str, problem: str) -> None:
            raise ConfigurationError(what, f"{problem} (system of n = {n} joints)")

        def run(what: str, fn):
            try:
                return fn()
            except ConfigurationError:
                raise
            except Exception as exc:
                raise ConfigurationError(what, f"failed on the start state: {type(exc).__name__}: {exc}") from exc

        evals = []
        for c in self.level1.constraints:
            what = f"constraint {c.name!r}"
            r = run(what, lambda c=c: c.evaluate(ctx))
            evals.append(r)
            for field_name, shape in (("phi", (c.size,)), ("sigma", (c.size,)), ("lg", (c.size, n))):
                got = np.shape(getattr(r, field_name))
                if got != shape:
                    fail(what, f"returned {field_name} of shape {got}, expected {shape} for its {c.size} rows")
            for field_name in ("sigma", "phi", "lg") if finite else ():
                value = np.asarray(getattr(r, field_name), dtype=float)
                if not np.all(np.isfinite(value)):
                    bad = np.flatnonzero(~np.isfinite(value).reshape(c.size, -1).all(axis=1))
                    names = ", ".join(c.row_names[i] for i in bad)
                    fail(what, f"returned a non-finite {field_name} at the start state (rows {names})")
        k = self.tracking.size
        v_ref = np.asarray(run("path", lambda: self.tracking.path(s)), dtype=float)
        v, jac = run("coordination", lambda: self.tracking.coordination(ctx))
        if v_ref.ndim == 1 and v_ref.shape == np.shape(v) and v_ref.size != k:
            fail("weights", f"has {k} entries, but v_ref(s) and the coordination's v have {v_ref.size}")
        if v_ref.shape != (k,):
            fail("path", f"v_ref(s) has shape {v_ref.shape}, expected ({k},) (one entry per weight of W2)")
        if np.shape(v) != (k,) or np.shape(jac) != (k, n):
            fail(
                "coordination",
                f"returned v of shape {np.shape(v)} and J_pq of shape {np.shape(jac)}, "
                f"expected ({k},) and ({k}, {n}) (k = {k} weights of W2)",
            )
        for what, value in (("path", v_ref), ("coordination", v), ("coordination", jac)) if finite else ():
            if not np.all(np.isfinite(np.asarray(value, dtype=float))):
                fail(what, "returned a non-finite value at the start state")
        for i, task in enumerate(self.lower):
            what = self._task_label(i)
            a, b = run(what, lambda task=task: task.equations(ctx))
            self._check_task_shapes(i, a, b, n)
            if finite and not all(np.all(np.isfinite(np.asarray(x, dtype=float))) for x in (a, b)):
                fail(what, "returned a non-finite A or b at the start state")
        return evals, v_ref, jac

    def _task_label(self, i: int) -> str:
        """``level L task 'name'`` of ``self.lower[i]``, for errors."""
        task = self.lower[i]
        return f"level {3 + i} task {getattr(task, 'name', type(task).__name__)!r}"

    def _check_task_shapes(self, i: int, a: Any, b: Any, n: int) -> None:
        """Refuse ``(A, b)`` of ``self.lower[i]`` unless shaped (m, n) and (m,)."""
        if np.ndim(a) != 2 or np.shape(a)[1] != n or np.shape(b) != (np.shape(a)[0],):
            shapes = f"A of shape {np.shape(a)} and b of shape {np.shape(b)}"
            raise ConfigurationError(
                self._task_label(i), f"returned {shapes}, expected (m, {n}) and (m,) (system of n = {n} joints)"
            )

    def _lower_equations(self, ctx: Context) -> list[tuple[Any, Any]]:
        """``(A_i, b_i)`` of the levels below 2, each checked for its shape on every tick."""
        out = []
        for i, task in enumerate(self.lower):
            a, b = task.equations(ctx)
            self._check_task_shapes(i, a, b, ctx.q.size)
            out.append((a, b))
        return out

    # ------------------------------------------------------------------- tick
    def tick(
        self,
        state: SupervisorState,
        q: NDArray[np.float64],
        qdot: NDArray[np.float64],
        command: Command = Command(),
    ) -> TickInfo:
        """Run one tick: read ``(q, qdot)``, update ``state`` in place, return the command.

        Args:
            state: The supervisor memory (updated in place).
            q, qdot: Measured joint position [rad] and speed [rad/s], shape (n,).
            command: Path speed and set-point offset from a higher layer.

        Returns:
            The :class:`TickInfo` with ``qddot`` to send to the joint controllers.
        """
        # Refuse bad input before anything in ``state`` changes.
        require_command(command)
        q = np.asarray(q, dtype=float)
        qdot = np.asarray(qdot, dtype=float)
        n = state.qddot_prev.size
        for name, value in (("q", q), ("qdot", qdot)):
            if value.shape != (n,):
                raise ConfigurationError(name, f"must have shape ({n},), got {value.shape}")
        if command.offset is not None and command.offset.shape != state.v_ref_prev.shape:
            raise ConfigurationError("offset", f"must have shape {state.v_ref_prev.shape}, got {command.offset.shape}")
        # What _tick changes before its last user callback (a path, a task): put back if one
        # of them raises, so that a failed tick leaves the state as it was.
        saved = (state.s, state.f_ar, state.aborted, state.reason)
        try:
            if np.all(np.isfinite(q)) and np.all(np.isfinite(qdot)):
                return self._tick(state, q, qdot, command, finite_state=True)
            # A non-finite state is the safe stop (reason "nonfinite"): the 0 * inf met on the way
            # there (a gradient or Jacobian times an infinite speed) is expected, not a warning.
            with np.errstate(invalid="ignore", over="ignore"):
                return self._tick(state, q, qdot, command, finite_state=False)
        except BaseException:
            state.s, state.f_ar, state.aborted, state.reason = saved
            raise

    def _tick(self, state: SupervisorState, q, qdot, command: Command, finite_state: bool) -> TickInfo:
        """The tick of checked inputs (:meth:`tick`); ``finite_state``: q and qdot are finite."""
        cfg = self.config
        ts = cfg.sample_time
        ctx = self.context(q, qdot, state.t)
        rows = self.level1.rows(ctx)
        # q too: also a joint that no level-1 row reads
        finite = bool(finite_state and np.all(np.isfinite(rows.phi)) and np.all(np.isfinite(rows.lg)))

        # Eqs. (42)-(44): speed auto-regulation, then the path parameter.
        violated = repeated_violation(rows.phi, state.phi_prev, self._counted_ineq, self._counted_eq, self.band_limit)
        u_ar = -1.0 if violated else 1.0
        state.f_ar = update_speed_factor(state.f_ar, violated and cfg.autoregulation, command.speed, ts, cfg.tau_ar)
        if state.aborted or not finite:
            state.f_ar = 0.0
        sdot = state.f_ar * cfg.sdot_max
        path = self.tracking.path
        state.s = min(state.s + ts * sdot, path.s_end)

        # Reference and its discrete-time derivatives (Appendix).
        v_path = np.array(path(state.s), dtype=float)  # copies: kept as the next tick's "previous"
        vdot_ref = self.tracking.path_step(v_path, state.v_ref_prev) / ts
        vddot_ref = (vdot_ref - state.vdot_ref_prev) / ts
        v_set = v_path if command.offset is None else v_path + command.offset
        ref = ReferenceSample(v_set, vdot_ref, vddot_ref)
        v, jac = self.tracking.coordination(ctx)
        jac = np.array(jac, dtype=float)  # (a path or coordination that reuses a buffer zeroed eq. 39's terms)
        jac_dot = (jac - state.jac_prev) / ts
        a2, b2, e, edot = self.tracking.equations(ctx, v, jac, jac_dot, ref)

        lower = [(a2, b2), *self._lower_equations(ctx)] if finite and not state.aborted else []
        # A non-finite matrix of a level below 1 (a Jacobian, a user's task) is a non-finite
        # number too: the safe stop, not an SVD that fails (a review). (A non-finite b only
        # makes a non-finite command, which the check below turns into the same stop.)
        finite = finite and all(bool(np.all(np.isfinite(a))) for a, _ in lower)
        if not finite:
            qddot = self._joint_brake(qdot)
            active = rows.equality | (np.nan_to_num(rows.phi) > 0.0)
            residual, peak = np.inf, 1.0
        else:
            drift = rows.phi - state.phi_prev - ts * state.lgx_prev
            if state.aborted:
                qddot, active, residual, peak = self._brake(ctx, rows, drift)
            else:
                qddot, active, residual, peak = self._solve(rows, drift, lower)

        # Section 5.3.1: safe stop when level 1 is not met.
        stop_rows, stop_residual = None, float("nan")
        if not state.aborted:
            reason = self._abort_reason(finite, residual, rows)
            if reason:
                stop_rows, stop_residual = self._stop_cause(reason, rows, active), residual
                state.aborted, state.reason, state.stop_rows = True, reason, stop_rows.copy()
                state.f_ar = 0.0
                if finite:
                    qddot, active, residual, peak = self._brake(ctx, rows, drift)
        # A non-finite memory (e.g. a restored state with NaN in v_ref_prev or
        # lgx_prev) makes a non-finite command even from a finite (q, qdot):
        # it never reaches the joints.
        if not np.all(np.isfinite(qddot)):
            if not state.aborted:
                state.aborted, state.reason = True, AbortReason.NONFINITE
                stop_rows, stop_residual = self._stop_cause(AbortReason.NONFINITE, rows, active), np.inf
                state.stop_rows = stop_rows.copy()
            state.f_ar = 0.0
            qddot = self._joint_brake(qdot)
            residual, peak = np.inf, 1.0

        state.phi_prev = rows.phi
        state.v_ref_prev = v_path
        state.vdot_ref_prev = vdot_ref
        state.jac_prev = jac
        state.qddot_prev = qddot
        state.lgx_prev = rows.lg @ qddot if finite else np.zeros_like(rows.phi)
        state.t += ts
        state.ticks += 1
        return TickInfo(
            qddot=qddot,
            phi=rows.phi,
            sigma=rows.sigma,
            active=active,
            e=e,
            edot=edot,
            s=state.s,
            sdot=sdot,
            f_ar=state.f_ar,
            u_ar=u_ar,
            aborted=state.aborted,
            reason=state.reason,
            level1_residual=residual,
            amplitude=peak,
            stop_rows=stop_rows,
            stop_residual=stop_residual,
        )

    def _stop_cause(self, reason: str, rows, active: NDArray[np.bool_]) -> NDArray[np.bool_]:
        """The level-1 rows behind a safe stop of ``reason`` (:attr:`TickInfo.stop_rows`);
        ``active``: the rows of the solve that missed level 1."""
        if reason == AbortReason.LEVEL1_INFEASIBLE:
            return np.array(active, dtype=bool)
        if reason == AbortReason.EXCURSION:
            return self._beyond_excursion(rows)
        return ~np.isfinite(rows.phi) | ~np.all(np.isfinite(rows.lg), axis=1)

    def _beyond_excursion(self, rows) -> NDArray[np.bool_]:
        """Rows past the excursion limit (``|phi|`` for an equality, ``phi`` for an inequality)."""
        return np.asarray(np.where(rows.equality, np.abs(rows.phi), rows.phi) > self.excursion_limit)

    def _abort_reason(self, finite: bool, residual: float, rows) -> str:
        cfg = self.config
        if not finite:
            return AbortReason.NONFINITE
        if residual > cfg.level1_tolerance * self.level1.u_plus:
            return AbortReason.LEVEL1_INFEASIBLE
        if np.any(self._beyond_excursion(rows)):
            return AbortReason.EXCURSION
        return AbortReason.NONE

    def _joint_brake(self, qdot: NDArray[np.float64]) -> NDArray[np.float64]:
        """``qddot = -k qdot`` on the finite joint speeds, zero on the others (always finite:
        a product beyond the largest float is held at it)."""
        with np.errstate(over="ignore"):
            qddot = -self.config.brake_gain * np.nan_to_num(qdot, nan=0.0, posinf=0.0, neginf=0.0)
        return np.clip(qddot, -_FLOAT_MAX, _FLOAT_MAX)

    def _brake(self, ctx: Context, rows, drift) -> tuple[NDArray[np.float64], NDArray[np.bool_], float, float]:
        """The brake manoeuvre of Section 5.3.1: ``qddot = -k qdot`` below what level 1 still allows.

        Keeps as much of level 1 as can still be met: all of its rows that do
        not move; else the equalities among them; else none (a pure joint-space
        brake). A moving row (:attr:`ConstraintRows.moving`: a nonzero explicit time
        derivative, Section 6.4, or a speed row that rest does not meet), equality
        or inequality, is not kept: a robot that follows it cannot come to rest
        ("the robots must be stopped", Section 5.3.1), and following it could
        carry the robot through the inequalities the brake gives up. Kept, a
        moving obstacle's rows made the brake chase the obstacle: a sphere
        rising into the bar at 30 m/s drove the joints from 19 to 91 rad/s after
        the stop, and the bar's rows, then given up, to 3.4. A moving obstacle
        may therefore reach the stopped robot. Each of these
        solves is :meth:`_solve`, with its second, one-row-at-a-time pass: rows
        that a disturbance pushes across together while the joints brake, and
        that cannot all be met, are kept one at a time before the inequalities
        are given up. Dropping the
        inequalities is safe while braking: with ``phi = sigma + K sigma_dot <= 0``
        at the stop, a brake of rate k > 1/K ends, to first order, at
        ``sigma <= sigma(0) (1 - 1/(k K))``, still inside (Section 5.3.1: "we have
        some time to carry out a brake manoeuvre before reaching the position
        limits").

        Returns:
            ``(qddot_c, active rows, max |A_1 x - b_1| of the level-1 rows kept,
            their largest switching amplitude / u_1+)`` (1 for the pure brake).
        """
        brake = [(np.eye(ctx.q.size), -self.config.brake_gain * ctx.qdot)]
        tol = self.config.level1_tolerance * self.level1.u_plus
        static = ~rows.moving if rows.moving is not None else np.ones_like(rows.equality)
        for keep in (static, rows.equality & static):
            qddot, active, residual, peak = self._solve(rows, drift, brake, keep)
            if residual <= tol:
                return qddot, active, residual, peak
        return -self.config.brake_gain * ctx.qdot, rows.equality | (rows.phi > 0.0), residual, 1.0

    def _amplitude(self, drift: NDArray[np.float64], sign: NDArray[np.float64]) -> NDArray[np.float64]:
        """The switching amplitude of each level-1 row (``SupervisorConfig.max_amplitude``).

        ``u_1+`` (eq. 27), or, where the row's drift per sample pushes against
        its command faster than that (eq. 20 fails), that rate, up to
        ``max_amplitude u_1+``. A NaN drift keeps ``u_1+``.
        """
        u_plus = self.level1.u_plus
        need = sign * drift / self.config.sample_time
        with np.errstate(invalid="ignore"):
            return np.where(need > u_plus, np.minimum(need, self.config.max_amplitude * u_plus), u_plus)

    def _solve(self, rows, drift, lower, keep=None) -> tuple[NDArray[np.float64], NDArray[np.bool_], float, float]:
        """Level 1 by sliding-mode conditioning, then the lower levels (eq. 13).

        Args:
            rows: The evaluated level-1 rows.
            drift: Their drift over the last sample (predictive switching).
            lower: ``(A_i, b_i)`` of the levels below 1.
            keep: Rows allowed into the active set (default: all).

        Returns:
            ``(qddot_c, active rows, max |A_1 x - b_1|, the largest switching
            amplitude of an active row / u_1+)`` (:attr:`TickInfo.amplitude`).
        """
        cfg = self.config
        eq = rows.equality
        u_plus = self.level1.u_plus
        allowed = np.ones_like(eq) if keep is None else keep
        active = allowed & (eq | (rows.phi > 0.0))
        if cfg.switching == "predictive":
            psi = rows.phi + drift  # phi(k+1) predicted with no command along the row
            sign = np.where(eq, np.sign(psi), 1.0)
        else:
            sign = np.where(eq, np.sign(rows.phi), 1.0)
        amplitude = self._amplitude(drift, sign)
        lams = self.damping[: 1 + len(lower)]  # the brake's one lower level takes level 2's damping
        base = active
        # With predictive switching, a first pass adds every entering row at once. If that
        # set cannot be met (its rows dependent, with conflicting targets), a second pass adds
        # them one at a time, the largest predicted phi(k+1) first, before level 1 counts as
        # infeasible: an inequality the others already carry back needs no row of its own.
        # (If the first pass never added two rows at once, the second would repeat it.)
        several = False
        for one_at_a_time in (False, True):
            active = base
            while True:
                a1, b1 = rows.equations(active, sign, amplitude)
                sol = priority_solve([(a1, b1), *list(lower)], lams, cfg.projector_rtol)
                if cfg.switching != "predictive":
                    break
                pred = np.where(allowed & ~active, psi + cfg.sample_time * (rows.lg @ sol.x), -np.inf)
                entering = pred > 0.0  # a NaN prediction (a non-finite memory) never enters
                if not np.any(entering):
                    break
                several |= int(np.count_nonzero(entering)) > 1
                if one_at_a_time:
                    entering = np.arange(pred.size) == np.argmax(np.where(entering, pred, -np.inf))
                active = active | entering
            residual = float(np.max(np.abs(sol.residuals[0]))) if b1.size else 0.0
            if cfg.switching != "predictive" or residual <= cfg.level1_tolerance * u_plus or not several:
                break
        peak = max(1.0, float(np.max(amplitude[active])) / u_plus) if np.any(active) else 1.0
        return sol.x, active, residual, peak
