"""What every scenario provides, and shared parameter validation."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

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
from tpsm_envs.errors import ConfigurationError
from tpsm_envs.scenarios.disturbance import SinusoidalDisturbance
from tpsm_envs.supervisor import (
    JointDamping,
    JointSpeedLimits,
    SlidingModeTask,
    Supervisor,
    SupervisorConfig,
    TrackingTask,
)
from tpsm_envs.supervisor.core import EXCURSION_BANDS

if TYPE_CHECKING:
    from typing_extensions import Self  # typing.Self is Python 3.11+

    from tpsm_envs.scenarios.planar_bar import PlanarBarParams
    from tpsm_envs.scenarios.puma_bar import PumaBarParams

__all__ = ["Scenario", "SupervisorParams", "check_finite", "check_nonnegative", "check_positive", "check_vector"]


#: The shared checks under the names this module has always exported.
check_positive = positive
check_nonnegative = nonnegative


def check_finite(name: str, value: Any) -> float:
    """``value`` as a float, or :class:`ConfigurationError` unless a finite number (not a bool or a string)."""
    if not (is_number(value) and np.isfinite(value)):
        raise ConfigurationError(name, f"must be a finite number, got {shown(value)}")
    return float(value)


def check_vector(
    name: str, value: Any, size: int, positive: bool = False, nonnegative: bool = False
) -> tuple[float, ...]:
    """``value`` as a tuple of ``size`` finite floats (optionally > 0 or >= 0)."""
    arr = real_array(value)
    if arr is None:  # not bools, strings, complex or objects
        raise ConfigurationError(name, f"must be {size} numbers, got {shown(value)}")
    if arr.ndim > 1:  # a (1, n) or (n, 1) array is not silently read as its n entries
        raise ConfigurationError(name, f"must be {size} numbers in one dimension, got shape {arr.shape}")
    arr = arr.ravel()
    if arr.size != size:
        raise ConfigurationError(name, f"must have {size} entries, got {arr.size}")
    if not np.all(np.isfinite(arr)):
        raise ConfigurationError(name, f"must be finite, got {shown(value)}")
    if positive and np.any(arr <= 0):
        raise ConfigurationError(name, f"entries must be > 0, got {shown(value)}")
    if nonnegative and np.any(arr < 0):
        raise ConfigurationError(name, f"entries must be >= 0, got {shown(value)}")
    return tuple(float(x) for x in arr)


@dataclass(frozen=True)
class SupervisorParams:
    """Supervisor parameters shared by both of the paper's scenarios (Section 7.3).

    The base of :class:`~tpsm_envs.scenarios.PlanarBarParams` and
    :class:`~tpsm_envs.scenarios.PumaBarParams`, which add each scenario's own fields
    (among them ``W2``, ``q0``, ``qdot0`` and ``disturbance``); it is not a scenario by
    itself.

    Attributes:
        Ts: Sampling period of the supervisor [s] (7.3 vii: 0.5 ms; 8.3 iv: 0.2 ms).
        u1_plus: Switching amplitude of level 1, ``u_1+`` (7.3 iii: 10).
        K1: Constraint approaching parameter ``K_1,i`` of eq. (24) [s] (7.3 iii: 0.1).
        K2p: Position gain of eq. (39) [1/s^2] (7.3 iv: 400).
        K2v: Velocity gain of eq. (39) [1/s] (7.3 iv: 40).
        K3: Joint-speed reduction gain of eq. (40) [1/s] (7.3 v: 50).
        sdot_max: Maximum path speed, eq. (44) [1/s] (7.3 vi: 1).
        tau_ar: Integration time constant of eq. (43) [s] (7.3 vi: 0.05).
        damping: Damping factor lambda of eq. (14), one value for all levels
            or one per level (level 1, level 2, level 3; a shorter tuple repeats
            its last value). The paper uses 0.01 for every level (7.3 vii); the
            default (0.001, 0.1) (PUMA; the 3R task: (0.001, 0.3)) keeps the
            mandatory level sharp and damps the soft levels so the
            damped-least-squares gain stays below 1 / (2 lambda) = 5 (3R:
            1.7) near singularities (Section 4.1.1; docs/reproduction.md,
            "Deviations").
        switching: Level-1 switching rule: ``"predictive"`` (default) or
            ``"current"`` (the literal eqs. 18-19); see
            :class:`~tpsm_envs.supervisor.SupervisorConfig` and docs/reproduction.md.
        max_amplitude: Ceiling of a level-1 row's switching amplitude where its
            drift outruns ``u1_plus`` (eq. 20), in multiples of ``u1_plus``; 1
            is eq. (27) as written (``SupervisorConfig.max_amplitude``).
        projector_rtol: Rank tolerance of the exact pseudoinverse of the
            null-space projectors (NOTES, Detail 1).
        autoregulation: Enable the speed auto-regulation of Section 5.7.
        f_ar0: Speed factor f_AR at t = 0. The robots start at rest, so the
            path starts at rest too and speeds up through eq. (43); 1 starts
            the path at full speed (a velocity step of the reference).
        count_equalities: Count equality rows in eq. (42), as violated when
            ``|phi|`` leaves the band on two samples in a row (the literal
            ``phi > 0`` test stalls the path: NOTES, Detail 2).
        level2_mode: ``"kinematic"`` (eq. 39, the paper's runs) or ``"switching"`` (eq. 35).
        u2_plus: ``u_2+`` of eq. (35), switching mode only.
        K21: ``K_2,1`` of eq. (30) [s], switching mode only.
        level1_tolerance: Safe-stop threshold on unmet level-1 rows, fraction of ``u_1+``.
        band_tolerance: Relative slack on the chattering band when excursions
            beyond it are counted: a row is "beyond the band" when its phi
            exceeds ``(1 + band_tolerance) * Ts * u1_plus`` (the one-step
            prediction leaves a second-order error of about 1 % of the band).
        max_excursion: Safe-stop threshold on a level-1 phi (unit of phi), or None
            for ``10 * Ts * u1_plus`` (ten chattering bands, eq. 41).
        brake_gain: Decay rate of the brake manoeuvre after a safe stop [1/s].
        qdot_max: Joint-speed limit of level 1 [rad/s], one value for every
            joint or one per joint, or None for none (the paper's runs). Adds the
            rows ``+-qdot_j - qdot_max,j <= 0`` (Section 2; constraints that
            depend on the joint speed directly, eqs. 22-23) as the last
            level-1 group, ``joint_speed``. They bound the
            ``K qdot^T H qdot`` part of the other rows' drift, which must stay
            below ``u1_plus`` for the sliding regime to hold (eq. 20); the
            environments set it (docs/reliability.md).
    """

    Ts: float
    u1_plus: float = 10.0
    K1: float = 0.1
    K2p: float = 400.0
    K2v: float = 40.0
    K3: float = 50.0
    sdot_max: float = 1.0
    tau_ar: float = 0.05
    damping: float | tuple[float, ...] = (1e-3, 0.1)
    projector_rtol: float = 1e-8
    autoregulation: bool = True
    f_ar0: float = 0.0
    count_equalities: bool = True
    switching: str = "predictive"
    max_amplitude: float = 5.0
    level2_mode: str = "kinematic"
    u2_plus: float = 10.0
    K21: float = 0.1
    level1_tolerance: float = 0.5
    band_tolerance: float = 0.05
    max_excursion: float | None = None
    brake_gain: float = 50.0
    qdot_max: float | tuple[float, ...] | None = None

    def _validate_supervisor(self) -> None:
        """Check the shared fields and store the numbers as floats (junk raises ConfigurationError)."""
        for name in ("Ts", "u1_plus", "K1", "sdot_max", "tau_ar", "brake_gain", "u2_plus", "K21"):
            self._set(name, check_positive(name, getattr(self, name)))
        for name in ("K2p", "K2v", "K3", "projector_rtol", "band_tolerance"):
            self._set(name, check_nonnegative(name, getattr(self, name)))
        lams = damping_levels(self.damping)
        if len(lams) > 3:
            raise ConfigurationError("damping", f"needs 1 value or one per level (up to 3), got {shown(self.damping)}")
        self._set("damping", float(lams[0]) if np.ndim(self.damping) == 0 else tuple(float(x) for x in lams))
        if self.switching not in ("current", "predictive"):
            raise ConfigurationError("switching", f"must be 'current' or 'predictive', got {self.switching!r}")
        self._set("max_amplitude", amplitude_ceiling(self.max_amplitude))
        if self.level2_mode not in ("kinematic", "switching"):
            raise ConfigurationError("level2_mode", f"must be 'kinematic' or 'switching', got {self.level2_mode!r}")
        for flag in ("autoregulation", "count_equalities"):
            self._set(flag, as_flag(flag, getattr(self, flag)))
        f_ar0 = check_nonnegative("f_ar0", self.f_ar0)
        if f_ar0 > 1:
            raise ConfigurationError("f_ar0", f"must be in [0, 1], got {self.f_ar0!r}")
        self._set("f_ar0", f_ar0)
        tol = check_positive("level1_tolerance", self.level1_tolerance)
        if tol >= 1:
            raise ConfigurationError("level1_tolerance", f"must be in (0, 1), got {self.level1_tolerance!r}")
        self._set("level1_tolerance", tol)
        band = self.Ts * self.u1_plus
        limit = EXCURSION_BANDS * band  # the default excursion limit (the band itself may underflow first)
        if not (band > 0 and np.isfinite(limit)):
            raise ConfigurationError(
                "Ts * u1_plus", f"the chattering band of eq. 41 over- or underflows: {self.Ts!r} * {self.u1_plus!r}"
            )
        if self.max_excursion is not None:
            self._set("max_excursion", check_positive("max_excursion", self.max_excursion))

    def _check_speed_limit(self, n: int) -> None:
        """``qdot_max`` is None, one number > 0, or ``n`` numbers > 0 (stored as a float or a tuple)."""
        v = self.qdot_max
        if v is None:
            return
        if isinstance(v, (bool, np.bool_)):
            raise ConfigurationError("qdot_max", f"must be None, a number or {n} numbers [rad/s], got {v!r}")
        if np.ndim(v) == 0:
            self._set("qdot_max", check_positive("qdot_max", v))
        else:
            self._set("qdot_max", check_vector("qdot_max", v, n, positive=True))

    def speed_limits(self, n: int) -> NDArray[np.float64] | None:
        """``qdot_max`` per joint, shape (n,), [rad/s], or None."""
        if self.qdot_max is None:
            return None
        return np.broadcast_to(np.asarray(self.qdot_max, dtype=float), (n,)).copy()

    @staticmethod
    def _check_disturbance(d: object, n: int) -> None:
        """``disturbance`` ``d`` is None or a :class:`SinusoidalDisturbance` of ``n`` joints."""
        if d is None:
            return
        if not isinstance(d, SinusoidalDisturbance):
            raise ConfigurationError("disturbance", f"must be a SinusoidalDisturbance or None, got {d!r}")
        if len(d.amplitude) != n:
            raise ConfigurationError("disturbance", f"needs {n} joint entries, got {len(d.amplitude)}")

    def _set(self, name: str, value: Any) -> None:
        """Store a validated field of the frozen dataclass."""
        object.__setattr__(self, name, value)

    @property
    def band(self) -> float:
        """Chattering band of level 1, ``Ts * u1_plus`` (eq. 41)."""
        return self.Ts * self.u1_plus

    @classmethod
    def literal(cls, **changes: Any):
        """The Appendix as written: lambda = 0.01 on every level, the literal
        switching rule on phi(k), the path starting at full speed (f_AR = 1),
        eq. (42) on the level-1 inequalities only (``count_equalities=False``) and
        the switching amplitude u1+ alone (``max_amplitude=1``, eq. 27).

        This is the variant docs/reproduction.md shows beside the default. Its
        eq. (42) is the reading of NOTES' prototype: the Appendix's test quantifies
        over every level-1 row, and an equality that chatters is positive on
        consecutive samples often enough to stop the path at once
        (docs/reproduction.md, deviation 4); that reading is not offered.
        """
        base: dict[str, Any] = {
            "damping": 0.01,
            "switching": "current",
            "f_ar0": 1.0,
            "count_equalities": False,
            "max_amplitude": 1.0,
        }
        base.update(changes)
        return cls(**base)

    @property
    def band_limit(self) -> float:
        """Largest |phi| counted as inside the band: ``(1 + band_tolerance) Ts u1_plus``."""
        return (1.0 + self.band_tolerance) * self.band

    @property
    def excursion_limit(self) -> float:
        """The level-1 excursion beyond which the supervisor stops safely."""
        return EXCURSION_BANDS * self.band if self.max_excursion is None else float(self.max_excursion)

    def supervisor_config(self) -> SupervisorConfig:
        """The :class:`~tpsm_envs.supervisor.SupervisorConfig` these parameters describe."""
        return SupervisorConfig(
            sample_time=self.Ts,
            damping=self.damping,
            projector_rtol=self.projector_rtol,
            autoregulation=self.autoregulation,
            sdot_max=self.sdot_max,
            tau_ar=self.tau_ar,
            count_equalities=self.count_equalities,
            band_tolerance=self.band_tolerance,
            switching=self.switching,
            max_amplitude=self.max_amplitude,
            level1_tolerance=self.level1_tolerance,
            max_excursion=self.excursion_limit,
            brake_gain=self.brake_gain,
        )

    def replace(self, **changes: Any) -> Self:
        """A copy with some fields changed (validated again)."""
        names = {f.name for f in dataclasses.fields(self)}
        unknown = sorted(set(changes) - names)
        if unknown:
            raise ConfigurationError(unknown[0], f"unknown parameter of {type(self).__name__}; known: {sorted(names)}")
        return dataclasses.replace(self, **changes)


def _slice_within(j: slice, n: int) -> bool:
    """``j`` selects at least one of n joints and names none beyond them."""
    start, stop = 0 if j.start is None else j.start, n if j.stop is None else j.stop
    ints = all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) for v in (start, stop))
    return ints and j.step in (None, 1) and 0 <= start < stop <= n


@dataclass
class Scenario:
    """A built scenario: its parameters, its supervisor and its start state.

    A hand-built system (your own robots, constraints and tasks) is a
    ``Scenario`` too, with ``params=None``: it then runs with the supervisor's
    own settings (:attr:`band_limit`, :attr:`f_ar0`).

    Attributes:
        name: ``"planar"``, ``"puma"``, or any name for a hand-built system.
        params: The validated parameter dataclass, or None.
        supervisor: The reference (NumPy) supervisor.
        q0, qdot0: Start state, shape (n,).
        joints: ``joints[i]`` is the slice of robot i's joints in q (one per robot).
        group_names: The names of the supervisor's level-1 constraint groups, in
            order (for reports and plots). Default ``()``: taken from the
            supervisor; given, it must be those names (``dataclasses.replace``
            with another supervisor: pass ``group_names=()``).
        disturbance: ``d_c(t, q, qdot) -> (n,)`` of eq. (5), or None.
        geometry: Callable giving the drawable geometry at a configuration.
        start_parameter: Name(s) of the start-configuration parameter(s), for errors.
    """

    name: str
    params: Any
    supervisor: Supervisor
    q0: NDArray[np.float64]
    qdot0: NDArray[np.float64]
    joints: tuple[slice, ...]
    group_names: tuple[str, ...] = ()
    disturbance: Callable[[float, NDArray[np.float64], NDArray[np.float64]], NDArray[np.float64]] | None = None
    geometry: Callable[..., Any] | None = None
    start_parameter: str = "q0"

    def __post_init__(self) -> None:
        if not isinstance(self.supervisor, Supervisor):
            raise ConfigurationError("supervisor", f"must be a Supervisor, got {type(self.supervisor).__name__}")
        try:
            q0 = np.array(self.q0, dtype=float)
            qdot0 = None if self.qdot0 is None else np.array(self.qdot0, dtype=float)
        except (TypeError, ValueError):
            raise ConfigurationError(self.start_parameter, "the start state must be numbers") from None
        if q0.ndim > 1:  # not flattened: a (n, 1) column is as likely a mistake as a choice
            raise ConfigurationError(self.start_parameter, f"must be a vector of joint values, got shape {q0.shape}")
        self.q0 = np.atleast_1d(q0)
        self.qdot0 = np.zeros_like(self.q0) if qdot0 is None else qdot0
        groups = tuple(c.name for c in self.supervisor.level1.constraints)
        given = tuple(self.group_names) if isinstance(self.group_names, Sequence) else None
        if given is None or isinstance(self.group_names, str) or (given and given != groups):
            raise ConfigurationError(
                "group_names",
                f"must be the supervisor's level-1 groups {groups} (or (), to take them), got {self.group_names!r}",
            )
        self.group_names = groups
        if self.qdot0.shape != self.q0.shape:
            raise ConfigurationError("qdot0", f"must have the shape of q0, {self.q0.shape}, got {self.qdot0.shape}")
        if isinstance(self.joints, slice) or not isinstance(self.joints, Sequence):
            raise ConfigurationError("joints", f"must be a sequence of slices (one per robot), got {self.joints!r}")
        self.joints = tuple(self.joints)
        n = self.q0.size
        if not self.joints or not all(isinstance(j, slice) and _slice_within(j, n) for j in self.joints):
            raise ConfigurationError(
                "joints", f"must be one non-empty slice of q's {n} joints per robot, got {self.joints!r}"
            )
        if self.disturbance is not None and not callable(self.disturbance):
            kind = type(self.disturbance).__name__
            raise ConfigurationError("disturbance", f"must be None or a function d_c(t, q, qdot), got {kind}")

    @property
    def n(self) -> int:
        """Number of joints of the whole system."""
        return int(self.q0.size)

    @property
    def s_end(self) -> float:
        """End of the path parameter."""
        return float(self.supervisor.tracking.path.s_end)

    @property
    def sample_time(self) -> float:
        """Supervisor period Ts [s]."""
        return float(self.supervisor.config.sample_time)

    @property
    def band(self) -> float:
        """Chattering band ``Ts u_1+`` of eq. (41)."""
        return self.supervisor.band

    @property
    def band_limit(self) -> float:
        """Largest |phi| counted as inside the band (the parameters', else the supervisor's)."""
        limit = getattr(self.params, "band_limit", None)
        return float(self.supervisor.band_limit if limit is None else limit)

    @property
    def f_ar0(self) -> float:
        """Speed factor f_AR at t = 0 (the parameters', else 0: the path starts at rest)."""
        return float(getattr(self.params, "f_ar0", 0.0))


class ContextBuilder:
    """``(q, qdot, t) -> context_type(robots, q, qdot, t)``: a scenario's context function.

    A class rather than a closure so that a built scenario pickles (a process pool,
    ``pickle``), and its engines and supervisor with it.

    Args:
        context_type: The context class, e.g.
            :class:`~tpsm_envs.scenarios.planar_bar.PlanarContext`.
        robots: Its first argument: the kinematic chains.
    """

    __slots__ = ("context_type", "robots")

    def __init__(self, context_type: type, robots: tuple[Any, ...]) -> None:
        self.context_type = context_type
        self.robots = robots

    def __call__(self, q: NDArray[np.float64], qdot: NDArray[np.float64], t: float) -> Any:
        return self.context_type(self.robots, q, qdot, t)

    def __repr__(self) -> str:
        return f"ContextBuilder({self.context_type.__name__}, {len(self.robots)} robots)"


def assemble(
    name: str,
    params: PlanarBarParams | PumaBarParams,
    context: Callable[..., Any],
    constraints: list,
    coordination: Callable[..., Any],
    path: Any,
    angular: tuple[bool, ...],
    q0: NDArray[np.float64],
    joints: tuple[slice, ...],
    geometry: Callable[..., Any],
    start_parameter: str = "q0",
) -> Scenario:
    """A :class:`Scenario` with the paper's three levels (Fig. 2) from its parts.

    Level 1: the constraint groups by sliding mode with ``u1_plus``; level 2:
    tracking of ``coordination`` along ``path`` (eq. 39, or eq. 35); level 3:
    eq. (40). Every gain comes from ``params``.

    Args:
        name: Scenario name.
        params: The validated parameters.
        context: ``(q, qdot, t) -> ctx`` caching the kinematics of one tick.
        constraints: The level-1 constraint groups (the joint-speed limits of
            ``params.qdot_max``, if any, are appended).
        coordination: ``ctx -> (v, J_pq)``.
        path: ``v_ref(s)`` with ``s_end``.
        angular: Which entries of v are angles.
        q0: Start configuration, shape (n,).
        joints: Slice of each robot's joints.
        geometry: Drawable geometry of a configuration.
        start_parameter: Name of the start parameter(s), for errors.
    """
    p = params
    limits = p.speed_limits(len(q0))
    if limits is not None:
        constraints = [*constraints, JointSpeedLimits(limits)]
    level1 = SlidingModeTask(constraints, p.u1_plus)
    tracking = TrackingTask(
        coordination,
        path,
        p.W2,
        p.K2p,
        p.K2v,
        angular=angular,
        mode=p.level2_mode,
        u_plus=p.u2_plus,
        approach_time=p.K21,
    )
    sup = Supervisor(context, level1, tracking, [JointDamping(p.K3)], p.supervisor_config())
    return Scenario(
        name=name,
        params=p,
        supervisor=sup,
        q0=np.array(q0, dtype=float),
        qdot0=np.array(p.qdot0, dtype=float),
        joints=joints,
        group_names=tuple(c.name for c in level1.constraints),
        disturbance=p.disturbance,
        geometry=geometry,
        start_parameter=start_parameter,
    )
