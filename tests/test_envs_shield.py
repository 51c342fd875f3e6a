"""The shield at the default agent period: the neutral action is the paper's controller,
and no action pushes level 1 beyond the chattering band (issue 4).

Quick versions run a few short episodes on both engines; the ``slow`` versions run
whole episodes and many more of them (on the fast engine, and one case on the reference).
"""

from __future__ import annotations

import pickle

import gymnasium as gym
import numpy as np
import pytest
from helpers import moved_starts, neutral, run_until_terminated

import tpsm_envs  # noqa: F401
from tpsm_envs import scenarios, simulate
from tpsm_envs.envs import ENV_IDS

PLANAR, PUMA = ENV_IDS
BACKEND = "reference"
#: The quick shield tests run on both engines: the fast one (the default users get) has its own safe stop.
ENGINES = ("reference", "fast")
SCENARIO = {PLANAR: "planar", PUMA: "puma"}
MODES = ("speed", "reference", "speed+reference")


def intervention_fraction(tr, rows: slice) -> float:
    return float(np.mean(np.any(tr.active[rows][:, ~tr.equality], axis=1)))


# ------------------------------------------------ neutral = paper controller
@pytest.mark.parametrize(("env_id", "steps"), [(PLANAR, 25), (PUMA, 8)])
def test_neutral_action_reproduces_simulate_in_every_mode(env_id, steps):
    sc = scenarios.make(SCENARIO[env_id])
    ticks = gym.spec(env_id).make(backend=BACKEND).unwrapped.ticks_per_step
    assert ticks * sc.sample_time == pytest.approx(0.02, rel=1e-12)  # control_dt divides into whole ticks
    tr = simulate(sc, duration=(steps * ticks + 1) * sc.sample_time, engine=BACKEND)
    assert len(tr) == steps * ticks + 1
    for mode in MODES:
        env = gym.make(env_id, action_mode=mode, backend=BACKEND)
        u = env.unwrapped
        _, info = env.reset(seed=0)
        np.testing.assert_array_equal(u.engine.q, tr.q[0])
        for i in range(steps):
            _, _reward, terminated, truncated, info = env.step(neutral(env))
            last = (i + 1) * ticks - 1  # the step's last tick
            assert info["ticks"] == ticks and not terminated and not truncated
            assert info["s"] == tr.s[last] and info["shield"]["f_ar"] == tr.f_ar[last]
            np.testing.assert_array_equal(info["shield"]["phi"][: tr.phi.shape[1]], tr.phi[last])
            assert np.all(info["shield"]["phi"][tr.phi.shape[1] :] < 0)  # the env's joint-speed rows never engage
            np.testing.assert_array_equal(info["tracking_error"], tr.e[last])
            rows = slice(i * ticks, (i + 1) * ticks)
            assert info["cost_terms"]["intervention"] == pytest.approx(intervention_fraction(tr, rows), abs=1e-15)
            assert info["shield"]["max_excess"] == 0.0 and info["cost_terms"]["violation"] == 0.0
        # Same state as the run of simulate() after the same ticks: bit for bit.
        np.testing.assert_array_equal(u.engine.q, tr.q[steps * ticks])
        np.testing.assert_array_equal(u.engine.qdot, tr.qdot[steps * ticks])


def test_neutral_planar_metrics_of_the_paper_short_horizon():
    """Section 7.4: e(0) = (-0.1, -0.2, 0) is removed by t ~ 0.35 s; level 1 holds."""
    env = gym.make(PLANAR, backend=BACKEND)
    _, info = env.reset()
    np.testing.assert_allclose(info["tracking_error"], [-0.1, -0.2, 0.0], atol=1e-4)
    for _ in range(20):
        _, _, _, _, info = env.step(neutral(env))
        assert info["shield"]["max_excess"] == 0.0
        assert info["shield"]["max_abs_sigma_eq"] <= 0.005  # the bar length, within Ts u1+ (eq. 41)
    assert info["t"] == pytest.approx(0.4)
    assert np.max(np.abs(info["tracking_error"][:2])) < 0.01
    assert info["shield"]["f_ar"] == 1.0


def test_neutral_puma_metrics_of_the_paper_short_horizon():
    """Section 8.4: no tracking error at first, f_AR ~ 1, |phi_eq| <= Ts u1+ = 2e-3, |sigma_eq| ~ 1e-3."""
    env = gym.make(PUMA, backend=BACKEND)
    _, info = env.reset()
    np.testing.assert_allclose(info["tracking_error"], 0.0, atol=1e-3)
    band_limit = env.unwrapped.engine.band_limit
    for _ in range(8):
        _, _, _, _, info = env.step(neutral(env))
        sh = info["shield"]
        assert sh["max_excess"] == 0.0 and np.max(np.abs(sh["phi"][:6])) <= band_limit
        assert sh["max_abs_sigma_eq"] < 1e-3 and sh["active"] == ()
        assert np.max(np.abs(info["tracking_error"])) < 0.01
    assert info["shield"]["f_ar"] == 1.0 and info["progress"] > 0.01


#: The whole PUMA episode (50,125 ticks, twice) takes ~2 min on the reference engine; the fast
#: engine runs it in seconds and is held to the reference tick by tick in test_fast.py, while the
#: planar episode keeps the reference engine's environment path covered end to end.
FULL_EPISODE_BACKEND = {PLANAR: BACKEND, PUMA: "fast"}


@pytest.mark.slow
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_neutral_full_episode_is_the_paper_run(env_id):
    backend = FULL_EPISODE_BACKEND[env_id]
    sc = scenarios.make(SCENARIO[env_id])
    tr = simulate(sc, engine=backend)
    env = gym.make(env_id, action_mode="speed+reference", backend=backend)
    env.reset()
    total_cost = 0.0
    while True:
        _, _, terminated, truncated, info = env.step(neutral(env))
        assert info["shield"]["max_excess"] == 0.0
        total_cost += info["cost"]
        if terminated or truncated:
            break
    assert terminated and info["is_success"] and not info["shield"]["abort"]
    assert info["t"] == pytest.approx(tr.t_end, abs=1e-9)
    assert total_cost > 0  # the path pushes into level 1 (Figs. 5, 9): the shield intervenes


def test_neutral_planar_episodes_finish_from_round_off_moved_starts():
    """The planar run's last phase follows round-off (docs/reproduction.md). With the
    joint-speed limits, several of these 24 starts (moved by up to 1e-7 rad) used to end in a
    ``level1_infeasible`` safe stop at ~5.14 s: dependent rows entering together (x_max[5]
    with the speed rows of the joints it moves), which level 1 now adds one at a time
    (``SupervisorConfig.switching``). Every one finishes the path without a stop, within a
    band of the band. (Over 2,000 such starts with these limits, eq. 27 as written left the
    band by up to 12.6 bands and stopped 4 of them; with the amplitude ceiling, at most
    0.33 band and none: docs/reproduction.md, benchmarks/results/roundoff.json.)"""
    ends = []
    for start in moved_starts(scenarios.params_for("planar").q0, 24, seed=21):
        env = gym.make(PLANAR, action_mode="speed", scenario_overrides={"q0": start})
        env.reset(seed=0)
        infos, terminated, _ = run_until_terminated(env, 400)
        info = infos[-1]
        ends.append((info["t"], info["shield"]["reason"]))
        assert terminated and info["is_success"] and not info["shield"]["abort"], ends[-1]
        assert max(i["shield"]["max_excess"] for i in infos) < scenarios.params_for("planar").band
    assert all(6.2 < t < 6.3 for t, _ in ends)


# ---------------------------------------------- random and bang-bang actions
def _run_episodes(env, policy, episodes: int, steps: int, seed: int) -> list[dict]:
    """The infos of every step of ``episodes`` episodes of at most ``steps`` steps."""
    rng = np.random.default_rng(seed)
    env.action_space.seed(seed)
    infos = []
    for ep in range(episodes):
        env.reset(seed=seed + ep)
        for _ in range(steps):
            obs, reward, terminated, truncated, info = env.step(policy(env, rng))
            assert obs in env.observation_space and np.isfinite(reward)
            infos.append(info)
            if terminated or truncated:
                break
    return infos


def random_policy(env, rng):
    return env.action_space.sample()


def bang_bang_policy(env, rng):
    return rng.choice([-1.0, 1.0], size=env.action_space.shape).astype(np.float32)


def _assert_within_band(infos: list[dict]) -> None:
    for info in infos:
        sh = info["shield"]
        assert sh["max_excess"] == 0.0, sh
        assert not sh["abort"], sh["reason"]
        assert info["cost_terms"]["violation"] == 0.0
        assert info["cost"] == info["cost_terms"]["intervention"] == sh["intervention"]
        assert 0.0 <= info["cost"] <= 1.0
    assert any(i["cost"] > 0 for i in infos)  # the shield was exercised, not idle


#: Settings that bring level 1 into play within a few steps: the PUMA sphere sits right under the bar.
NEAR_PUMA = {"obstacle_center": (0.51, 1.11, 0.03), "obstacle_radius": 0.2, "control_dt": 0.01}


@pytest.fixture(scope="module", params=ENGINES)
def planar_mid_path(request):
    """The planar task after 1.5 s of the paper's controller: arms stretched, the bar-angle row in play."""
    env = gym.make(PLANAR, backend=request.param)
    env.reset()
    for _ in range(75):
        env.step(neutral(env))
    return pickle.dumps(env)


def _continue(snapshot: bytes, policy, steps: int, seed: int) -> list[dict]:
    env = pickle.loads(snapshot)
    env.action_space.seed(seed)
    rng = np.random.default_rng(seed)
    infos = []
    for _ in range(steps):
        _, _, terminated, truncated, info = env.step(policy(env, rng))
        infos.append(info)
        if terminated or truncated:
            break
    return infos


@pytest.mark.parametrize("backend", ENGINES)
def test_random_actions_never_leave_the_band_puma(backend):
    env = gym.make(PUMA, backend=backend, **NEAR_PUMA)
    _assert_within_band(_run_episodes(env, random_policy, episodes=2, steps=40, seed=1))


@pytest.mark.parametrize("backend", ENGINES)
def test_bang_bang_actions_never_leave_the_band_puma(backend):
    env = gym.make(PUMA, backend=backend, max_offset_position=0.3, max_offset_angle=0.3, **NEAR_PUMA)
    _assert_within_band(_run_episodes(env, bang_bang_policy, episodes=2, steps=12, seed=1))


def test_random_actions_never_leave_the_band_planar(planar_mid_path):
    _assert_within_band(_continue(planar_mid_path, random_policy, steps=40, seed=2))


def test_bang_bang_actions_never_leave_the_band_planar(planar_mid_path):
    _assert_within_band(_continue(planar_mid_path, bang_bang_policy, steps=40, seed=0))


@pytest.mark.parametrize("backend", ENGINES)
def test_an_excursion_is_reported_as_cost_and_safe_stop(backend):
    """When level 1 does leave the band, info says so: cost, excess, abort, reason.

    A joint disturbance of 200 rad/s^2 is far beyond what eq. (20) lets u1+ = 10 dominate.
    """
    env = gym.make(PLANAR, backend=backend)
    env.reset(seed=0, options={"disturbance_amplitude": 200.0})
    infos, terminated, _ = run_until_terminated(env, 100)
    bad = [i for i in infos if i["shield"]["max_excess"] > 0]
    assert bad
    for info in bad:
        assert info["cost_terms"]["violation"] == 1.0 and info["cost"] >= 1.0
    last = infos[-1]
    assert terminated and last["shield"]["abort"] and last["shield"]["reason"] == "excursion"
    assert last["cost_terms"]["violation"] == 1.0 and not last["is_success"]


#: The many-episode runs: every mode and policy on the fast engine (the default users
#: get), ten times the episodes; one case on the reference engine (its ticks cost
#: ~200x more; the quick tests above run both engines on every policy).
MANY_EPISODES = [
    *(("fast", mode, policy, 10) for mode in MODES for policy in (random_policy, bang_bang_policy)),
    ("reference", "speed+reference", bang_bang_policy, 1),
]


@pytest.mark.slow
@pytest.mark.parametrize("backend, mode, policy, scale", MANY_EPISODES)
def test_many_random_and_bang_bang_episodes_never_leave_the_band_puma(backend, mode, policy, scale):
    if mode == "speed":  # only the path speed: the sphere moved 0.15 m towards the bar, reached at s ~ 0.5
        env = gym.make(PUMA, backend=backend, action_mode=mode, control_dt=0.01, obstacle_center=(0.15, 0.95, 0.2))
        infos = _run_episodes(env, policy, episodes=3 * scale, steps=200, seed=100)
    else:
        env = gym.make(PUMA, backend=backend, action_mode=mode, **NEAR_PUMA)
        infos = _run_episodes(env, policy, episodes=8 * scale, steps=50, seed=100)
    _assert_within_band(infos)
