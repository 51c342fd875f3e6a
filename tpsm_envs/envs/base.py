"""What the bar-carrying environments share: the coordination supervisor as a safety shield.

An environment step holds one :class:`~tpsm_envs.supervisor.Command` (path speed
and level-2 set-point offset) for a whole number of supervisor ticks and lets the
:class:`~tpsm_envs.engine.Engine` run them: level 1 (the mandatory constraints)
is enforced at every tick whatever the agent does, the agent never commands the
joints. The concrete environments (:mod:`.planar_bar_carry_v0`,
:mod:`.puma_bar_carry_v0`) document the spaces, reward and cost in their class
docstrings; this module holds the mechanism once.
"""

from __future__ import annotations

import contextlib
import math
import operator
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, ClassVar, Protocol, cast

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from tpsm_envs import scenarios
from tpsm_envs._checks import integer_at_least, shown
from tpsm_envs.backends import BACKENDS, make_engine
from tpsm_envs.engine import Engine
from tpsm_envs.errors import ActionError, ConfigurationError, InfeasibleStartError
from tpsm_envs.scenarios.base import Scenario, check_nonnegative, check_positive, check_vector
from tpsm_envs.scenarios.disturbance import SinusoidalDisturbance
from tpsm_envs.supervisor import Command, PositionConstraint

if TYPE_CHECKING:
    from tpsm_envs.render import SceneRenderer  # imported by the first render(): Matplotlib is slow to import
    from tpsm_envs.scenarios import PlanarBarParams, PumaBarParams

__all__ = ["ACTION_MODES", "BarCarryEnv", "start_configuration", "validate_action"]

#: The action modes of every bar-carrying environment.
ACTION_MODES = ("speed", "reference", "speed+reference")

#: Largest ``max_offset_position`` and position entry of ``initial_error`` [m]: both
#: workspaces span about 3 m, and a set point 1e20 m away loses the tracking error to
#: round-off (a set-point error minus its offset).
POSITION_LIMIT = 10.0

#: Largest |e(0) - initial_error| accepted for a start configuration [m] / [rad].
START_TOLERANCE = 1e-9
_START_ITERATIONS = 100
_START_MAX_STEP = 0.2  # largest joint change per Gauss-Newton step [rad]
_TWO_PI = 2.0 * np.pi


#: Keys of ``info["reward_terms"]`` and ``info["cost_terms"]``.
REWARD_TERMS = ("progress", "tracking", "intervention", "time")
COST_TERMS = ("intervention", "violation")

#: The StepSummary fields step() reads, in the order it unpacks them.
_SUMMARY_FIELDS = (
    "ticks",
    "t",
    "s",
    "ds",
    "f_ar",
    "f_ar_min",
    "regulated",
    "intervention",
    "max_excess",
    "max_sigma_ineq",
    "max_abs_sigma_eq",
    "aborted",
    "finished",
    "peak_amplitude",
    "reason",
)
_SUMMARY_READ = operator.attrgetter(*_SUMMARY_FIELDS)
#: Most distinct summary masks whose row names step() keeps.
_MASK_CACHE_SIZE = 4096

#: Longest agent period, in supervisor ticks (``control_dt / Ts``).
MAX_TICKS_PER_STEP = 10_000_000


def start_configuration(scenario: Scenario, initial_error: NDArray[np.float64]) -> NDArray[np.float64]:
    """A start configuration at rest whose tracking error is ``initial_error``.

    Gauss-Newton from the scenario's start ``q0`` with minimum-norm steps on the
    stacked equations ``v(q) = v_ref(0) - initial_error`` (eq. 29) and
    ``sigma_eq(q) = 0`` (the level-1 equalities: the rigid bar), so the result
    is the nearby configuration (in the joint-space sense of the minimum-norm
    steps) with exactly that error and an exact rigid bar. It is then checked
    against every level-1 row (Section 3.1).

    Args:
        scenario: The scenario (its start, kinematics and level 1).
        initial_error: ``e(0) = v_ref(0) - v(q(0))``, shape (k,), [m] / [rad].

    Returns:
        ``q(0)``, shape (n,), [rad].

    Raises:
        ConfigurationError: An angle entry outside [-pi, pi], a position entry
            beyond :data:`POSITION_LIMIT`, no such
            configuration near the start, or it lies outside level 1.
    """
    sup = scenario.supervisor
    tracking = sup.tracking
    e0 = np.asarray(initial_error, dtype=float)
    name = "initial_error"
    for i in np.flatnonzero(tracking.angular & (np.abs(e0) > math.pi)):  # an angle error is wrapped to [-pi, pi]
        raise ConfigurationError(f"{name}[{i}]", f"is an angle error and must lie in [-pi, pi], got {float(e0[i])!r}")
    for i in np.flatnonzero(~tracking.angular & (np.abs(e0) > POSITION_LIMIT)):
        raise ConfigurationError(
            f"{name}[{i}]", f"is a position error and must lie within {POSITION_LIMIT} m, got {float(e0[i])!r}"
        )
    target = np.asarray(tracking.path(0.0), dtype=float) - e0
    # The scenarios' equalities are position constraints (the rigid-body rows).
    equalities = [cast(PositionConstraint, c) for c in sup.level1.constraints if c.equality]
    q = scenario.q0.astype(float).copy()
    zero = np.zeros_like(q)
    for _ in range(_START_ITERATIONS):
        ctx = sup.context(q, zero, 0.0)
        v, jac = tracking.coordination(ctx)
        rows = [(tracking.error(target, v), jac)]
        for c in equalities:
            sigma, grad, _ = c.compute(ctx)
            rows.append((-sigma, grad))
        residual = np.concatenate([r for r, _ in rows])
        if np.max(np.abs(residual)) < START_TOLERANCE:
            break
        step = np.linalg.lstsq(np.vstack([g for _, g in rows]), residual, rcond=None)[0]
        q = q + step * min(1.0, _START_MAX_STEP / max(float(np.max(np.abs(step))), 1e-300))
    else:
        raise ConfigurationError(name, f"{e0.tolist()} is not reachable near the start configuration")
    try:
        sup.initial_state(q, zero, check=True)
    except InfeasibleStartError as exc:
        raise ConfigurationError(name, f"{e0.tolist()} puts the start outside level 1 ({exc})") from None
    return q


def _same(a: Any, b: Any) -> bool:
    """Whether two variation values are equal (numbers or sequences of numbers)."""
    try:
        return bool(np.array_equal(np.asarray(a, dtype=float), np.asarray(b, dtype=float)))
    except (TypeError, ValueError):
        return False


@contextlib.contextmanager
def _naming(names: list[str], without: Callable[[], Any]):
    """Re-raise a start outside level 1 as the fault of the variation ``names`` changed, when
    the start is inside without them (``without()`` builds that scenario): a sphere moved or
    grown onto the bar, say, put the scenario's start there. Otherwise the error is the
    scenario's own (a start given in ``scenario_overrides``) and is raised as it is."""
    try:
        yield
    except InfeasibleStartError as exc:
        if not names:
            raise
        try:
            without()
        except InfeasibleStartError:
            raise exc from None
        together = f" (with {', '.join(names[1:])})" if len(names) > 1 else ""
        rows = exc.message.removeprefix("start state is outside level 1: ")
        raise InfeasibleStartError(names[0], f"puts the start outside level 1{together}: {rows}") from exc


def _check_seed(seed: Any) -> int | None:
    """``seed`` as a Python int (NumPy integers accepted), or :class:`ConfigurationError`."""
    if seed is None:
        return None
    if isinstance(seed, np.integer):
        seed = int(seed)
    if not isinstance(seed, int) or isinstance(seed, bool):
        raise ConfigurationError("seed", f"must be None or an integer >= 0, got {seed!r} ({type(seed).__name__})")
    if seed < 0:
        raise ConfigurationError("seed", f"must be >= 0, got {seed}")
    return seed


def validate_action(action: Any, dim: int, what: str = "action", where: str = "") -> NDArray[np.float64]:
    """A validated copy of an action in ``Box(-1, 1, (dim,))``, clipped to [-1, 1].

    Args:
        action: The action: anything ``np.asarray`` turns into ``dim`` numbers
            (a scalar where ``dim == 1``); float or integer dtype.
        dim: Number of entries.
        what: How the messages name the action (e.g. ``"action of agent 'robot_0'"``).
        where: Appended to the shape message (e.g. ``" in action_mode 'speed'"``).

    Returns:
        Shape (dim,), float64, each entry clipped to [-1, 1].

    Raises:
        ActionError: Not numeric, wrong shape, NaN or inf.
    """
    return np.array(_action_values(action, dim, what, where))


#: The dtypes whose arrays ``tolist`` turns into the float64 values directly (native byte order).
_FLOAT_DTYPES = (np.dtype(np.float32), np.dtype(np.float64))


def _action_values(action: Any, dim: int, what: str, where: str) -> list[float]:
    """The entries of :func:`validate_action`'s result as Python floats (its checks and clipping)."""
    if type(action) is np.ndarray and action.dtype in _FLOAT_DTYPES and action.shape == (dim,):
        values = action.tolist()  # an action space's sample: float32 widens to float64 exactly
    else:
        try:
            a = np.asarray(action)
        except Exception as exc:
            raise ActionError(f"{what} must be an array of {dim} numbers, got {action!r} ({exc})") from None
        if a.dtype.kind not in "fiu":
            raise ActionError(f"{what} must be numeric (float or int), got dtype {a.dtype} in {action!r}")
        if a.shape != (dim,) and not (a.ndim == 0 and dim == 1):
            raise ActionError(f"{what} must have shape ({dim},){where}, got {a.shape}")
        values = a.astype(np.float64).reshape(dim).tolist()
    # A handful of entries: checked and clipped as Python floats (half the cost of the ufunc calls).
    if values and min(values) >= -1.0 and max(values) <= 1.0 and math.isfinite(sum(values)):
        return values  # in range already (a NaN would make the sum NaN), as an action space's sample
    if not all(map(math.isfinite, values)):
        raise ActionError(f"{what} must be finite, got {values}")
    return [-1.0 if v < -1.0 else (1.0 if v > 1.0 else v) for v in values]  # documented clipping


class _Trace:
    """A growing array of points (the path followed by the tracking point)."""

    def __init__(self, dim: int) -> None:
        self.data = np.empty((256, dim))
        self.size = 0

    def clear(self) -> None:
        self.size = 0

    def append(self, point: NDArray[np.float64]) -> None:
        if self.size == len(self.data):
            self.data = np.concatenate([self.data, np.empty_like(self.data)])
        self.data[self.size] = point
        self.size += 1

    def view(self) -> NDArray[np.float64]:
        return self.data[: self.size]


class _Compiled(Protocol):
    """What step() reads of the compiled engine (:class:`tpsm_envs.fast.FastEngine`)."""

    def _summary_row(self) -> Any: ...

    def _advance_only(self, ticks: int, speed: float, offset: Any, recorder: Any, until_stopped: bool) -> None: ...


class BarCarryEnv(gym.Env[NDArray[np.float32], NDArray[np.float32]]):
    """Base of the bar-carrying environments (see the subclasses for the manual).

    Subclasses set the class attributes below and may add variation
    parameters (:meth:`_scenario_changes`) and observation entries
    (:meth:`_extra_observation`).

    Args:
        action_mode: ``"speed"``, ``"reference"`` or ``"speed+reference"``.
        control_dt: Agent period [s]; a whole multiple of the supervisor period, at most
            ``MAX_TICKS_PER_STEP`` (10^7) of them.
        autoregulation: The speed auto-regulation of Section 5.7.
        max_offset_position: Offset of a position entry at action 1 [m];
            None: the subclass's :attr:`default_max_offset`.
        max_offset_angle: Offset of an angle entry at action 1 [rad]; None:
            the subclass's :attr:`default_max_offset`.
        initial_error: ``e(0)`` (k,) to start with, or None for the paper's start;
            checked against the default episode (its obstacle) at construction.
        disturbance_amplitude: Amplitude of a random sinusoidal ``d_c`` [rad/s^2].
        progress_weight, tracking_weight, intervention_weight, time_weight:
            Reward weights (see the subclass docstring).
        backend: Engine: ``"auto"``, ``"fast"`` or ``"reference"``.
        render_mode: ``None``, ``"rgb_array"`` or ``"human"``.
        width, height: Frame size [pixel].
        scenario_overrides: Further fields of the scenario's parameter dataclass.
        **variation: The subclass's own variation parameters (defaults per episode).
    """

    metadata: dict[str, Any] = {"render_modes": ["human", "rgb_array"], "render_fps": 50}

    _scenario: Scenario  # of the current episode (set in __init__ by _use, then by reset)
    _engine: Engine
    _params: PlanarBarParams | PumaBarParams

    #: ``"planar"`` or ``"puma"`` (:func:`tpsm_envs.scenarios.make`).
    scenario_name: ClassVar[str] = ""
    #: Bound of the joint-speed observations [rad/s].
    qdot_limit: ClassVar[float] = 10.0
    #: Default ``(max_offset_position [m], max_offset_angle [rad])``: the set-point offsets the
    #: shield is measured to hold level 1 under (docs/reliability.md).
    default_max_offset: ClassVar[tuple[float, float]] = (0.1, 0.1)
    #: Default joint-speed limit of level 1, the scenario's ``qdot_max`` [rad/s] (None: none).
    #: Above the paper run's fastest joint, so the neutral action still reproduces the paper;
    #: it keeps hostile set points from driving the joints so fast that the other rows' drift
    #: passes ``u1_plus`` (eq. 20; docs/reliability.md). ``scenario_overrides={"qdot_max": None}``
    #: removes it, another value replaces it.
    default_qdot_max: ClassVar[float | tuple[float, ...] | None] = None
    #: Bound of the tracking-error observations, position and angle entries [m], [rad].
    error_limit: ClassVar[tuple[float, float]] = (1.0, np.pi)
    #: Bound of the tracking-error-rate observations [m/s], [rad/s].
    error_rate_limit: ClassVar[float] = 5.0
    #: Bound of the level-1 margin observations phi (unit of each row).
    phi_limit: ClassVar[float] = 1.0
    #: Names of the coordination-vector entries (k,).
    coordinate_names: ClassVar[tuple[str, ...]] = ()
    #: Variation parameters of the subclass (constructor arguments and reset options) and their defaults.
    variation_defaults: ClassVar[dict[str, Any]] = {}
    #: Scenario fields the subclass's variation parameters set, and the argument that sets
    #: each (they may not be set twice, through ``scenario_overrides`` too).
    variation_fields: ClassVar[dict[str, str]] = {}
    #: Scenario fields every environment sets through its own arguments.
    _own_fields: ClassVar[dict[str, str]] = {
        "autoregulation": "the argument autoregulation",
        "disturbance": "disturbance_amplitude (a random sinusoidal d_c per episode; a fixed d_c is not an option)",
    }

    def __init__(
        self,
        *,
        action_mode: str = "speed+reference",
        control_dt: float = 0.02,
        autoregulation: bool = True,
        max_offset_position: float | None = None,
        max_offset_angle: float | None = None,
        initial_error=None,
        disturbance_amplitude: float = 0.0,
        progress_weight: float = 100.0,
        tracking_weight: float = 10.0,
        intervention_weight: float = 1.0,
        time_weight: float = 1.0,
        backend: str = "auto",
        render_mode: str | None = None,
        width: int = 640,
        height: int = 480,
        scenario_overrides: dict[str, Any] | None = None,
        **variation: Any,
    ) -> None:
        self._init_kwargs = {k: v for k, v in locals().items() if k not in ("self", "variation", "__class__")}
        self._init_kwargs.update(variation)
        if action_mode not in ACTION_MODES:
            raise ConfigurationError("action_mode", f"must be one of {ACTION_MODES}, got {action_mode!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ConfigurationError(
                "render_mode", f"must be None or one of {self.metadata['render_modes']}, got {render_mode!r}"
            )
        if backend not in BACKENDS:
            raise ConfigurationError("backend", f"must be one of {BACKENDS}, got {backend!r}")
        if not isinstance(autoregulation, (bool, np.bool_)):
            raise ConfigurationError("autoregulation", f"must be True or False, got {autoregulation!r}")
        for name, value in (("width", width), ("height", height)):
            integer_at_least(name, value, 16, "pixel")
        unknown = sorted(set(variation) - set(self.variation_defaults))
        if unknown:
            known = sorted({k for k in self._init_kwargs if k not in variation} | set(self.variation_defaults))
            raise ConfigurationError(unknown[0], f"unknown argument of {type(self).__name__}; known: {known}")
        if scenario_overrides is not None and not isinstance(scenario_overrides, dict):
            raise ConfigurationError(
                "scenario_overrides", f"must be a dict of scenario fields or None, got {scenario_overrides!r}"
            )
        overrides = dict(scenario_overrides or {})
        own = {**self._own_fields, **{f: f"the argument {a}" for f, a in self.variation_fields.items()}}
        taken = sorted(set(overrides) & set(own))
        if taken:
            raise ConfigurationError(
                "scenario_overrides", f"{taken[0]!r} is set by {own[taken[0]]}, not by an override"
            )
        self.action_mode = action_mode
        self.render_mode = render_mode
        self._backend = backend
        self._width, self._height = int(width), int(height)
        self._weights = {
            "progress": check_nonnegative("progress_weight", progress_weight),
            "tracking": check_nonnegative("tracking_weight", tracking_weight),
            "intervention": check_nonnegative("intervention_weight", intervention_weight),
            "time": check_nonnegative("time_weight", time_weight),
        }
        self._weight_values = tuple(self._weights[name] for name in REWARD_TERMS)
        overrides.setdefault("qdot_max", self.default_qdot_max)
        params = scenarios.params_for(self.scenario_name, autoregulation=bool(autoregulation), **overrides)
        self._base_params = cast("PlanarBarParams | PumaBarParams", params)  # the scenario_name's class
        self._ts = float(self._base_params.Ts)
        dt = check_positive("control_dt", control_dt)
        if not dt / self._ts <= MAX_TICKS_PER_STEP:
            raise ConfigurationError(
                "control_dt",
                f"is too long: {shown(control_dt)} s is more than {MAX_TICKS_PER_STEP:,} supervisor ticks "
                f"(Ts = {self._ts} s) per step",
            )
        ticks = round(dt / self._ts)
        if ticks < 1 or abs(ticks * self._ts - dt) > 1e-9 * max(dt, 1.0):
            raise ConfigurationError(
                "control_dt",
                f"must be a whole multiple of the supervisor period Ts = {self._ts} s, got {shown(control_dt)}",
            )
        self._ticks = int(ticks)
        #: Agent period [s], ``ticks_per_step * Ts``.
        self.dt = self._ticks * self._ts
        self.metadata = {**self.metadata, "render_fps": 1.0 / self.dt}
        self._defaults = self._validate_variation(
            {"initial_error": initial_error, "disturbance_amplitude": disturbance_amplitude, **variation},
            defaults={**self.variation_defaults},
        )
        # The scenario of the default episode (no disturbance yet): sizes, names, start checked.
        # _use sets _scenario, _engine and _params (the class annotates them).
        changed = [k for k, v in variation.items() if not _same(v, self.variation_defaults.get(k))]
        with _naming(changed, lambda: scenarios.make(self._base_params)):
            self._use(self._episode_params(self._defaults, randomize=False))
        if self._defaults["initial_error"] is not None:  # refused here rather than by every reset
            start_configuration(self._scenario, self._defaults["initial_error"])
        eng = self._engine
        sup = self._scenario.supervisor
        self.n, self.k, self.m = eng.n, eng.k, eng.m
        self.row_names: tuple[str, ...] = tuple(sup.level1.row_names)
        speed_rows = sup.level1.groups.get("joint_speed")
        #: Level-1 rows in the observation: the task's own (the joint-speed rows, last, are
        #: ``+-qdot_j - qdot_max``: the joint speeds are observed already).
        self._m_obs = self.m if speed_rows is None else speed_rows.start
        self._equality = sup.level1.equality.copy()
        self._names = np.array(self.row_names, dtype=object)
        self._subsets: dict[bytes, tuple[str, ...]] = {}
        self._angular = np.asarray(sup.tracking.angular, dtype=bool).copy()
        self._w2 = sup.tracking.weights.copy()
        self._s_end = float(self._scenario.s_end)
        self._sdot_max = float(sup.config.sdot_max)
        self._build_spaces(
            self.default_max_offset[0] if max_offset_position is None else max_offset_position,
            self.default_max_offset[1] if max_offset_angle is None else max_offset_angle,
        )
        self._needs_reset = True
        self._ended = False  # the episode terminated: step() needs a reset first
        self._was_aborted = False
        self._drawn_active: tuple[str, ...] = ()  # rows active during the last step, highlighted by render()
        self._bound: Engine | None = None  # the engine step() reads (_bind)
        self._fast: tuple | None = None
        self._mask_subsets: dict[bytes, tuple] = {}
        self._trace = _Trace(self._trace_dim())
        self._renderer: SceneRenderer | None = None  # made by the first render()

    # ----------------------------------------------------------- variation
    def _validate_variation(self, values: dict[str, Any], defaults: dict[str, Any]) -> dict[str, Any]:
        """Validated episode variation: ``defaults`` updated by ``values``."""
        out = dict(defaults)
        for name, value in values.items():
            if name == "initial_error":
                out[name] = None if value is None else np.array(check_vector(name, value, self._k_expected()))
            elif name == "disturbance_amplitude":
                out[name] = check_nonnegative(name, value)
            else:
                out[name] = self._validate_extra(name, value)
        return out

    def _k_expected(self) -> int:
        return len(self.coordinate_names)

    def _validate_extra(self, name: str, value: Any) -> Any:
        """Validate one of the subclass's variation parameters (override with them)."""
        raise ConfigurationError(name, "unknown variation parameter")

    def _scenario_changes(self, variation: dict[str, Any]) -> dict[str, Any]:
        """Scenario fields set by the subclass's variation parameters."""
        return {}

    def _episode_params(self, variation: dict[str, Any], randomize: bool = True) -> PlanarBarParams | PumaBarParams:
        amp = variation["disturbance_amplitude"]
        dist = None
        if randomize and amp > 0:
            dist = SinusoidalDisturbance.random(len(self._base_params.q0), amp, self.np_random)
        return self._base_params.replace(disturbance=dist, **self._scenario_changes(variation))

    def _build(self, params: PlanarBarParams | PumaBarParams) -> tuple[Scenario, Engine]:
        """The scenario and engine of these parameters: the current ones when unchanged, else new ones."""
        current = self.__dict__.get("_params")  # None on the first call, from __init__
        if current is not None and params == current and params.disturbance == current.disturbance:
            return self._scenario, self._engine
        scenario = scenarios.make(params)
        return scenario, make_engine(scenario, self._backend)

    def _use(self, params: PlanarBarParams | PumaBarParams) -> None:
        """Build the scenario and engine of these parameters (kept when unchanged)."""
        self._scenario, self._engine = self._build(params)
        self._params = params

    # --------------------------------------------------------------- spaces
    def _build_spaces(self, max_offset_position: float, max_offset_angle: float) -> None:
        pos = check_positive("max_offset_position", max_offset_position)
        ang = check_positive("max_offset_angle", max_offset_angle)
        if pos > POSITION_LIMIT:
            raise ConfigurationError("max_offset_position", f"must be <= {POSITION_LIMIT} m, got {pos!r}")
        if ang > math.pi:
            raise ConfigurationError("max_offset_angle", f"must be <= pi (offsets wrap onto smaller ones), got {ang!r}")
        self._offset_scale = np.where(self._angular, ang, pos)
        self._speed_dim = 0 if self.action_mode == "reference" else 1
        self._ref = self.action_mode != "speed"
        dim = self._speed_dim + (self.k if self._ref else 0)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(dim,), dtype=np.float32)
        self._action_dim = dim
        self._action_where = f" in action_mode {self.action_mode!r}"
        n, k, m = self.n, self.k, self._m_obs
        err = np.where(self._angular, self.error_limit[1], self.error_limit[0])
        low = [-np.ones(2 * n), np.full(n, -self.qdot_limit), np.zeros(3), -err]
        high = [np.ones(2 * n), np.full(n, self.qdot_limit), np.ones(3), err]
        low += [np.full(k, -self.error_rate_limit), np.full(m, -self.phi_limit)]
        high += [np.full(k, self.error_rate_limit), np.full(m, self.phi_limit)]
        extra_low, extra_high, extra_names = self._extra_bounds()
        low.append(extra_low)
        high.append(extra_high)
        self._obs_low = np.concatenate(low)
        self._obs_high = np.concatenate(high)
        self.observation_space = spaces.Box(
            self._obs_low.astype(np.float32), self._obs_high.astype(np.float32), dtype=np.float32
        )
        joints = [str(j + 1) for j in range(n)]
        c = self.coordinate_names
        #: Name of every observation entry.
        self.observation_names: tuple[str, ...] = (
            *(f"sin(q{j})" for j in joints),
            *(f"cos(q{j})" for j in joints),
            *(f"qdot{j}" for j in joints),
            "s/s_end",
            "sdot/sdot_max",
            "f_ar",
            *(f"e_{x}" for x in c),
            *(f"edot_{x}" for x in c),
            *(f"phi[{r}]" for r in self.row_names[:m]),
            *extra_names,
        )
        i = 3 * n
        self._sl_q = slice(0, n)
        self._sl_c = slice(n, 2 * n)
        self._sl_qd = slice(2 * n, i)
        self._i_path = i
        self._sl_e = slice(i + 3, i + 3 + k)
        self._sl_ed = slice(i + 3 + k, i + 3 + 2 * k)
        self._sl_phi = slice(i + 3 + 2 * k, i + 3 + 2 * k + m)
        self._sl_extra = slice(self._sl_phi.stop, len(self._obs_low))
        self._ineq = ~self._equality
        self._work = w = np.zeros(self._obs_low.size)
        # The work buffer's blocks as views, cut once (each slicing costs a few hundred ns per step).
        self._w_q, self._w_c, self._w_qd = w[self._sl_q], w[self._sl_c], w[self._sl_qd]
        self._w_e, self._w_ed, self._w_phi = w[self._sl_e], w[self._sl_ed], w[self._sl_phi]
        self._w_extra = w[self._sl_extra]
        #: The angle entries of the coordination vector (Python ints).
        self._ang = tuple(int(i) for i in np.flatnonzero(self._angular))

    def _extra_bounds(self) -> tuple[NDArray[np.float64], NDArray[np.float64], tuple[str, ...]]:
        """Bounds and names of the subclass's extra observation entries."""
        return np.zeros(0), np.zeros(0), ()

    def _extra_observation(self, out: NDArray[np.float64], t: float) -> None:
        """Fill the subclass's extra observation entries (raw values; clipped afterwards)."""

    def _trace_dim(self) -> int:
        """Position entries of the coordination vector (drawn as the followed path)."""
        return int(np.count_nonzero(~self._angular))

    # ---------------------------------------------------------------- action
    def _speed_offset(self, action: Any) -> tuple[float, NDArray[np.float64] | None]:
        """Validate and map an action to the command's path speed in [0, 1] and set-point offset (k,) or None."""
        a = _action_values(action, self._action_dim, "action", self._action_where)
        speed = 0.5 * (a[0] + 1.0) if self._speed_dim else 1.0
        offset = np.multiply(a[self._speed_dim :], self._offset_scale) if self._ref else None
        return speed, offset

    def _command(self, action: Any) -> tuple[Command, NDArray[np.float64] | None]:
        """Validate and map an action to a supervisor :class:`Command` (state untouched on error)."""
        speed, offset = self._speed_offset(action)
        return Command(speed=speed, offset=offset), offset

    # ----------------------------------------------------------- observation
    def _observe(self, q, qdot, s, speed, f_ar, e, edot, phi_obs, t) -> NDArray[np.float32]:
        """The observation: raw values in a float64 work buffer, clipped to the bounds into a new float32 array.

        ``phi_obs`` is ``phi[:self._m_obs]``, the observed level-1 rows; the arrays are only read.
        """
        w = self._work
        np.sin(q, out=self._w_q)
        np.cos(q, out=self._w_c)
        self._w_qd[...] = qdot
        i = self._i_path
        w[i] = s / self._s_end
        w[i + 1] = speed
        w[i + 2] = f_ar
        self._w_e[...] = e
        self._w_ed[...] = edot
        self._w_phi[...] = phi_obs
        self._extra_observation(self._w_extra, t)
        # Clipped in place, then cast (a float32 output would take NumPy's slower buffered casting loop).
        obs = np.minimum(np.maximum(w, self._obs_low, out=w), self._obs_high, out=w).astype(np.float32)
        if self._was_aborted:  # a 'nonfinite' safe stop may leave NaN in the state
            np.nan_to_num(obs, copy=False, nan=0.0, posinf=0.0, neginf=0.0)
        return obs

    def _path_error(self, e: NDArray[np.float64], offset: NDArray[np.float64] | None) -> NDArray[np.float64]:
        """Error to the path ``v_ref(s) - v`` from the engine's error to the set point ``v_ref + offset - v``."""
        if offset is None:
            return np.array(e, dtype=float)
        out = e - offset
        for i in self._ang:  # wrap_angle: (x + pi) % 2 pi - pi, as Python floats (the same IEEE
            out[i] = (float(out[i]) + math.pi) % _TWO_PI - math.pi  # operations as np.remainder's)
        return out

    # ------------------------------------------------------------------ info
    def _row_subset(self, mask: NDArray[np.bool_]) -> tuple[str, ...]:
        """Names of the level-1 rows in ``mask``; each distinct mask's tuple is built once (few occur)."""
        key = mask.tobytes()
        names = self._subsets.get(key)
        if names is None:
            names = self._subsets[key] = tuple(self._names[mask])
        return names

    def _active_rows(
        self, active: NDArray[np.bool_], active_last: NDArray[np.bool_], phi: NDArray[np.float64]
    ) -> tuple[tuple[str, ...], dict[str, float], tuple[str, ...]]:
        """Names of the active inequality rows, their margins phi, and the last tick's names."""
        mask = active & self._ineq
        names = self._row_subset(mask)
        return names, dict(zip(names, phi[mask].tolist(), strict=True)), self._row_subset(active_last & self._ineq)

    @staticmethod
    def _shield_info(
        names,
        margins,
        names_last,
        phi,
        excess,
        intervention,
        regulated,
        f_ar,
        f_ar_min,
        sigma_ineq,
        sigma_eq,
        reason,
        amplitude,
        stop_rows=(),
    ) -> dict[str, Any]:
        """``info["shield"]`` (see the class docstring), from values already of their types:
        Python float / bool / str, ``phi`` an array of its own, ``stop_rows`` a tuple of names."""
        return {
            "active": names,
            "margins": margins,
            "active_last": names_last,
            "phi": phi,
            "max_excess": excess,
            "intervention": intervention,
            "regulated": regulated,
            "f_ar": f_ar,
            "f_ar_min": f_ar_min,
            "max_sigma_ineq": sigma_ineq,
            "max_abs_sigma_eq": sigma_eq,
            "abort": bool(reason),
            "reason": reason,
            "stop_rows": stop_rows,
            "amplitude": amplitude,
        }

    # ------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start an episode.

        A failed reset changes nothing: the episode, the engine and the random
        generator are those before the call. (Under ``gym.make``, Gymnasium's
        ``TimeLimit`` wrapper zeroes its own step count before calling this, so
        reset again rather than step on after a failed reset.)

        Args:
            seed: Seed of ``self.np_random`` (used by the random disturbance):
                None or an integer >= 0 (Python or NumPy).
            options: Variation of this episode only (see the class docstring);
                unknown keys raise :class:`~tpsm_envs.errors.ConfigurationError`.

        Returns:
            ``(observation, info)``.

        Raises:
            ConfigurationError: Invalid seed or option, or a start outside
                level 1 (:class:`~tpsm_envs.errors.InfeasibleStartError`).
        """
        seed = _check_seed(seed)
        options = {} if options is None else options
        if not isinstance(options, dict):
            raise ConfigurationError("options", f"must be a dict or None, got {type(options).__name__}")
        known = set(self._defaults)
        unknown = sorted(set(options) - known)
        if unknown:
            raise ConfigurationError("options", f"unknown reset option {unknown[0]!r}; known: {sorted(known)}")
        variation = self._validate_variation(options, self._defaults)
        rng = self._np_random
        rng_state = (rng, None if rng is None else rng.bit_generator.state, getattr(self, "_np_random_seed", None))
        super().reset(seed=seed)
        try:
            params = self._episode_params(variation)
            changed = [k for k in options if k in self.variation_defaults and not _same(options[k], self._defaults[k])]
            with _naming(changed, lambda: self._build(self._episode_params(self._defaults, randomize=False))):
                scenario, eng = self._build(params)
            e0 = variation["initial_error"]
            q0 = None if e0 is None else start_configuration(scenario, e0)
        except Exception:
            self._np_random, state, self._np_random_seed = rng_state
            if rng is not None and state is not None:  # state is None exactly when rng is
                rng.bit_generator.state = state
            raise
        self._scenario, self._engine, self._params = scenario, eng, params
        eng.reset(q0=q0)
        self._needs_reset = False
        self._ended = False
        self._was_aborted = False
        sc = self._scenario
        sup = sc.supervisor
        q, qdot = eng.q, eng.qdot
        ctx = sup.context(q, qdot, eng.t)
        rows = sup.level1.rows(ctx)
        v, jac = sup.tracking.coordination(ctx)
        e = sup.tracking.error(np.asarray(sup.tracking.path(eng.s), dtype=float), v)
        edot = -(jac @ qdot)
        obs = self._observe(q, qdot, eng.s, 0.0, eng.f_ar, e, edot, rows.phi[: self._m_obs], eng.t)
        active = rows.phi > 0.0
        eq = self._equality
        shield = self._shield_info(
            *self._active_rows(active, active, rows.phi),
            np.array(rows.phi, dtype=float),
            float(eng.excess(rows.phi)),
            0.0,
            False,
            float(eng.f_ar),
            float(eng.f_ar),
            float(np.max(rows.sigma[~eq])) if np.any(~eq) else np.nan,
            float(np.max(np.abs(rows.sigma[eq]))) if np.any(eq) else 0.0,
            str(eng.reason),
            1.0,
        )
        self._drawn_active = shield["active"]
        self._trace.clear()
        if self.render_mode is not None:
            self._trace.append(v[~self._angular])
        info = {
            "t": float(eng.t),
            "s": float(eng.s),
            "progress": float(eng.s / self._s_end),
            "tracking_error": np.array(e, dtype=float),
            # The keys of a step's info, for wrappers that read them after reset too: nothing has run yet.
            "reward_terms": dict.fromkeys(REWARD_TERMS, 0.0),
            "cost": 0.0,
            "cost_terms": dict.fromkeys(COST_TERMS, 0.0),
            "shield": shield,
            "ticks": 0,
            "is_success": False,
        }
        if self.render_mode == "human":
            self.render()
        return obs, info

    def step(self, action: Any):
        """Run the supervisor for ``control_dt`` with the command the action sets.

        Raises:
            ActionError: Malformed action (NaN, inf, wrong shape, non-numeric).
            gymnasium.error.ResetNeeded: Called before :meth:`reset`, or after
                the episode terminated (the path finished or a safe stop), as
                the PettingZoo environment does.
        """
        if self._needs_reset:
            raise gym.error.ResetNeeded("call reset() before step()")
        if self._ended:
            raise gym.error.ResetNeeded("the episode has terminated (path finished or safe stop): call reset()")
        ceiling, offset = self._speed_offset(action)
        eng = self._engine
        if eng is not self._bound:
            self._bind(eng)
        # The summary's values as Python int / float / bool / str, its arrays only read.
        if self._fast is not None:  # the compiled engine: read from its buffers, no StepSummary built
            advance_only, read, scalars, masks, phi, phi_obs, e_set, edot, q, qdot, reasons = self._fast
            advance_only(self._ticks, ceiling, offset, None, True)
            ticks, t, s, ds, f_ar, f_ar_min, regulated, intervention, max_excess, sigma_ineq, sigma_eq, *rest = read(
                scalars.tolist()  # the scalars are Python floats already
            )
            aborted, finished, amplitude, code = rest
            ticks, regulated, aborted, finished = int(ticks), bool(regulated), bool(aborted), bool(finished)
            reason = reasons[int(code)] if aborted else ""
            key = masks.tobytes()
            names, pairs, names_last = self._mask_subsets.get(key) or self._add_mask_subsets(key)
            margins = {name: phi.item(i) for name, i in pairs}
            phi_info = phi.copy()
        else:
            summary = eng.advance(self._ticks, ceiling, offset, until_stopped=True)
            ticks, t, s, ds, f_ar, f_ar_min, regulated, intervention, max_excess, sigma_ineq, sigma_eq, *rest = (
                _SUMMARY_READ(summary)
            )
            aborted, finished, amplitude, reason = rest
            ticks, t, s, ds, f_ar, f_ar_min = int(ticks), float(t), float(s), float(ds), float(f_ar), float(f_ar_min)
            intervention, max_excess, amplitude = float(intervention), float(max_excess), float(amplitude)
            sigma_ineq, sigma_eq, regulated = float(sigma_ineq), float(sigma_eq), bool(regulated)
            aborted, finished = bool(aborted), bool(finished)
            reason = str(reason) if aborted else ""
            phi, e_set, edot, q, qdot = summary.phi, summary.e, summary.edot, eng.q, eng.qdot
            phi_obs = phi[: self._m_obs]
            names, margins, names_last = self._active_rows(summary.active, summary.active_last, phi)
            phi_info = np.array(phi, dtype=float)
        dt = ticks * self._ts
        e = self._path_error(e_set, offset)
        speed = ds / (dt * self._sdot_max) if dt > 0 else 0.0
        newly_aborted = aborted and not self._was_aborted
        self._was_aborted = aborted
        if aborted:  # a 'nonfinite' safe stop may leave NaN: keep reward and info finite
            e = np.nan_to_num(e, nan=0.0, posinf=0.0, neginf=0.0)
        obs = self._observe(q, qdot, s, speed, f_ar, e, edot, phi_obs, t)
        w_progress, w_tracking, w_intervention, w_time = self._weight_values
        terms = {
            "progress": w_progress * ds / self._s_end,
            "tracking": -w_tracking * float(self._w2 @ (e * e)) * dt,
            "intervention": -w_intervention * intervention * dt,
            "time": -w_time * dt,
        }
        cost_terms = {
            "intervention": intervention,
            "violation": 1.0 if (max_excess > 0.0 or newly_aborted) else 0.0,
        }
        shield = self._shield_info(
            names,
            margins,
            names_last,
            phi_info,
            max_excess,
            intervention,
            regulated,
            f_ar,
            f_ar_min,
            sigma_ineq,
            sigma_eq,
            reason,
            amplitude,
            self._row_subset(self._engine.stop_rows) if reason else (),
        )
        self._drawn_active = names
        if self.render_mode is not None:
            point = np.asarray(self._scenario.supervisor.tracking.path(s), dtype=float) - e_set
            if offset is not None:
                point = point + offset
            self._trace.append(point[~self._angular])
        info = {
            "t": t,
            "s": s,
            "progress": s / self._s_end,
            "tracking_error": e,
            "reward_terms": terms,
            "cost": sum(cost_terms.values()),
            "cost_terms": cost_terms,
            "shield": shield,
            "ticks": ticks,
            "is_success": finished,
        }
        terminated = finished or aborted
        self._ended = terminated
        if self.render_mode == "human":
            self.render()
        return obs, float(sum(terms.values())), terminated, False, info

    def _bind(self, eng: Engine) -> None:
        """Read the steps of ``eng``: from the compiled engine's summary row if it has one
        (views, an item getter and each distinct row mask's names, cut once), else from its StepSummary."""
        self._bound = eng
        self._fast = None
        self._mask_subsets = {}
        if getattr(eng, "_summary_row", None) is None:
            return
        compiled = cast(_Compiled, eng)
        r = compiled._summary_row()
        at = r.at
        read = operator.itemgetter(*(at[name] for name in _SUMMARY_FIELDS))
        m = self._m_obs
        row = (r.scalars, r.masks, r.phi, r.phi[:m], r.e, r.edot, r.q, r.qdot, r.reasons)
        self._fast = (compiled._advance_only, read, *row)

    def _add_mask_subsets(self, key: bytes) -> tuple[tuple[str, ...], tuple[tuple[str, int], ...], tuple[str, ...]]:
        """The active rows' names, ``(name, row)`` pairs and the last tick's names, of one summary mask
        (``active`` then ``active_last`` as float bytes); kept per distinct mask."""
        flags = np.frombuffer(key, dtype=np.float64) != 0.0
        m = self.m
        active = flags[:m] & self._ineq
        names = self._row_subset(active)
        subsets = (
            names,
            tuple(zip(names, np.flatnonzero(active).tolist(), strict=True)),
            self._row_subset(flags[m:] & self._ineq),
        )
        if len(self._mask_subsets) >= _MASK_CACHE_SIZE:  # a bound for pathological episodes; few masks occur
            self._mask_subsets.clear()
        self._mask_subsets[key] = subsets
        return subsets

    # -------------------------------------------------------------- render
    def _geometry_function(self) -> Callable[..., dict]:
        """The scenario's ``geometry`` (the paper's scenarios have one)."""
        geometry = self._scenario.geometry
        assert geometry is not None, "the paper's scenarios have a geometry"
        return geometry

    def _geometry(self) -> dict:
        """Drawable geometry at the engine's configuration."""
        return self._geometry_function()(self._engine.q)

    def render(self):
        """The scene (Fig. 6 / Fig. 10): uint8 (height, width, 3) in ``"rgb_array"`` mode, None in ``"human"``."""
        if self.render_mode is None:
            gym.logger.warn(
                "You are calling render method without specifying any render mode; "
                'pass render_mode="rgb_array" or "human" at initialization.'
            )
            return None
        from tpsm_envs.render import SceneRenderer

        if self._renderer is None:
            self._renderer = SceneRenderer(
                self.scenario_name,
                self._params,
                self._width,
                self._height,
                human=self.render_mode == "human",
                fps=self.metadata["render_fps"],
            )
        return self._renderer.frame(**self._frame_arguments())

    def _frame_arguments(self) -> dict[str, Any]:
        """The keyword arguments of :meth:`SceneRenderer.frame <tpsm_envs.render.SceneRenderer.frame>`
        for the current state (what :meth:`render` draws)."""
        eng = self._engine
        return {
            "geometry": self._geometry(),
            "followed": self._trace.view(),
            "active": self._drawn_active,
            "t": eng.t,
            "status": f"safe stop: {eng.reason}" if eng.aborted else None,
        }

    def close(self) -> None:
        """Release the figure (the environment can still be used)."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # -------------------------------------------------------------- copies
    def __getstate__(self) -> dict[str, Any]:
        """Constructor arguments plus the episode state (engine, RNG, trace); no figure."""
        return {
            "init": dict(self._init_kwargs),
            "spec": self.spec,
            "np_random": self._np_random,
            "np_random_seed": getattr(self, "_np_random_seed", None),
            "params": self._params,
            "engine": None if self._needs_reset else self._engine.get_state(),
            "was_aborted": self._was_aborted,
            "ended": self._ended,
            "drawn_active": self._drawn_active,
            "trace": self._trace.view().copy(),
        }

    def __setstate__(self, state: dict[str, Any]) -> None:
        type(self).__init__(self, **state["init"])
        self.spec = state["spec"]
        self._np_random = state["np_random"]
        self._np_random_seed = state["np_random_seed"]
        self._use(state["params"])
        if state["engine"] is not None:
            self._engine.set_state(state["engine"])
            self._needs_reset = False
        self._was_aborted = state["was_aborted"]
        self._ended = state.get("ended", False)
        self._drawn_active = state["drawn_active"]
        for point in state["trace"]:
            self._trace.append(point)

    # ------------------------------------------------------------ access
    @property
    def scenario(self) -> Scenario:
        """The scenario of the current episode."""
        return self._scenario

    @property
    def engine(self) -> Engine:
        """The engine of the current episode."""
        return self._engine

    @property
    def ticks_per_step(self) -> int:
        """Supervisor ticks per environment step."""
        return self._ticks
