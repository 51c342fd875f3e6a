"""Shared test helpers: central finite differences and a tiny closed loop.

Every expected value in the tests comes from the paper, from NOTES, from an
independent formula or from these finite differences, never from the code
under test.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

#: Step of the central differences.
FD_STEP = 1e-6
#: Relative tolerance of an analytic derivative against its central difference.
FD_RTOL = 1e-6


def wrap(a):
    """Angles into [-pi, pi), written independently of the library."""
    return np.arctan2(np.sin(a), np.cos(a))


def fd_jacobian(
    f: Callable[[NDArray[np.float64]], NDArray[np.float64]],
    x: NDArray[np.float64],
    h: float = FD_STEP,
    angular: NDArray[np.bool_] | None = None,
) -> NDArray[np.float64]:
    """Central-difference Jacobian ``d f / d x``, shape ``f(x).shape + (x.size,)``.

    Args:
        f: The function; its output may have any shape.
        x: The point, shape (n,).
        h: Step.
        angular: Mask over the flattened output of entries that are angles:
            their differences are wrapped, so a jump of 2 pi between
            ``f(x + h)`` and ``f(x - h)`` does not count as a derivative.
    """
    x = np.asarray(x, dtype=float)
    f0 = np.asarray(f(x), dtype=float)
    cols = []
    for j in range(x.size):
        dx = np.zeros_like(x)
        dx[j] = h
        diff = (np.asarray(f(x + dx), dtype=float) - np.asarray(f(x - dx), dtype=float)).ravel()
        if angular is not None:
            mask = np.asarray(angular, dtype=bool).ravel()
            diff = np.where(mask, wrap(diff), diff)
        cols.append(diff.reshape(f0.shape) / (2.0 * h))
    return np.stack(cols, axis=-1)


def fd_derivative(f: Callable[[float], NDArray[np.float64]], t: float, h: float = FD_STEP, angular=None):
    """Central difference of ``f`` over a scalar, shape ``f(t).shape``."""
    diff = np.asarray(f(t + h), dtype=float) - np.asarray(f(t - h), dtype=float)
    if angular is not None:
        diff = np.where(np.asarray(angular, dtype=bool), wrap(diff), diff)
    return diff / (2.0 * h)


def assert_derivative_close(analytic, numeric, rtol: float = FD_RTOL, what: str = "") -> None:
    """``|analytic - numeric| <= rtol * max(1, |numeric|)`` entrywise.

    The floor of 1 makes the tolerance absolute for small entries (a relative
    test on an entry that is zero would only measure round-off).
    """
    analytic = np.asarray(analytic, dtype=float)
    numeric = np.asarray(numeric, dtype=float)
    assert analytic.shape == numeric.shape, f"{what}: shape {analytic.shape} != {numeric.shape}"
    scale = max(1.0, float(np.max(np.abs(numeric))))
    err = float(np.max(np.abs(analytic - numeric)))
    assert err <= rtol * scale, f"{what}: max error {err:.3e} > {rtol:.1e} * {scale:.3g}"


@dataclass
class SimpleContext:
    """The minimal context of :class:`tpsm_envs.supervisor.Context`."""

    q: NDArray[np.float64]
    qdot: NDArray[np.float64]
    t: float


def simple_context(q, qdot, t) -> SimpleContext:
    return SimpleContext(np.asarray(q, dtype=float), np.asarray(qdot, dtype=float), float(t))


@dataclass(frozen=True)
class ConstantPath:
    """``v_ref(s) = target`` for every s (a set point)."""

    target: tuple[float, ...]
    s_end: float = 1e9

    def __call__(self, s: float) -> NDArray[np.float64]:
        return np.asarray(self.target, dtype=float)


@dataclass(frozen=True)
class RampPath:
    """``v_ref(s) = s * direction`` for s in [0, s_end]."""

    direction: tuple[float, ...]
    s_end: float

    def __call__(self, s: float) -> NDArray[np.float64]:
        if not 0.0 <= s <= self.s_end:
            raise AssertionError(f"path evaluated outside [0, s_end]: s = {s}")
        return s * np.asarray(self.direction, dtype=float)


def identity_coordination(ctx):
    """``v = q``, ``J_pq = I``: level 2 drives every joint to its set point."""
    return ctx.q.copy(), np.eye(ctx.q.size)


def moved_starts(q0, count: int, seed: int, spread: float = 1e-7) -> list[tuple[float, ...]]:
    """``count`` starts ``q0 + U(-spread, spread)`` per joint [rad] (round-off-sized moves), seeded."""
    q0 = np.asarray(q0, dtype=float)
    rng = np.random.default_rng(seed)
    return [tuple(q0 + rng.uniform(-spread, spread, q0.size)) for _ in range(count)]


def double_integrator_step(q, qdot, qddot, ts):
    """Exact zero-order-hold step of ``qddot = u`` (written here, not imported)."""
    return q + ts * qdot + 0.5 * ts * ts * qddot, qdot + ts * qddot


def run_closed_loop(
    supervisor, q0, qdot0, ticks: int, check: bool = True, command=None, disturbance=0.0, **state_kwargs
):
    """Run ``ticks`` supervisor ticks on the double integrator (plus a constant joint
    acceleration ``disturbance`` [rad/s^2], eq. 5; default none).

    Returns:
        A dict of arrays: ``t`` (T,), ``q``, ``qdot``, ``qddot`` (T, n), ``phi``,
        ``sigma``, ``active`` (T, m), ``e``, ``edot`` (T, k), ``f_ar``, ``u_ar``,
        ``s``, ``sdot``, ``level1_residual``, ``amplitude`` (T,),
        ``reason`` (list of str), ``aborted`` (T,), and ``state`` (the final
        supervisor state). Row k is the state at the start of tick k and what
        tick k computed from it.
    """
    from tpsm_envs.supervisor import Command

    command = Command() if command is None else command
    q = np.asarray(q0, dtype=float).copy()
    qdot = np.asarray(qdot0, dtype=float).copy()
    ts = supervisor.config.sample_time
    state = supervisor.initial_state(q, qdot, check=check, **state_kwargs)
    keys = ("t", "q", "qdot", "qddot", "phi", "sigma", "active", "e", "edot", "f_ar", "u_ar", "s", "sdot")
    rec = {k: [] for k in (*keys, "level1_residual", "amplitude")}
    rec["reason"], rec["aborted"] = [], []
    for _ in range(ticks):
        t = state.t
        info = supervisor.tick(state, q, qdot, command)
        for key, val in (
            ("t", t),
            ("q", q),
            ("qdot", qdot),
            ("qddot", info.qddot),
            ("phi", info.phi),
            ("sigma", info.sigma),
            ("active", info.active),
            ("e", info.e),
            ("edot", info.edot),
            ("level1_residual", info.level1_residual),
            ("amplitude", info.amplitude),
            ("f_ar", info.f_ar),
            ("u_ar", info.u_ar),
            ("s", info.s),
            ("sdot", info.sdot),
        ):
            rec[key].append(np.array(val, copy=True))
        rec["reason"].append(info.reason)
        rec["aborted"].append(info.aborted)
        q, qdot = double_integrator_step(q, qdot, info.qddot + disturbance, ts)
    out = {k: np.array(v) for k, v in rec.items() if k != "reason"}
    out["reason"] = rec["reason"]
    out["state"] = state
    out["q_final"], out["qdot_final"] = q, qdot
    return out


#: The small hand-built systems' sample time Ts [s], level-1 amplitude u1+ and approach
#: time K [s] (Section 7.3's Ts, u1+ and K_1,i), and the band Ts u1+ of eq. (41).
TS, U_PLUS, K = 5e-4, 10.0, 0.1
BAND = TS * U_PLUS


def small_supervisor(
    constraints,
    path,
    n: int,
    u_plus: float = U_PLUS,
    sample_time: float = TS,
    kp: float = 25.0,
    kv: float = 10.0,
    k3: float = 1.0,
    weights=None,
    tracking_kwargs: dict | None = None,
    **config,
):
    """A supervisor on ``n`` free joints (double integrators) with ``v = q``.

    Level 1: the given constraints with ``u_plus``; level 2: tracking of
    ``path`` by ``v = q``; level 3: joint damping ``k3``.
    """
    from tpsm_envs.supervisor import JointDamping, SlidingModeTask, Supervisor, SupervisorConfig, TrackingTask

    level1 = SlidingModeTask(constraints, u_plus)
    tracking = TrackingTask(
        identity_coordination, path, np.ones(n) if weights is None else weights, kp, kv, **(tracking_kwargs or {})
    )
    cfg = SupervisorConfig(sample_time=sample_time, **config)
    return Supervisor(simple_context, level1, tracking, [JointDamping(k3)], cfg)


def wall(limit: float = 0.5, approach_time: float = K):
    """The wall ``q_0 <= limit`` of the hand-built two-joint system (a JointPositionLimits row)."""
    from tpsm_envs.supervisor import JointPositionLimits

    return JointPositionLimits([0], lower=[-10.0], upper=[limit], approach_time=approach_time, name="wall")


def wall_system(constraints=None, path=None, u_plus: float = U_PLUS, sample_time: float = TS, **config):
    """Two free joints, ``v = q``, the :func:`wall` at 0.5 unless ``constraints`` are given,
    a ramp to (1, 0.5) over s in [0, 1] unless ``path`` is: the path runs into the wall."""
    return small_supervisor(
        [wall()] if constraints is None else constraints,
        RampPath((1.0, 0.5), s_end=1.0) if path is None else path,
        n=2,
        u_plus=u_plus,
        sample_time=sample_time,
        **config,
    )


def wall_scenario(sup=None, name: str = "mine"):
    """A hand-built Scenario of ``sup`` (default :func:`wall_system`), at rest at q = 0;
    only the reference engine runs it."""
    from tpsm_envs.scenarios.base import Scenario

    sup = wall_system() if sup is None else sup
    return Scenario(name, None, sup, np.zeros(2), np.zeros(2), (slice(0, 2),))


# --------------------------------------------------------------- environments
def neutral(env) -> NDArray[np.float32]:
    """The all-neutral action of a single-agent environment: full speed (when the action has a
    speed entry) and zero offsets, i.e. the paper's controller."""
    u = env.unwrapped
    a = np.zeros(u.action_space.shape, dtype=np.float32)
    if u.action_mode != "reference":
        a[0] = 1.0
    return a


def run_until_terminated(env, steps: int, policy: Callable = neutral) -> tuple[list[dict], bool, bool]:
    """Step ``policy(env)`` at most ``steps`` times, until the episode ends.

    Every observation and reward must be finite and every step beyond the band reported
    (``violation = 1``). Returns the step infos, ``terminated`` and ``truncated``.
    """
    infos, terminated, truncated = [], False, False
    for _ in range(steps):
        obs, reward, terminated, truncated, info = env.step(policy(env))
        assert np.all(np.isfinite(obs)) and np.isfinite(reward)
        if info["shield"]["max_excess"] > 0:
            assert info["cost_terms"]["violation"] == 1.0
        infos.append(info)
        if terminated or truncated:
            break
    return infos, terminated, truncated


# ------------------------------------------------------------ report checks
def passing_planar(band: float = 0.01) -> dict:
    """Metrics of a 3R run that meet every report check (tpsm_envs.reproduce.checks), with
    the chattering band ``band``; tests change one entry to fail one check."""
    return {
        "scenario": "planar",
        "band": band,
        "max_phi_ineq": 0.0,
        "max_sigma_ineq": 0.0,
        "reason": "",
        "aborted": False,
        "max_abs_qdot": [5.0, 5.0],
        "e0": [-0.1, -0.2, 0.0],
        "max_abs_phi_eq": band,
        "max_abs_sigma_eq": band,
        "t_end": 9.7,
        "frac_f_ar_below_1": 0.6,
        "max_active_inequalities": 3,
        "max_active_level1": 5,
        "active_intervals": {},
        "events": {
            "error_at_0.35": 0.005,
            "error_at_1.0": 0.2,
            "error_at_2.5": 0.005,
            "error_at_3.7": 0.2,
            "y_limit_both_end_effectors": 5.45,
            "x_limit": 6.9,
            "x_limit_any_link_end": 6.8,
            "x_limit_and_bar_angle": 8.0,
            "x_limit_and_bar_angle_last": 8.7,
            "x_limit_and_bar_angle_nearest_8.7": 8.7,
            "bar_angle_longest_interval": [7.0, 9.0],
        },
    }


# ------------------------------------------------------------ baselines
#: Environment options of the baselines tests: a 2 ms control step (planar: 4 ticks a step).
FAST_ENV = {"control_dt": 0.002}


def small_env(name: str = "planar", mode: str = "speed", steps: int = 10, **env_kwargs):
    """A baselines environment (``baselines.common.make_env``) with :data:`FAST_ENV`'s
    control step, ``steps`` steps an episode and ``env_kwargs`` on top."""
    from baselines.common import make_env

    return make_env(name, action_mode=mode, max_episode_steps=steps, env_kwargs={**FAST_ENV, **env_kwargs})


def add_note(error: BaseException, note: str) -> None:
    """``error.add_note(note)`` (Python >= 3.11); on 3.10, the ``__notes__`` list it appends to."""
    if hasattr(error, "add_note"):
        error.add_note(note)
    else:  # in place, as add_note does: a copy that shares the list must show it
        error.__dict__.setdefault("__notes__", []).append(note)
