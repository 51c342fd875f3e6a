"""Stress runs of the shield: many episodes, hostile policies, disturbances, varied starts.

``tpsm stress`` (:mod:`tpsm_envs.cli`) drives :func:`run_stress`. For every
environment it runs episodes over every combination of action mode, policy and
disturbance setting (round robin, so every combination gets the same share),
and reports what the level-1 shield did:

* episodes, steps and supervisor ticks run, and rejected starts (a sampled
  start that :meth:`~tpsm_envs.envs.base.BarCarryEnv.reset` refused with a
  :class:`~tpsm_envs.errors.ConfigurationError`; it is resampled);
* level-1 excursions beyond the toleranced chattering band
  (``info["shield"]["max_excess"] > 0``): the steps with one, the worst, and
  whether each was reported (``info["cost_terms"]["violation"] == 1``) and,
  beyond the excursion limit, stopped;
* safe stops (Section 5.3.1) by reason, and for each one what happened while
  stopping: the step is replayed tick by tick from a snapshot of the engine,
  then the brake runs through the engine until the joints are at rest, and the
  worst excess beyond the band and the worst inequality ``sigma`` after the
  stop latched are recorded;
* NaN or inf anywhere in observations, rewards and infos, observations
  outside the observation space, and exceptions (caught and counted; the
  first traceback is kept).

The policies (:data:`POLICIES`): ``"random"`` (uniform in the action box),
``"bang_bang"`` (a random vertex of the box held for a random number of steps)
and ``"adversarial"`` (full speed, and the set-point offset that pushes the
level-1 inequality row with the largest ``phi``, i.e. the smallest margin,
towards its limit: the offset direction ``d = (J_pq^+)^T L_g phi_i`` maximises
the first-order increase of that row's ``phi`` through the level-2 motion
``dq = J_pq^+ d``; scaled so that its largest entry is +-1, on a face of the box).

The disturbance settings (:data:`DISTURBANCES`): ``"none"``; ``"bounded"``,
a random sinusoidal ``d_c`` (eq. 5) small enough for eq. (20): with the
amplitude ``A`` on every joint, ``sum_i max(L_g phi_i d_c, 0) <= A sum_i
|L_g phi_i|_1``, about ``5 A`` in either scenario at the states these runs
visit, so ``A = 1 rad/s^2`` leaves half of ``u_1+ = 10`` to the drift of the
motion itself; and ``"beyond_eq20"``, an amplitude that eq. (20) does not
cover (``A = 30 rad/s^2``: one row alone can get ``|L_g phi_i|_1 A = 20-60 >
u_1+``), where excursions are expected and must be reported, and stopped once
they pass the excursion limit.

Every episode is reproducible on its own from its :class:`EpisodeSpec`
(:func:`episode_specs`, :func:`run_episode`): its random numbers come from
``numpy.random.default_rng([seed, env_index, episode])``, whatever the number
of worker processes.

>>> from tpsm_envs.stress import StressConfig, run_stress
>>> report = run_stress(StressConfig.small())  # doctest: +SKIP
"""

from __future__ import annotations

import dataclasses
import math
import multiprocessing
import os
import platform
import time
import traceback
from collections import Counter
from collections.abc import Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from tpsm_envs._checks import integer_at_least, positive
from tpsm_envs.errors import ConfigurationError, TpsmError

__all__ = [
    "DISTURBANCES",
    "POLICIES",
    "EpisodeResult",
    "EpisodeSpec",
    "StressConfig",
    "episode_specs",
    "format_report",
    "make_policy",
    "run_episode",
    "run_stress",
]

#: The policies of a stress run.
POLICIES = ("random", "bang_bang", "adversarial")
#: The disturbance settings of a stress run (see the module docstring).
DISTURBANCES = ("none", "bounded", "beyond_eq20")

#: Short names of the environments on the command line.
ENV_ALIASES = {"planar": "tpsm_envs/PlanarBarCarry-v0", "puma": "tpsm_envs/PumaBarCarry-v0"}

#: Start attempts per episode before giving up (each refusal is a rejected start).
MAX_START_ATTEMPTS = 50
#: Flagged episodes (excursion, stop, NaN, exception) listed in the report.
MAX_FLAGGED = 200
#: Excursions detailed per episode (the rest are counted).
MAX_DETAILED = 5


# ------------------------------------------------------------------ config
@dataclass(frozen=True)
class StressConfig:
    """Size and settings of a stress run.

    Attributes:
        env_ids: Environments (registered ids, or ``"planar"`` / ``"puma"``).
        episodes: Episodes per environment, spread round robin over every
            (action mode, policy, disturbance) combination.
        modes: Action modes.
        policies: Policies (:data:`POLICIES`).
        disturbances: Disturbance settings (:data:`DISTURBANCES`).
        max_steps: Most steps per episode (the ``TimeLimit``): one number for
            all, or a dict with one entry per environment of ``env_ids``
            (keyed by id or alias).
        seed: Seed of the whole run.
        backend: Engine backend of the environments.
        control_dt: Agent period [s].
        bounded_amplitude: ``d_c`` amplitude of the ``"bounded"`` setting [rad/s^2].
        beyond_amplitude: ``d_c`` amplitude of the ``"beyond_eq20"`` setting [rad/s^2].
        stop_seconds: Longest simulated brake after a safe stop [s].
        jobs: Worker processes (1: run in this process), started as
            :func:`worker_context` says.
        scenario_overrides: Scenario fields set in every environment
            (``scenario_overrides`` of :class:`~tpsm_envs.envs.base.BarCarryEnv`),
            e.g. ``{"qdot_max": None}`` to run without the joint-speed limits.
    """

    env_ids: tuple[str, ...] = tuple(ENV_ALIASES.values())
    episodes: int = 3000
    modes: tuple[str, ...] = ("speed", "reference", "speed+reference")
    policies: tuple[str, ...] = POLICIES
    disturbances: tuple[str, ...] = DISTURBANCES
    max_steps: int | dict[str, int] = field(
        default_factory=lambda: {ENV_ALIASES["planar"]: 320, ENV_ALIASES["puma"]: 250}
    )
    seed: int = 0
    backend: str = "auto"
    control_dt: float = 0.02
    bounded_amplitude: float = 1.0
    beyond_amplitude: float = 30.0
    stop_seconds: float = 2.0
    jobs: int = 1
    scenario_overrides: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        from tpsm_envs.envs import ENV_IDS
        from tpsm_envs.envs.base import ACTION_MODES

        def env_id(name: str, parameter: str) -> str:
            """The registered id of an id or alias of ``env_ids`` or of a ``max_steps`` key."""
            e = ENV_ALIASES.get(name, name)
            if e not in ENV_IDS:
                raise ConfigurationError(parameter, f"unknown environment {e!r}; known: {sorted(ENV_ALIASES)}")
            return e

        ids = tuple(env_id(e, "env") for e in self.env_ids)
        twice = sorted({e for e in ids if ids.count(e) > 1})
        if twice:
            raise ConfigurationError("env", f"lists {twice[0]!r} twice (by its id or its alias); give each once")
        object.__setattr__(self, "env_ids", ids)
        for name, values, known in (
            ("modes", self.modes, ACTION_MODES),
            ("policies", self.policies, POLICIES),
            ("disturbances", self.disturbances, DISTURBANCES),
        ):
            if not values or any(v not in known for v in values):
                raise ConfigurationError(name, f"must be a non-empty subset of {known}, got {values!r}")
        for name in ("episodes", "jobs", "seed"):
            integer_at_least(name, getattr(self, name), 0 if name == "seed" else 1)
        if isinstance(self.max_steps, dict):  # keyed by id or alias; every environment run needs its limit
            limits: dict[str, Any] = {}
            for key, steps in self.max_steps.items():
                e = env_id(key, "max_steps")
                if e in limits:
                    raise ConfigurationError("max_steps", f"two step limits for {e!r} (its id and its alias)")
                limits[e] = steps
            missing = [e for e in ids if e not in limits]
            if missing:
                raise ConfigurationError("max_steps", f"no step limit for {missing} (give one per env_ids entry)")
            object.__setattr__(self, "max_steps", limits)
        for e in ids:
            integer_at_least("max_steps", self.steps_for(e), 1)
        if not isinstance(self.scenario_overrides, dict):
            raise ConfigurationError(
                "scenario_overrides", f"must be a dict of scenario fields, got {self.scenario_overrides!r}"
            )
        for name in ("control_dt", "stop_seconds", "bounded_amplitude", "beyond_amplitude"):
            object.__setattr__(self, name, positive(name, getattr(self, name)))  # a float (JSON-ready)

    @classmethod
    def small(cls, **changes: Any) -> StressConfig:
        """The CI preset: one short episode per combination and environment (well under 2 minutes)."""
        base: dict[str, Any] = {"episodes": 27, "max_steps": 20}
        base.update(changes)
        return cls(**base)

    def steps_for(self, env_id: str) -> int:
        """The step limit of one environment."""
        if isinstance(self.max_steps, dict):
            return self.max_steps[env_id]
        return self.max_steps

    @property
    def combinations(self) -> list[tuple[str, str, str]]:
        """Every (mode, policy, disturbance), in the round-robin order."""
        return [(m, p, d) for d in self.disturbances for p in self.policies for m in self.modes]

    def amplitude(self, disturbance: str) -> float:
        """The ``d_c`` amplitude of a disturbance setting [rad/s^2]."""
        return {"none": 0.0, "bounded": self.bounded_amplitude, "beyond_eq20": self.beyond_amplitude}[disturbance]

    def to_json(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}


@dataclass(frozen=True)
class EpisodeSpec:
    """Everything that determines one stress episode (with the config's sizes)."""

    env_id: str
    env_index: int
    episode: int
    mode: str
    policy: str
    disturbance: str
    seed: int


def episode_specs(config: StressConfig) -> list[EpisodeSpec]:
    """Every episode of a run, in order: per environment, round robin over the combinations."""
    combos = config.combinations
    out = []
    for ei, env_id in enumerate(config.env_ids):
        for i in range(config.episodes):
            mode, policy, dist = combos[i % len(combos)]
            out.append(EpisodeSpec(env_id, ei, i, mode, policy, dist, config.seed))
    return out


# ---------------------------------------------------------------- policies
class Policy:
    """A stress policy: ``reset`` at the start of an episode, then one action per call."""

    def reset(self, rng: np.random.Generator) -> None:
        """Start of an episode."""

    def __call__(self, env, rng: np.random.Generator) -> NDArray[np.float32]:
        raise NotImplementedError


class RandomPolicy(Policy):
    """Uniform in ``[-1, 1]^dim``."""

    def __call__(self, env, rng):
        return rng.uniform(-1.0, 1.0, env.action_space.shape).astype(np.float32)


class BangBangPolicy(Policy):
    """A random vertex of the action box, held for 1 to ``max_hold`` steps.

    Args:
        max_hold: Longest hold [steps].
    """

    def __init__(self, max_hold: int = 25) -> None:
        self.max_hold = int(max_hold)
        self._action: NDArray[np.float32] | None = None
        self._left = 0

    def reset(self, rng):
        self._action, self._left = None, 0

    def __call__(self, env, rng):
        if self._left <= 0 or self._action is None:
            self._action = rng.choice(np.array([-1.0, 1.0], dtype=np.float32), size=env.action_space.shape)
            self._left = int(rng.integers(1, self.max_hold + 1))
        self._left -= 1
        return self._action.copy()


class AdversarialPolicy(Policy):
    """Full speed, and the set-point offset that pushes the nearest level-1 inequality outwards.

    At the engine's state it evaluates the level-1 rows and ``J_pq`` with the
    scenario's reference supervisor, picks the inequality row with the largest
    ``phi`` (the smallest margin, or the most violated) and, with probability
    ``explore``, a random inequality row instead, and offsets the level-2 set
    point along ``d = (J_pq^+)^T L_g phi_i``: to first order the level-2
    motion ``dq = J_pq^+ d`` changes that row's ``phi`` by ``L_g phi_i J_pq^+ d``,
    largest for this ``d``. The offset is scaled so its largest action entry
    is +-1. In ``"speed"`` mode the action is full speed (nothing else to push).

    Args:
        offset_scale: Offset at action 1 of each coordination entry, shape (k,).
        explore: Probability of pushing a random inequality row.
    """

    def __init__(self, offset_scale: NDArray[np.float64], explore: float = 0.2) -> None:
        self.offset_scale = np.asarray(offset_scale, dtype=float)
        self.explore = float(explore)

    def direction(self, env, row: int | None = None, rng: np.random.Generator | None = None) -> NDArray[np.float64]:
        """The offset direction (k,) that increases the chosen row's ``phi`` fastest, in action units."""
        u = env.unwrapped
        eng, sup = u.engine, u.scenario.supervisor
        ctx = sup.context(eng.q, eng.qdot, eng.t)
        rows = sup.level1.rows(ctx)
        _, jac = sup.tracking.coordination(ctx)
        ineq = np.flatnonzero(~rows.equality)
        if row is None:
            if rng is not None and rng.random() < self.explore:
                row = int(rng.choice(ineq))
            else:
                phi = np.where(np.isfinite(rows.phi[ineq]), rows.phi[ineq], -np.inf)
                row = int(ineq[np.argmax(phi)])
        d = np.linalg.pinv(jac).T @ rows.lg[row]
        a = d / self.offset_scale
        peak = float(np.max(np.abs(a))) if a.size else 0.0
        if not np.isfinite(peak) or peak == 0.0:
            return np.zeros_like(a)
        return a / peak

    def __call__(self, env, rng):
        u = env.unwrapped
        dim = env.action_space.shape[0]
        action = np.ones(dim, dtype=np.float32)
        if u.action_mode != "speed":
            action[dim - u.k :] = self.direction(env, rng=rng)
        return action


def make_policy(name: str, env) -> Policy:
    """The stress policy ``name`` (:data:`POLICIES`) for an environment."""
    if name == "random":
        return RandomPolicy()
    if name == "bang_bang":
        return BangBangPolicy()
    if name == "adversarial":
        u = env.unwrapped
        angular = np.asarray(u.scenario.supervisor.tracking.angular, dtype=bool)
        _, scale = u._command(np.ones(env.action_space.shape))  # the offset at action 1
        if scale is None:  # "speed" mode: no offset to push
            scale = np.where(angular, np.nan, np.nan)
        return AdversarialPolicy(scale)
    raise ConfigurationError("policy", f"unknown policy {name!r}; known: {POLICIES}")


# -------------------------------------------------------------- episodes
@dataclass
class EpisodeResult:
    """What one stress episode did (JSON-ready through :func:`dataclasses.asdict`).

    Attributes:
        spec: The episode's :class:`EpisodeSpec` as a dict.
        options: The reset options used.
        rejected_starts: Sampled starts refused by ``reset`` before this one.
        steps, ticks: Environment steps and supervisor ticks run.
        excursion_steps: Steps with ``max_excess > 0``, except those of
            ``disturbed_band_steps``.
        disturbed_band_steps: Steps of a disturbed episode whose excess, on
            every tick and row, stays within the disturbance's own one-sample
            contribution ``Ts A |L_g phi_i|_1`` (see :func:`_disturbed_allowance`):
            eq. (41)'s Euler-integration bound applied to the disturbed plant of
            eq. (21), ``Ts |L_g phi_i (u_c + d_c)|``. The environment still reports
            them (``violation = 1``).
        worst_excess: Largest ``max_excess`` of the episode.
        raised_steps: Steps in which the switching-amplitude ceiling raised a
            level-1 row's amplitude above ``u_1+`` (``info["shield"]["amplitude"] > 1``).
        peak_amplitude: The episode's largest ``info["shield"]["amplitude"]``
            (multiples of ``u_1+``; 1: eq. (27) as written was enough throughout).
        unreported_excursions: Steps with an excess but no violation cost.
        unstopped_beyond_limit: Steps whose excess passed the excursion limit without a safe stop.
        excursions: The first excursions of steps without a safe stop (at most
            :data:`MAX_DETAILED`): ``step``, ``tick`` within it, ``t``, ``row``,
            ``excess``, ``phi``, ``ticks_beyond`` (ticks of the step beyond the band).
        terminated, truncated, success: How the episode ended.
        abort: The safe stop, or None: ``reason``, ``step``, ``stop_rows`` (the
            environment's ``info["shield"]["stop_rows"]``), ``latch_tick``,
            ``latch_row`` (the row with the largest phi on it), ``latch_max_abs_qdot``,
            ``latch_excess`` (the excess of the tick that latched), ``stop_max_excess`` and
            ``stop_max_sigma_ineq`` (worst over the ticks after it, to rest),
            ``stop_max_abs_sigma_eq``, ``stop_ticks``, ``stopped`` (joints at
            rest), ``replay_identical`` (the replayed step reproduced the
            environment's step bit for bit).
        nonfinite: Where a NaN or inf was seen (``"obs"``, ``"reward"``, an info key path).
        obs_outside: Observations outside the observation space.
        exception: ``{"type", "message", "traceback"}`` of an exception, or None.
        seconds: Wall time.
    """

    spec: dict[str, Any]
    options: dict[str, Any] = field(default_factory=dict)
    rejected_starts: int = 0
    steps: int = 0
    ticks: int = 0
    excursion_steps: int = 0
    disturbed_band_steps: int = 0
    worst_disturbed_band_excess: float = 0.0
    worst_excess: float = 0.0
    raised_steps: int = 0
    peak_amplitude: float = 1.0
    unreported_excursions: int = 0
    unstopped_beyond_limit: int = 0
    excursions: list[dict[str, Any]] = field(default_factory=list)
    terminated: bool = False
    truncated: bool = False
    success: bool = False
    abort: dict[str, Any] | None = None
    nonfinite: list[str] = field(default_factory=list)
    obs_outside: int = 0
    exception: dict[str, str] | None = None
    seconds: float = 0.0

    @property
    def flagged(self) -> bool:
        """Anything worth a look: an excursion, a safe stop, a NaN, an exception."""
        return bool(self.excursion_steps or self.abort or self.nonfinite or self.exception or self.obs_outside)


def _nonfinite_paths(obj: Any, path: str, out: list[str]) -> None:
    """Append the path of every non-finite number inside ``obj`` (dicts, sequences, arrays, scalars)."""
    if isinstance(obj, dict):
        for k, v in obj.items():
            _nonfinite_paths(v, f"{path}.{k}", out)
    elif isinstance(obj, (list, tuple)):
        for i, v in enumerate(obj):
            _nonfinite_paths(v, f"{path}[{i}]", out)
    elif isinstance(obj, np.ndarray):
        if obj.dtype.kind in "fc" and not np.all(np.isfinite(obj)):
            out.append(path)
    elif isinstance(obj, (float, np.floating, complex, np.complexfloating)) and not np.isfinite(obj):
        out.append(path)


def _sample_options(env_id: str, amplitude: float, rng: np.random.Generator) -> dict[str, Any]:
    """Random reset options: a start near the paper's, and (PUMA) a moved, resized sphere."""
    opts: dict[str, Any] = {"disturbance_amplitude": float(amplitude)}
    if env_id == ENV_ALIASES["planar"]:
        if rng.random() < 0.5:  # else the paper's start, e(0) = (-0.1, -0.2, 0)
            opts["initial_error"] = [
                -0.1 + rng.uniform(-0.15, 0.15),
                -0.2 + rng.uniform(-0.15, 0.15),
                rng.uniform(-0.08, 0.08),
            ]
    else:
        if rng.random() < 0.5:
            opts["initial_error"] = [*rng.uniform(-0.05, 0.05, 3), *rng.uniform(-0.1, 0.1, 3)]
        if rng.random() < 0.8:  # else the paper's sphere
            opts["obstacle_center"] = [rng.uniform(-0.3, 0.6), rng.uniform(0.75, 1.45), rng.uniform(-0.15, 0.35)]
            opts["obstacle_radius"] = rng.uniform(0.08, 0.3)
    return opts


def _json_number(x: float) -> float | str:
    return float(x) if math.isfinite(x) else str(x)


def _replay(env, snapshot: dict, action, after_step: dict):
    """Run a step again from the engine snapshot taken before it, recording every tick.

    Returns:
        ``(arrays, summary, identical)``: the recorder's arrays
        (:meth:`~tpsm_envs.engine.Recorder.arrays`), the step's summary, and
        whether the replay ended in the environment's state bit for bit. The
        engine is left at the end of the replayed step.
    """
    from tpsm_envs.engine import Recorder

    u = env.unwrapped
    eng = u.engine
    command, _ = u._command(action)
    ticks = u.ticks_per_step
    eng.set_state(snapshot)
    rec = Recorder(ticks, eng.n, eng.k, eng.m)
    summary = eng.run(ticks, command, recorder=rec, until_stopped=True)
    replayed = eng.get_state()
    identical = bool(
        np.array_equal(replayed["q"], after_step["q"], equal_nan=True)
        and np.array_equal(replayed["qdot"], after_step["qdot"], equal_nan=True)
    )
    return rec.arrays(), summary, identical


def _tick_excess(eng, phi: NDArray[np.float64]) -> NDArray[np.float64]:
    """Excess beyond the toleranced band of every row at every tick, shape (T, m); NaN counts as inf."""
    phi = np.nan_to_num(phi, nan=np.inf)
    return np.maximum(np.where(eng.equality, np.abs(phi), phi) - eng.band_limit, 0.0)


def _disturbed_allowance(env, arr: dict[str, NDArray[np.float64]], amplitude: float) -> NDArray[np.float64]:
    """Per tick and level-1 row, the band's growth a bounded ``d_c`` alone can cause, shape (T, m).

    The chattering band of eq. (41) is the Euler step ``Ts |L_g phi u_c|`` of the
    switching action. Under the disturbed plant of eq. (21) the same sample also
    carries ``Ts L_g phi_i d_c`` with ``|d_c,j| <= A``, at most ``Ts A |L_g phi_i|_1``.
    Evaluated with the reference supervisor at each recorded tick's ``(q, qdot, t)``;
    the allowance of tick ``k`` is the larger of ticks ``k - 1`` and ``k`` (the row's
    ``phi(k)`` comes from the sample before).
    """
    u = env.unwrapped
    sup = u.scenario.supervisor
    ts = u.scenario.sample_time
    t, q, qdot = arr["t"], arr["q"], arr["qdot"]
    out = np.empty_like(arr["phi"])
    for k in range(len(t)):
        rows = sup.level1.rows(sup.context(q[k], qdot[k], float(t[k])))
        out[k] = ts * amplitude * np.sum(np.abs(rows.lg), axis=1)
    out[1:] = np.maximum(out[1:], out[:-1])
    return out


def _excursion_detail(env, arr: dict[str, NDArray[np.float64]], identical: bool, step: int) -> dict[str, Any]:
    """Which row left the band, on which tick of the step, by how much (from the step's replay,
    :func:`_replay`)."""
    u = env.unwrapped
    ex = _tick_excess(u.engine, arr["phi"])
    tick, row = np.unravel_index(int(np.argmax(ex)), ex.shape)
    return {
        "step": int(step),
        "tick": int(tick),
        "t": float(arr["t"][tick]),
        "row": u.row_names[row],
        "excess": _json_number(float(ex[tick, row])),
        "phi": _json_number(float(arr["phi"][tick, row])),
        "ticks_beyond": int(np.count_nonzero(np.any(ex > 0, axis=1))),
        "replay_identical": identical,
    }


def _analyse_stop(env, snapshot: dict, action, after_step: dict, stop_seconds: float) -> dict[str, Any]:
    """Replay the step in which a safe stop latched, tick by tick, then brake to rest through the engine."""
    u = env.unwrapped
    eng = u.engine
    command, _ = u._command(action)
    arr, summary, identical = _replay(env, snapshot, action, after_step)
    latched = np.flatnonzero(arr["aborted"])
    i0 = int(latched[0]) if latched.size else len(arr["aborted"]) - 1
    eq = eng.equality
    per_row = _tick_excess(eng, arr["phi"])
    ex = np.max(per_row, axis=1)
    latch_excess = float(ex[i0])
    mag = np.where(eq, np.abs(np.nan_to_num(arr["phi"][i0], nan=np.inf)), np.nan_to_num(arr["phi"][i0], nan=np.inf))
    stop_excess = float(np.max(ex[i0 + 1 :], initial=0.0))
    post_sigma = arr["sigma"][i0 + 1 :]
    sig_in = float(np.max(post_sigma[:, ~eq], initial=-np.inf))
    sig_eq = float(np.max(np.abs(post_sigma[:, eq]), initial=0.0))
    stop_ticks = len(arr["aborted"]) - i0 - 1
    limit = round(stop_seconds / eng.sample_time)
    stopped = summary.stopped
    while not stopped and stop_ticks < limit:
        s = eng.run(min(1000, limit - stop_ticks), command, until_stopped=True)
        stopped = s.stopped  # also when no tick ran: at rest already
        if s.ticks == 0:
            break
        stop_ticks += s.ticks
        stop_excess = max(stop_excess, s.max_excess)
        sig_in = max(sig_in, s.max_sigma_ineq)
        sig_eq = max(sig_eq, s.max_abs_sigma_eq)
    qdot = eng.qdot
    return {
        "reason": str(summary.reason),
        "latch_tick": i0,
        "latch_row": u.row_names[int(np.argmax(mag))],
        "latch_max_abs_qdot": _json_number(float(np.max(np.abs(arr["qdot"][i0])))),
        "latch_excess": _json_number(latch_excess),
        "stop_max_excess": _json_number(stop_excess),
        "stop_max_sigma_ineq": _json_number(sig_in),
        "stop_max_abs_sigma_eq": _json_number(sig_eq),
        "stop_ticks": int(stop_ticks),
        "stopped": bool(stopped),
        "final_max_abs_qdot": _json_number(float(np.max(np.abs(qdot)))) if np.all(np.isfinite(qdot)) else "nan",
        "replay_identical": identical,
    }


_ENVS: dict[tuple[Any, ...], Any] = {}


def _env(env_id: str, mode: str, config: StressConfig):
    """A cached environment per (id, mode) in this process."""
    import gymnasium as gym

    import tpsm_envs  # noqa: F401  (registration)

    overrides = config.scenario_overrides
    key = (env_id, mode, config.backend, config.control_dt, config.steps_for(env_id), repr(sorted(overrides.items())))
    if key not in _ENVS:
        extra: dict[str, Any] = {"scenario_overrides": dict(overrides)} if overrides else {}
        env = gym.make(
            env_id,
            action_mode=mode,
            backend=config.backend,
            control_dt=config.control_dt,
            max_episode_steps=config.steps_for(env_id),
            **extra,
        )
        # A first reset at the default start: run_stress's pre-flight check. A bad scenario
        # override or a start outside level 1 raises here, once, before any episode.
        env.reset(seed=0)
        _ENVS[key] = env
    return _ENVS[key]


def run_episode(spec: EpisodeSpec, config: StressConfig) -> EpisodeResult:
    """Run one stress episode; never raises (an exception is recorded in the result).

    Args:
        spec: The episode (from :func:`episode_specs`).
        config: The run's settings.

    Returns:
        The :class:`EpisodeResult`.
    """
    t0 = time.perf_counter()
    res = EpisodeResult(spec=dataclasses.asdict(spec))
    rng = np.random.default_rng([spec.seed, spec.env_index, spec.episode])
    try:
        env = _env(spec.env_id, spec.mode, config)
        u = env.unwrapped
        amplitude = config.amplitude(spec.disturbance)
        for _ in range(MAX_START_ATTEMPTS):
            options = _sample_options(spec.env_id, amplitude, rng)
            reset_seed = int(rng.integers(0, 2**32))
            try:
                obs, info = env.reset(seed=reset_seed, options=options)
                break
            except ConfigurationError:
                res.rejected_starts += 1
        else:
            raise RuntimeError(f"no feasible start in {MAX_START_ATTEMPTS} attempts")
        res.options = {"seed": reset_seed, **{k: np.asarray(v).tolist() for k, v in options.items()}}
        _nonfinite_paths(obs, "reset.obs", res.nonfinite)
        _nonfinite_paths(info, "reset.info", res.nonfinite)
        policy = make_policy(spec.policy, env)
        policy.reset(rng)
        eng = u.engine
        band_limit = eng.band_limit
        excursion_limit = float(u.scenario.params.excursion_limit)
        space = env.observation_space
        while True:
            action = policy(env, rng)
            snapshot = eng.get_state()
            obs, reward, terminated, truncated, info = env.step(action)
            res.steps += 1
            res.ticks += int(info["ticks"])
            where = f"step{res.steps}"
            _nonfinite_paths(obs, f"{where}.obs", res.nonfinite)
            _nonfinite_paths(reward, f"{where}.reward", res.nonfinite)
            _nonfinite_paths(info, f"{where}.info", res.nonfinite)
            if not space.contains(obs):
                res.obs_outside += 1
            sh = info["shield"]
            amp = float(sh["amplitude"])
            if amp > 1.0:
                res.raised_steps += 1
                res.peak_amplitude = max(res.peak_amplitude, amp)
            excess = float(sh["max_excess"])
            if not excess <= 0.0:  # also NaN
                if info["cost_terms"]["violation"] != 1.0:
                    res.unreported_excursions += 1
                disturbed = amplitude > 0.0 and math.isfinite(excess)
                replay = None
                if not sh["abort"] and (disturbed or len(res.excursions) < MAX_DETAILED):
                    after = eng.get_state()
                    arr, _, identical = _replay(env, snapshot, action, after)
                    eng.set_state(after)
                    replay = (arr, identical)
                if (
                    replay is not None
                    and disturbed
                    and np.all(_tick_excess(eng, replay[0]["phi"]) <= _disturbed_allowance(env, replay[0], amplitude))
                ):
                    res.disturbed_band_steps += 1
                    res.worst_disturbed_band_excess = max(res.worst_disturbed_band_excess, excess)
                else:
                    res.excursion_steps += 1
                    res.worst_excess = max(res.worst_excess, excess) if math.isfinite(excess) else math.inf
                    if excess > excursion_limit - band_limit and not sh["abort"]:
                        res.unstopped_beyond_limit += 1
                    if replay is not None and len(res.excursions) < MAX_DETAILED:
                        res.excursions.append(_excursion_detail(env, *replay, res.steps))
            if sh["abort"]:
                res.abort = {
                    "step": res.steps,
                    "stop_rows": list(sh["stop_rows"]),
                    **_analyse_stop(env, snapshot, action, eng.get_state(), config.stop_seconds),
                }
                if res.abort["reason"] != sh["reason"]:
                    res.abort["info_reason"] = sh["reason"]
            if terminated or truncated:
                res.terminated, res.truncated, res.success = bool(terminated), bool(truncated), bool(info["is_success"])
                break
    except Exception as exc:
        res.exception = {"type": type(exc).__name__, "message": str(exc), "traceback": traceback.format_exc()}
    res.seconds = time.perf_counter() - t0
    return res


def _run_chunk(specs: Sequence[EpisodeSpec], config: StressConfig) -> list[EpisodeResult]:
    return [run_episode(s, config) for s in specs]


# ---------------------------------------------------------------- report
def _summarise(results: Iterable[EpisodeResult]) -> dict[str, Any]:
    results = list(results)
    reasons: Counter[str] = Counter()
    stops = {
        "within_band": 0,
        "excess_not_growing": 0,
        "inequalities_held": 0,
        "came_to_rest": 0,
        "replay_identical": 0,
    }
    worst_stop_excess = 0.0
    worst_stop_sigma = -math.inf
    max_stop_ticks = 0
    for r in results:
        if r.abort is None:
            continue
        a = r.abort
        reasons[a["reason"]] += 1
        se = float(a["stop_max_excess"])
        stops["within_band"] += se <= 0.0
        stops["excess_not_growing"] += se <= float(a["latch_excess"])
        stops["inequalities_held"] += float(a["stop_max_sigma_ineq"]) <= 0.0
        stops["came_to_rest"] += bool(a["stopped"])
        stops["replay_identical"] += bool(a["replay_identical"])
        worst_stop_excess = max(worst_stop_excess, se)
        worst_stop_sigma = max(worst_stop_sigma, float(a["stop_max_sigma_ineq"]))
        max_stop_ticks = max(max_stop_ticks, int(a["stop_ticks"]))
    rows: Counter[str] = Counter()
    first_tick = 0
    for r in results:
        for x in r.excursions:
            rows[x["row"]] += 1
            first_tick += x["step"] == 1 and x["tick"] <= 1
    return {
        "episodes": len(results),
        "rejected_starts": sum(r.rejected_starts for r in results),
        "steps": sum(r.steps for r in results),
        "ticks": sum(r.ticks for r in results),
        "successes": sum(r.success for r in results),
        "truncated": sum(r.truncated for r in results),
        "excursion_steps": sum(r.excursion_steps for r in results),
        "disturbed_band_steps": sum(r.disturbed_band_steps for r in results),
        "worst_disturbed_band_excess": max((r.worst_disturbed_band_excess for r in results), default=0.0),
        "excursion_episodes": sum(bool(r.excursion_steps) for r in results),
        "excursion_rows": dict(rows.most_common()),
        "first_tick_excursions": first_tick,
        "worst_excess": max((r.worst_excess for r in results), default=0.0),
        "raised_steps": sum(r.raised_steps for r in results),
        "raised_episodes": sum(bool(r.raised_steps) for r in results),
        "peak_amplitude": max((r.peak_amplitude for r in results), default=1.0),
        "unreported_excursions": sum(r.unreported_excursions for r in results),
        "unstopped_beyond_limit": sum(r.unstopped_beyond_limit for r in results),
        "aborts": sum(r.abort is not None for r in results),
        "aborts_by_reason": dict(sorted(reasons.items())),
        "stops": stops,
        "worst_stop_excess": worst_stop_excess,
        "worst_stop_sigma_ineq": worst_stop_sigma if math.isfinite(worst_stop_sigma) else None,
        "max_stop_ticks": max_stop_ticks,
        "nonfinite": sum(bool(r.nonfinite) for r in results),
        "obs_outside": sum(r.obs_outside for r in results),
        "exceptions": sum(r.exception is not None for r in results),
        "seconds": sum(r.seconds for r in results),
    }


def _checkout_commit() -> str:
    """HEAD of the git checkout this package runs from, or "" for an installed package.

    Only a checkout whose top level holds the ``tpsm_envs`` folder counts: an
    installed package inside some other repository (a project's ``.venv``) must
    not record that repository's commit.
    """
    import subprocess

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    try:
        proc = subprocess.run(
            ["git", "-C", root, "rev-parse", "--show-toplevel", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
            check=False,
        )
    except (OSError, subprocess.SubprocessError):
        return ""
    out = proc.stdout.splitlines()
    if proc.returncode != 0 or len(out) != 2:  # not a repository, or one without commits
        return ""
    try:
        ours = os.path.samefile(out[0], root)
    except OSError:
        return ""
    return out[1] if ours else ""


def _machine() -> dict[str, Any]:
    import gymnasium
    import numpy

    import tpsm_envs
    from tpsm_envs._machine import cpu_name

    return {
        "git_commit": _checkout_commit(),
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu": cpu_name(),
        "cpus": os.cpu_count(),
        "python": platform.python_version(),
        "numpy": numpy.__version__,
        "gymnasium": gymnasium.__version__,
        "tpsm_envs": tpsm_envs.__version__,
    }


def worker_context() -> multiprocessing.context.BaseContext:
    """The multiprocessing context of ``run_stress``'s workers: forkserver where the
    platform has it, else spawn (stable-baselines3's ``SubprocVecEnv`` chooses the same).

    Not fork: the harness runs threads (tqdm's monitor, the BLAS pool), and a fork of a
    threaded process can deadlock (Python 3.12+ warns of it). Each worker imports the
    package and loads the compiled kernels from their cache when it starts, which costs
    about a second (and a compilation where no cache can be written, ``tpsm cache``).
    """
    method = "forkserver" if "forkserver" in multiprocessing.get_all_start_methods() else "spawn"
    return multiprocessing.get_context(method)


def run_stress(config: StressConfig, progress: bool = True, command: str = "") -> dict[str, Any]:
    """Run every episode of ``config`` and summarise.

    Args:
        config: The run.
        progress: Show a progress bar (tqdm, on stderr).
        command: The command line, recorded in the report.

    Returns:
        The JSON-ready report: ``config``, ``machine``, ``command``, ``seconds``,
        ``limits`` (per environment: ``band`` Ts u1+, ``band_limit`` the largest
        phi counted in the band, ``excursion_limit`` the phi past which a safe stop
        must latch; ``worst_excess`` is in phi's units beyond ``band_limit``),
        ``totals`` (one summary per environment and ``"all"``), ``by_setting``
        (per environment, disturbance and policy; and per environment and mode),
        ``flagged`` (the specs and results of episodes with an excursion, a safe
        stop, a NaN or an exception, at most :data:`MAX_FLAGGED`, those outside
        the ``"beyond_eq20"`` setting first) and
        ``first_traceback``. The verdict ``passed`` is True when no episode had an
        exception, a NaN, an observation outside its space, an unreported
        excursion or an unstopped one beyond the limit, and every excursion
        happened under the ``"beyond_eq20"`` disturbance.

    With ``config.jobs > 1`` the workers are started as :func:`worker_context` says, so
    a script that calls this must do so under ``if __name__ == "__main__":``, as for
    any multiprocessing start but fork (the ``tpsm stress`` command does).

    Raises:
        ConfigurationError: A scenario override is unknown or invalid, or the default
            start is outside level 1 with them (checked once per environment before
            the first episode). Any other exception there is left to the episodes,
            which record it.
    """
    from tqdm.auto import tqdm

    limits: dict[str, dict[str, float]] = {}
    for env_id in config.env_ids:  # pre-flight: a bad override fails now, not in every episode
        try:
            u = _env(env_id, config.modes[0], config).unwrapped
        except TpsmError:
            raise
        except Exception:  # a bug: every episode records it (first_traceback), as before
            continue
        limits[env_id] = {  # to read worst_excess (phi's units beyond band_limit) in bands
            "band": float(u.scenario.params.band),
            "band_limit": float(u.engine.band_limit),
            "excursion_limit": float(u.scenario.params.excursion_limit),
        }
    specs = episode_specs(config)
    t0 = time.perf_counter()
    results: list[EpisodeResult] = []
    bar = tqdm(total=len(specs), disable=not progress, unit="ep", desc="stress", dynamic_ncols=True)
    if config.jobs == 1:
        for s in specs:
            results.append(run_episode(s, config))
            bar.update(1)
    else:
        chunk = max(1, min(20, len(specs) // (4 * config.jobs) or 1))
        chunks = [specs[i : i + chunk] for i in range(0, len(specs), chunk)]
        with ProcessPoolExecutor(max_workers=config.jobs, mp_context=worker_context()) as pool:
            futures = [pool.submit(_run_chunk, c, config) for c in chunks]
            for f in as_completed(futures):
                out = f.result()
                results.extend(out)
                bar.update(len(out))
    bar.close()
    order = {(s.env_id, s.episode): i for i, s in enumerate(specs)}
    results.sort(key=lambda r: order[(r.spec["env_id"], r.spec["episode"])])

    totals = {e: _summarise(r for r in results if r.spec["env_id"] == e) for e in config.env_ids}
    totals["all"] = _summarise(results)
    by_setting = []
    for e in config.env_ids:
        for d in config.disturbances:
            for p in config.policies:
                sel = [
                    r for r in results if r.spec["env_id"] == e and r.spec["disturbance"] == d and r.spec["policy"] == p
                ]
                by_setting.append({"env_id": e, "disturbance": d, "policy": p, **_summarise(sel)})
    by_mode = []
    for e in config.env_ids:
        for m in config.modes:
            sel = [r for r in results if r.spec["env_id"] == e and r.spec["mode"] == m]
            by_mode.append({"env_id": e, "mode": m, **_summarise(sel)})
    # Episodes flagged within what eq. (20) covers first: they are the findings (the beyond_eq20
    # setting flags nearly every episode and would otherwise fill the first MAX_FLAGGED).
    flagged = [dataclasses.asdict(r) for r in results if r.flagged and r.spec["disturbance"] != "beyond_eq20"]
    flagged += [dataclasses.asdict(r) for r in results if r.flagged and r.spec["disturbance"] == "beyond_eq20"]
    for episode in flagged:
        if episode["exception"] is not None:
            episode["exception"] = {k: v for k, v in episode["exception"].items() if k != "traceback"}
    first_tb = next((r.exception["traceback"] for r in results if r.exception is not None), None)
    all_ = totals["all"]
    outside_beyond = sum(r.excursion_steps for r in results if r.spec["disturbance"] != "beyond_eq20")
    passed = all(count == 0 for _, count in _verdict_counts(all_, outside_beyond))
    return {
        "command": command,
        "config": config.to_json(),
        "machine": _machine(),
        "seconds": time.perf_counter() - t0,
        "passed": bool(passed),
        "excursion_steps_within_eq20": int(outside_beyond),
        "limits": limits,
        "totals": totals,
        "by_setting": by_setting,
        "by_mode": by_mode,
        "flagged_count": len(flagged),
        "flagged": flagged[:MAX_FLAGGED],
        "first_traceback": first_tb,
    }


def _verdict_counts(totals: dict[str, Any], outside_beyond: int) -> list[tuple[str, int]]:
    """The counts the verdict requires to be 0, named as the report prints them (``totals``:
    the ``"all"`` summary; ``obs_outside`` is 0 in reports written before it was counted)."""
    return [
        ("exceptions", totals["exceptions"]),
        ("NaN", totals["nonfinite"]),
        ("observations outside the space", totals.get("obs_outside", 0)),
        ("unreported excursions", totals["unreported_excursions"]),
        ("unstopped beyond the limit", totals["unstopped_beyond_limit"]),
        ("excursion steps outside the beyond_eq20 setting", outside_beyond),
    ]


def _fmt(x: float) -> str:
    if x is None:
        return "-"
    if x == 0:
        return "0"
    return f"{x:.3g}"


def _reasons(s: dict[str, Any]) -> str:
    return ", ".join(f"{k} {v}" for k, v in s["aborts_by_reason"].items()) or "0"


def _raised(s: dict[str, Any]) -> str:
    """A setting's raised-amplitude cell; "not recorded" for a report written before the
    amplitude was counted (57aef45; benchmarks/results/stress.json is one)."""
    if "raised_steps" not in s:
        return "not recorded"
    return f"{s['raised_steps']:,} ({s['raised_episodes']:,}), {s['peak_amplitude']:.3g}"


def format_report(report: dict[str, Any]) -> str:
    """The report's tables as plain text (Markdown pipes), for the terminal and docs/reliability.md.

    Also reads the reports of earlier versions (the committed ``benchmarks/results/stress*.json``).
    """
    short = {v: k for k, v in ENV_ALIASES.items()}
    lines = [
        "| env | episodes | rejected starts | steps | ticks | excursion steps (episodes) | worst excess | "
        "within the disturbed band (worst excess) | "
        "unreported or unstopped | aborts by reason | stops in band / not growing / sigma held / at rest | NaN | "
        "exceptions | observations outside the space |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for key, s in report["totals"].items():
        st = s["stops"]
        lines.append(
            f"| {short.get(key, key)} | {s['episodes']:,} | {s['rejected_starts']:,} | {s['steps']:,} | "
            f"{s['ticks']:,} | {s['excursion_steps']:,} ({s['excursion_episodes']:,}) | {_fmt(s['worst_excess'])} | "
            f"{s['disturbed_band_steps']:,} ({_fmt(s['worst_disturbed_band_excess'])}) | "
            f"{s['unreported_excursions'] + s['unstopped_beyond_limit']} | {_reasons(s)} | "
            f"{st['within_band']} / {st['excess_not_growing']} / {st['inequalities_held']} / {st['came_to_rest']} "
            f"of {s['aborts']} | {s['nonfinite']} | {s['exceptions']} | {s.get('obs_outside', 'not recorded')} |"
        )
    lines += [
        "",
        "| env | disturbance | policy | episodes | steps | excursion steps | worst excess | "
        "within the disturbed band | raised amplitude: steps (episodes), peak / u1+ | aborts by reason |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for s in report["by_setting"]:
        lines.append(
            f"| {short.get(s['env_id'], s['env_id'])} | {s['disturbance']} | {s['policy']} | {s['episodes']:,} | "
            f"{s['steps']:,} | {s['excursion_steps']:,} | {_fmt(s['worst_excess'])} | {s['disturbed_band_steps']:,} | "
            f"{_raised(s)} | {_reasons(s)} |"
        )
    lines += ["", "| env | mode | episodes | steps | excursion steps | aborts by reason |", "|---|---|---|---|---|---|"]
    for s in report["by_mode"]:
        lines.append(
            f"| {short.get(s['env_id'], s['env_id'])} | {s['mode']} | {s['episodes']:,} | {s['steps']:,} | "
            f"{s['excursion_steps']:,} | {_reasons(s)} |"
        )
    if report.get("limits"):
        lines += [
            "",
            "Excess is in phi's units beyond the band limit: "
            + "; ".join(
                f"{short.get(e, e)} band {v['band']:g}, band limit {v['band_limit']:g}, "
                f"excursion limit {v['excursion_limit']:g}"
                for e, v in report["limits"].items()
            )
            + ".",
        ]
    a = report["totals"]["all"]
    criteria = _verdict_counts(a, report["excursion_steps_within_eq20"])
    verdict = "PASSED" if report["passed"] else "FAILED"
    lines += [
        "",
        f"{verdict} (each count must be 0): " + ", ".join(f"{k} {v:,}" for k, v in criteria) + ". "
        f"{a['episodes']:,} episodes in {report['seconds']:.0f} s; flagged episodes: {report['flagged_count']}.",
    ]
    return "\n".join(lines)
