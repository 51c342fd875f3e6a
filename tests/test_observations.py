"""The content of the observations: every named entry is the quantity it names.

Each entry of ``env.unwrapped.observation_names`` (and of the PettingZoo agents'
``observation_names`` and ``state_names``) is compared with the quantity its name
and the class docstring give, computed here from the engine state and the
scenario with the reference supervisor (``sup.context``, ``sup.level1.rows``,
``sup.tracking.coordination`` and ``path``), clipped to the documented bounds;
the environment's own ``_observe`` is not used.

The manuals sample ``e``, ``edot`` and ``phi`` at the last supervisor tick of a
step, i.e. at the state *before* that tick's integration. That state is found by
replaying the step on a reference engine loaded with the pre-step state: ``ticks
- 1`` ticks give the last tick's state, one more must land on the environment's
own state (checked). Short agent periods (4 ticks planar, 10 PUMA) keep it fast.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import pytest
from helpers import wrap

from tpsm_envs.engine import ReferenceEngine
from tpsm_envs.envs import ENV_IDS
from tpsm_envs.multiagent import bar_carry_v0
from tpsm_envs.multiagent.bar_carry_v0 import AGENTS, END_ERROR_LIMIT, coordination_offset
from tpsm_envs.supervisor import Command

PLANAR, PUMA = ENV_IDS
SCENARIO = {PLANAR: "planar", PUMA: "puma"}
ENV_ID = {name: env_id for env_id, name in SCENARIO.items()}
MODES = ("speed", "reference", "speed+reference")
#: The reference engine and the default one (compiled when available).
BACKENDS = ("reference", "auto")
DT = 0.002


@dataclass(frozen=True)
class Manual:
    """What the class docstrings document about one environment's observation."""

    s_end: float
    qdot_limit: float
    coordinates: tuple[str, ...]
    angles: tuple[str, ...]
    error_limit: tuple[float, float]  # position [m], angle [rad]


MANUAL = {
    PLANAR: Manual(2 * np.pi - 0.1, 20.0, ("x", "y", "theta"), ("theta",), (1.0, 0.5)),
    PUMA: Manual(10.0, 10.0, ("x", "y", "z", "alpha", "beta", "gamma"), ("alpha", "beta", "gamma"), (1.0, np.pi)),
}
EDOT_LIMIT = 5.0
PHI_LIMIT = 1.0
OBSTACLE_POSITION_LIMIT = 3.0
OBSTACLE_RADIUS_LIMIT = 2.0
#: Offsets at action 1 used here [m], [rad] (not the defaults: the mapping is checked with them).
MAX_OFFSET = {PLANAR: (0.1, 0.08), PUMA: (0.05, 0.04)}
#: Starts with a non-zero error in every coordinate kind (reachable and inside level 1).
INITIAL_ERROR = {PLANAR: (0.1, -0.1, 0.05), PUMA: (0.05, 0.0, -0.03, 0.0, 0.0, 0.1)}
#: A sphere near the path, moving (the obstacle entries are sampled at the end of the step).
PUMA_SPHERE = {"obstacle_center": (0.02, 0.93, 0.21), "obstacle_radius": 0.24}
PUMA_VELOCITY = (0.25, -0.5, 0.75)
#: Non-neutral actions (speed vote, then offsets), dyadic so float32 holds them exactly; the speed
#: ceilings stay above f_AR during these steps, which ramp f_AR up from rest.
ACTIONS = [
    [0.5, 0.5, -0.5, 0.75, -0.25, 0.5, -1.0],
    [1.0, 1.0, -1.0, -0.5, 0.5, -0.75, 0.25],
    [0.75, -0.25, 0.5, 1.0, -1.0, 0.25, 0.5],
    [0.5, 0.75, 0.25, -1.0, 0.75, 1.0, -0.5],
    [1.0, -1.0, 1.0, 0.5, 0.0, -0.5, 1.0],
    [0.25, 0.0, -0.75, -0.25, 1.0, 0.75, -0.75],
    [0.875, 0.625, 0.125, -0.875, -0.5, -1.0, 0.375],
    [0.5, -0.5, -0.25, 0.25, 0.25, 0.5, 0.0],
]
TOL = 1e-6  # float32 observation against float64 quantity: |obs - x| <= TOL (1 + |x|)


# ------------------------------------------------------------------ manual
def documented_bounds(env_id: str, name: str) -> tuple[float, float]:
    """The bounds of an entry, from the observation tables of the manuals."""
    man = MANUAL[env_id]
    if name.startswith(("sin(q", "cos(q")):
        return -1.0, 1.0
    if name.startswith("qdot"):
        return -man.qdot_limit, man.qdot_limit
    if name in ("s/s_end", "sdot/sdot_max", "f_ar"):
        return 0.0, 1.0
    if name.startswith("edot_"):
        return -EDOT_LIMIT, EDOT_LIMIT
    if name.startswith("e_end_") or ".e_end_" in name:
        return -END_ERROR_LIMIT, END_ERROR_LIMIT
    if name.startswith("e_"):
        lim = man.error_limit[name[2:] in man.angles]
        return -lim, lim
    if name.startswith("phi["):
        return -PHI_LIMIT, PHI_LIMIT
    if name == "obstacle_radius":
        return 0.0, OBSTACLE_RADIUS_LIMIT
    if name in ("obstacle_x", "obstacle_y", "obstacle_z"):
        return -OBSTACLE_POSITION_LIMIT, OBSTACLE_POSITION_LIMIT
    raise AssertionError(f"{env_id}: observation entry {name!r} is not in the manual")


def documented_command(env_id: str, mode: str, action) -> Command:
    """The command an action sets (Action Space tables): ``f_AR <= (a+1)/2``, offsets ``a * max_offset``."""
    a = np.asarray(action, dtype=float)
    pos, ang = MAX_OFFSET[env_id]
    man = MANUAL[env_id]
    speed = (a[0] + 1.0) / 2.0 if mode != "reference" else 1.0
    if mode == "speed":
        return Command(speed=speed)
    scale = np.array([ang if c in man.angles else pos for c in man.coordinates])
    return Command(speed=speed, offset=a[-len(scale) :] * scale)


def mode_action(env_id: str, mode: str, full) -> np.ndarray:
    """The entries of a (speed, offsets...) action that ``mode`` has."""
    k = len(MANUAL[env_id].coordinates)
    a = np.asarray(full[: 1 + k], dtype=np.float32)
    return {"speed": a[:1], "reference": a[1:], "speed+reference": a}[mode]


# ---------------------------------------------------- independent quantities
@dataclass(frozen=True)
class TickState:
    """The state a supervisor tick reads."""

    q: np.ndarray
    qdot: np.ndarray
    t: float
    s: float


def engine_state(eng) -> TickState:
    return TickState(eng.q, eng.qdot, eng.t, eng.s)


def last_tick_state(u, snapshot: dict, command: Command, ticks: int) -> TickState:
    """The state the last tick of a step read, by replay on a reference engine (checked against the env)."""
    twin = ReferenceEngine(u.scenario)
    twin.set_state(snapshot)
    twin.run(ticks - 1, command, until_stopped=True)
    last = engine_state(twin)
    twin.run(1, command, until_stopped=True)
    eng = u.engine
    np.testing.assert_allclose(twin.q, eng.q, rtol=0, atol=1e-9, err_msg="replay of the step: q")
    np.testing.assert_allclose(twin.qdot, eng.qdot, rtol=0, atol=1e-7, err_msg="replay of the step: qdot")
    assert twin.s == pytest.approx(eng.s, abs=1e-12) and twin.t == pytest.approx(eng.t, abs=1e-12)
    return last


def quantities(env_id: str, u, last: TickState, s_start: float, ticks: int) -> dict[str, float]:
    """Every documented observation quantity, unclipped, by name.

    ``sin``/``cos``/``qdot``, ``s``, ``f_AR``, the obstacle: the engine at the end of the step;
    ``sdot/sdot_max = ds / (dt sdot_max)`` over the step (0 after reset); ``e = v_ref(s) - v``
    (angles wrapped), ``edot = vdot_ref - J qdot`` with ``vdot_ref`` the first difference of
    ``v_ref(s)`` over the last tick, and every level-1 row's ``phi``: at the last tick's state.
    """
    eng, sc = u.engine, u.scenario
    sup = sc.supervisor
    man = MANUAL[env_id]
    ts = sc.sample_time
    out: dict[str, float] = {}
    q, qdot = eng.q, eng.qdot
    for j in range(q.size):
        out[f"sin(q{j + 1})"] = np.sin(q[j])
        out[f"cos(q{j + 1})"] = np.cos(q[j])
        out[f"qdot{j + 1}"] = qdot[j]
    out["s/s_end"] = eng.s / man.s_end
    out["sdot/sdot_max"] = (eng.s - s_start) / (ticks * ts * sup.config.sdot_max) if ticks else 0.0
    out["f_ar"] = eng.f_ar
    ctx = sup.context(last.q, last.qdot, last.t)
    v, jac = sup.tracking.coordination(ctx)
    path = sup.tracking.path
    v_ref = np.asarray(path(eng.s), dtype=float)
    e = v_ref - v
    edot = (v_ref - np.asarray(path(last.s), dtype=float)) / ts - jac @ last.qdot
    for i, c in enumerate(man.coordinates):
        out[f"e_{c}"] = wrap(e[i]) if c in man.angles else e[i]
        out[f"edot_{c}"] = edot[i]
    rows = sup.level1.rows(ctx)
    for name, phi in zip(sup.level1.row_names, rows.phi, strict=True):
        out[f"phi[{name}]"] = phi
    if env_id == PUMA:
        p = sc.params
        centre = np.asarray(p.obstacle_center) + eng.t * np.asarray(p.obstacle_velocity)
        out.update(zip(("obstacle_x", "obstacle_y", "obstacle_z"), centre, strict=True))
        out["obstacle_radius"] = p.R_so
    return {k: float(x) for k, x in out.items()}


def clipped(env_id: str, values: dict[str, float]) -> dict[str, float]:
    return {k: float(np.clip(x, *documented_bounds(env_id, k))) for k, x in values.items()}


def assert_entries(obs, names, expected: dict[str, float], what: str) -> None:
    """Every named entry equals its expected value (all names known, none left unchecked)."""
    assert len(names) == len(obs) == len(set(names)), what
    unknown = [nm for nm in names if nm not in expected]
    assert not unknown, f"{what}: no documented quantity for {unknown}"
    want = np.array([expected[nm] for nm in names])
    bad = np.abs(obs.astype(float) - want) > TOL * (1.0 + np.abs(want))
    if np.any(bad):
        lines = [f"{names[i]}: observed {obs[i]!r}, expected {want[i]!r}" for i in np.flatnonzero(bad)]
        raise AssertionError(f"{what}: " + "; ".join(lines))


def check_single(env_id: str, env, obs, last: TickState, s_start: float, ticks: int, what: str) -> dict:
    """Check a single-agent observation; returns the raw quantities."""
    u = env.unwrapped
    assert obs.dtype == np.float32 and obs in env.observation_space, what
    raw = quantities(env_id, u, last, s_start, ticks)
    observed_rows = [nm for nm in u.observation_names if nm.startswith("phi[")]
    task_rows = [f"phi[{r}]" for r in u.scenario.supervisor.level1.row_names if not r.startswith("joint_speed")]
    assert observed_rows == task_rows, f"{what}: the observed level-1 rows are the task's, in order"
    assert_entries(obs, u.observation_names, clipped(env_id, raw), what)
    return raw


def make(env_id: str, mode: str, backend: str, **kwargs):
    pos, ang = MAX_OFFSET[env_id]
    if env_id == PUMA:
        kwargs.setdefault("scenario_overrides", {"obstacle_velocity": PUMA_VELOCITY})
    return gym.make(
        env_id,
        action_mode=mode,
        backend=backend,
        control_dt=DT,
        max_offset_position=pos,
        max_offset_angle=ang,
        **kwargs,
    )


# ------------------------------------------------------------------- tests
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_observation_bounds_are_the_documented_ones(env_id):
    """Each named entry's bounds in ``observation_space`` are those of the manual's table."""
    env = make(env_id, "speed+reference", "reference")
    u = env.unwrapped
    low, high = env.observation_space.low, env.observation_space.high
    for i, name in enumerate(u.observation_names):
        lo, hi = documented_bounds(env_id, name)
        assert (low[i], high[i]) == (np.float32(lo), np.float32(hi)), name


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_single_agent_entries_are_the_named_quantities(env_id, mode, backend):
    """After reset and after each of 8 steps (f_AR ramping up from rest under non-neutral actions),
    every entry is its quantity: sin/cos q, qdot, s/s_end, ds/(dt sdot_max) over the step, f_AR,
    e = v_ref - v and edot = vdot_ref - J qdot and the task's level-1 phi of the last tick, the
    obstacle (PUMA, a moving sphere at the end of the step), clipped to the documented bounds."""
    options = dict(PUMA_SPHERE) if env_id == PUMA else {}
    env = make(env_id, mode, backend, initial_error=INITIAL_ERROR[env_id])
    u = env.unwrapped
    obs, info = env.reset(seed=0, options=options)
    s0 = u.engine.s
    raw = check_single(env_id, env, obs, engine_state(u.engine), s0, 0, "after reset")
    np.testing.assert_allclose(info["tracking_error"], INITIAL_ERROR[env_id], atol=1e-8)
    speed_gap, edot_max, qdot_max = 0.0, 0.0, 0.0
    for n, full in enumerate(ACTIONS):
        action = mode_action(env_id, mode, full)
        snapshot, s_start = u.engine.get_state(), u.engine.s
        obs, _, terminated, truncated, info = env.step(action)
        assert not (terminated or truncated or info["shield"]["abort"])
        ticks = info["ticks"]
        assert ticks == round(DT / u.scenario.sample_time)
        last = last_tick_state(u, snapshot, documented_command(env_id, mode, action), ticks)
        raw = check_single(env_id, env, obs, last, s_start, ticks, f"step {n + 1}")
        speed_gap = max(speed_gap, abs(raw["sdot/sdot_max"] - raw["f_ar"]))
        edot_max = max(edot_max, *(abs(raw[f"edot_{c}"]) for c in MANUAL[env_id].coordinates))
        qdot_max = max(qdot_max, float(np.max(np.abs(u.engine.qdot))))
    # The checks were not vacuous: the path was speeding up (the step's mean speed is not the
    # final f_AR), the joints and the error were moving.
    assert speed_gap > 5e-3 and 0.0 < raw["sdot/sdot_max"] < 1.0
    assert edot_max > 1e-2 and qdot_max > 1e-3


def test_puma_obstacle_entries_are_clipped():
    """A sphere far out (centre beyond 3 m, radius beyond 2 m) is observed at the documented bounds."""
    env = make(PUMA, "speed", "reference", scenario_overrides={"obstacle_velocity": (0.0, 0.0, 0.0)})
    u = env.unwrapped
    obs, _ = env.reset(options={"obstacle_center": (0.5, 7.0, -4.0), "obstacle_radius": 2.5})
    names = u.observation_names
    got = [obs[names.index(nm)] for nm in ("obstacle_x", "obstacle_y", "obstacle_z", "obstacle_radius")]
    assert got == [np.float32(0.5), 3.0, -3.0, 2.0]
    check_single(PUMA, env, obs, engine_state(u.engine), u.engine.s, 0, "after reset")


@pytest.mark.parametrize(("env_id", "angle"), [(PLANAR, "theta"), (PUMA, "gamma"), (PUMA, "alpha")])
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_path_error_angles_wrap_near_pi(env_id, angle, sign):
    """With a set-point offset of +-pi on an angle, the engine's error to the set point is near
    -+pi and wraps; the observed and reported error to the path are still ``wrap(v_ref - v)``,
    in [-pi, pi) and close to the start error (not 2 pi away, not clipped)."""
    man = MANUAL[env_id]
    i = man.coordinates.index(angle)
    e0 = np.zeros(len(man.coordinates))
    e0[i] = sign * 0.05
    env = gym.make(
        env_id,
        action_mode="reference",
        backend="reference",
        control_dt=DT,
        max_offset_position=0.05,
        max_offset_angle=np.pi,
        initial_error=e0,
    )
    u = env.unwrapped
    env.reset()
    action = np.zeros(len(e0), dtype=np.float32)
    action[i] = sign  # offset +-pi: e0 + offset is beyond +-pi
    snapshot, s_start = u.engine.get_state(), u.engine.s
    obs, _, _, _, info = env.step(action)
    ticks = info["ticks"]
    offset = np.zeros(len(e0))
    offset[i] = sign * np.pi
    last = last_tick_state(u, snapshot, Command(speed=1.0, offset=offset), ticks)
    err = info["tracking_error"][i]
    assert -np.pi <= err < np.pi and abs(err - e0[i]) < 0.01, err
    raw = check_single(env_id, env, obs, last, s_start, ticks, "after the step")
    assert err == pytest.approx(raw[f"e_{angle}"], abs=1e-9)
    assert abs(raw[f"e_{angle}"] + offset[i]) > np.pi  # the error to the set point did cross +-pi
    assert obs[u.observation_names.index(f"e_{angle}")] == pytest.approx(e0[i], abs=0.01)


# ----------------------------------------------------------- multi-agent
def bar_ends(scenario: str, v: np.ndarray, length: float) -> np.ndarray:
    """``m -+ (L/2) u`` of a coordination vector (planar u = (cos, sin) theta; PUMA u = the Z column
    of Rz(alpha) Ry(beta) Rx(gamma)), written here."""
    if scenario == "planar":
        mid, u = v[:2], np.array([np.cos(v[2]), np.sin(v[2])])
    else:
        a, b, g = v[3:6]
        mid = v[:3]
        u = np.array(
            [
                np.sin(a) * np.sin(g) + np.cos(a) * np.sin(b) * np.cos(g),
                -np.cos(a) * np.sin(g) + np.sin(a) * np.sin(b) * np.cos(g),
                np.cos(b) * np.cos(g),
            ]
        )
    return np.vstack([mid - 0.5 * length * u, mid + 0.5 * length * u])


def multiagent_expected(scenario: str, env, last: TickState, s_start: float, ticks: int) -> dict[str, float]:
    """Raw quantities of the state's entries: the single-agent ones plus ``robot_i.e_end_*``,
    ``p_i,ref(s) - p_i`` with ``p_i`` the end of the bar of the last tick's coordination vector."""
    u = env.single_agent_env
    env_id = ENV_ID[scenario]
    out = quantities(env_id, u, last, s_start, ticks)
    sup = u.scenario.supervisor
    v, _ = sup.tracking.coordination(sup.context(last.q, last.qdot, last.t))
    length = u.scenario.params.L_bar
    ref = bar_ends(scenario, np.asarray(sup.tracking.path(u.engine.s), dtype=float), length)
    err = ref - bar_ends(scenario, v, length)
    for i, agent in enumerate(AGENTS):
        for j, x in enumerate("xyz"[: err.shape[1]]):
            out[f"{agent}.e_end_{x}"] = float(err[i, j])
    return out


def check_multiagent(scenario: str, env, observations, infos, raw: dict[str, float], what: str) -> None:
    """The state by ``state_names`` and each agent's observation by its ``observation_names``."""
    env_id = ENV_ID[scenario]
    state = env.state()
    assert state.dtype == np.float32 and state in env.state_space, what
    want = clipped(env_id, raw)
    assert_entries(state, env.state_names, want, f"{what}, state")
    n = env.single_agent_env.n
    for i, agent in enumerate(AGENTS):
        obs = observations[agent]
        assert obs.dtype == np.float32 and obs in env.observation_space(agent), f"{what}, {agent}"
        names = env.observation_names(agent)
        d = len(infos[agent]["end_error"])
        own = {f"e_end_{x}": want[f"{agent}.e_end_{x}"] for x in "xyz"[:d]}
        joints = [int(m.group(1)) for nm in names if (m := re.fullmatch(r"(?:sin\(q|cos\(q|qdot)(\d+)\)?", nm))]
        assert joints == 3 * list(range(i * n // 2 + 1, (i + 1) * n // 2 + 1)), f"{what}, {agent}: its own joints"
        assert_entries(obs, names, {**want, **own}, f"{what}, {agent}")
        end = infos[agent]["end_error"]  # unclipped
        np.testing.assert_allclose(end, [raw[f"{agent}.e_end_{x}"] for x in "xyz"[: len(end)]], atol=1e-9)


def ma_make(scenario: str, backend: str, **kwargs):
    if scenario == "puma":
        kwargs.setdefault("scenario_overrides", {"obstacle_velocity": PUMA_VELOCITY})
    return bar_carry_v0.parallel_env(scenario, backend=backend, control_dt=DT, max_offset_position=0.1, **kwargs)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("scenario", ["planar", "puma"])
def test_multiagent_entries_are_the_named_quantities(scenario, backend):
    """After reset and 6 steps of non-neutral joint actions, every state entry and every entry of
    each agent's observation is its quantity (own joints, own end error, shared entries)."""
    env_id = ENV_ID[scenario]
    options = dict(PUMA_SPHERE) if scenario == "puma" else {}
    env = ma_make(scenario, backend, initial_error=INITIAL_ERROR[env_id])
    u = env.single_agent_env
    observations, infos = env.reset(seed=0, options=options)
    raw = multiagent_expected(scenario, env, engine_state(u.engine), u.engine.s, 0)
    check_multiagent(scenario, env, observations, infos, raw, "after reset")
    d = 2 if scenario == "planar" else 3
    length = u.scenario.params.L_bar
    for n, full in enumerate(ACTIONS[:6]):
        a0 = np.asarray(full[: 1 + d], dtype=np.float32)
        a1 = np.asarray(full[-1 - d :][::-1], dtype=np.float32)
        snapshot, s_start = u.engine.get_state(), u.engine.s
        v_ref = np.asarray(u.scenario.supervisor.tracking.path(s_start), dtype=float)
        offset = coordination_offset(scenario, v_ref, a0[1:] * 0.1, a1[1:] * 0.1, length)
        command = Command(speed=min(a0[0] + 1.0, a1[0] + 1.0) / 2.0, offset=offset)
        observations, _, terms, truncs, infos = env.step({AGENTS[0]: a0, AGENTS[1]: a1})
        assert not any(terms.values()) and not any(truncs.values())
        ticks = infos[AGENTS[0]]["ticks"]
        last = last_tick_state(u, snapshot, command, ticks)
        raw = multiagent_expected(scenario, env, last, s_start, ticks)
        check_multiagent(scenario, env, observations, infos, raw, f"step {n + 1}")
    assert abs(raw["sdot/sdot_max"] - raw["f_ar"]) > 5e-3  # mid-ramp


@pytest.mark.parametrize(
    ("scenario", "initial_error"), [("planar", (-1.1, 1.2, 0.0)), ("puma", (1.1, 0.0, 0.0, 0.0, 0.0, 0.0))]
)
def test_multiagent_end_error_entries_are_clipped(scenario, initial_error):
    """A start 1.1-1.2 m off the path: each agent's end error (unclipped in info) is beyond
    END_ERROR_LIMIT, its observation and state entries sit at +-END_ERROR_LIMIT, inside the spaces."""
    env = ma_make(scenario, "auto", initial_error=initial_error)
    u = env.single_agent_env
    observations, infos = env.reset(seed=0)
    d = 2 if scenario == "planar" else 3
    for step in range(3):
        state = env.state()
        assert state in env.state_space
        for agent in AGENTS:
            end = infos[agent]["end_error"]
            big = np.abs(end) > END_ERROR_LIMIT
            assert np.any(big), end
            names = env.observation_names(agent)
            idx = [names.index(f"e_end_{x}") for x in "xyz"[:d]]
            obs = observations[agent]
            assert obs in env.observation_space(agent)
            np.testing.assert_array_equal(obs[idx][big], np.sign(end[big]) * np.float32(END_ERROR_LIMIT))
            np.testing.assert_allclose(obs[idx], np.clip(end, -END_ERROR_LIMIT, END_ERROR_LIMIT), atol=1e-6)
            sidx = [env.state_names.index(f"{agent}.e_end_{x}") for x in "xyz"[:d]]
            np.testing.assert_array_equal(state[sidx], obs[idx])
        if step == 0:  # the reset observation, checked entry by entry
            raw = multiagent_expected(scenario, env, engine_state(u.engine), u.engine.s, 0)
            check_multiagent(scenario, env, observations, infos, raw, "after reset")
            assert max(abs(raw[f"{a}.e_end_{x}"]) for a in AGENTS for x in "xyz"[:d]) > END_ERROR_LIMIT
        observations, _, _, _, infos = env.step({a: np.zeros(1 + d, dtype=np.float32) for a in AGENTS})
