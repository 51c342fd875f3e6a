"""The stress harness, the reference engine and the shared-policy adapter, where a mutation audit found gaps.

Pinned (each of these could be changed without an earlier test failing):

* :mod:`tpsm_envs.stress`:

  * :class:`~tpsm_envs.stress.StressConfig` refuses zero episodes, a zero step limit and an
    empty list of modes, and takes per-environment step limits by id or alias; the episodes
    go round robin over the combinations, each env with its own ``env_index``, and reproduce
    the specs of the committed ``benchmarks/results/stress.json``;
  * the sampled starts stay in the ranges of docs/reliability.md, at the documented rates, and
    carry the setting's disturbance amplitude;
  * the ``random`` policy is uniform in ``[-1, 1]``, ``bang_bang`` holds a vertex for 1-25
    steps and starts afresh on ``reset``; ``adversarial`` drives at full speed and offsets the
    set point along ``(J_pq^+)^T L_g phi_i`` of the row with the largest ``phi`` (a random row
    in 20 % of the calls), scaled to a largest entry of 1; an unknown policy is refused;
  * NaN and inf are found at any depth of the infos, and their paths named;
  * an episode counts its supervisor ticks, its rejected starts and its raised-amplitude
    steps, ends at the step limit, and runs on the backend and agent period asked;
  * excess beyond the band counts ``|phi|`` of the equality rows, and NaN as inf; at most
    MAX_DETAILED excursions are detailed (disturbed or not), each against a replay written here
    (``ticks_beyond`` counts ticks, not rows); ``worst_excess`` is the largest; an excess past
    the excursion limit without a stop is counted;
  * the documented defaults: ``d_c`` amplitudes 1 and 30 rad/s^2, a brake of at most 2 s;
  * a safe stop's ``latch_tick``, ``latch_row``, ``latch_excess``, ``stop_max_excess`` and
    ``stop_ticks`` against a replay written here, ``stop_max_excess`` over the ticks after the
    latch only (a hand-made replay), and the brake stops at ``stop_seconds``;
  * the report (episodes replaced by fakes): episodes in spec order whatever order the worker
    processes finish in, the verdict's every condition, the counts
    per setting and per mode, the stop counts at their boundaries, the flagged episodes
    outside ``beyond_eq20`` first and without tracebacks, strict JSON, and ``format_report``'s
    verdict and columns;
  * real episodes in two worker processes (forkserver or spawn, not fork) report what one process does.

* :mod:`tpsm_envs.engine` (reference engine): every :class:`~tpsm_envs.engine.StepSummary` field
  against the recorded ticks (the wall system of tests/helpers.py and the planar task with its
  equality row), recorded ``qddot`` the integrated one; a run of no ticks; a recorder filled by two
  runs and refused when full; ``nbytes``; state copies independent both ways; ``excess`` never
  negative and ``|phi|`` of equalities; start and ``ticks`` checks; the path end and a latched stop
  end the run and leave the next empty (at rest) or braking; ``advance`` passes ``until_stopped``;
  a NaN in the state summarised like the fast engine.
* :mod:`tpsm_envs.multiagent.shared_policy` (on a toy parallel environment): seeds and options
  reach the next reset only, reset infos per agent, the sub-environment layout, terminal
  observations and ``TimeLimit.truncated``, ``step_wait`` without ``step_async``, attributes and
  methods per copy with ``indices``, images per copy, the observation bounds of the ids, refusals
  (other agents, non-flat observations, other bounds), and ``joint_action`` for live agents only
  with ``deterministic`` passed on.

Expected values come from the docstrings, docs/reliability.md, the committed report or an
independent computation here. Short runs (tens of steps), default engine unless stated.
"""

from __future__ import annotations

import dataclasses
import json
import math
import multiprocessing
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from helpers import wall_scenario, wall_system

import tpsm_envs.stress as stress
from tpsm_envs.engine import Recorder
from tpsm_envs.errors import ConfigurationError
from tpsm_envs.stress import (
    ENV_ALIASES,
    MAX_DETAILED,
    EpisodeResult,
    StressConfig,
    episode_specs,
    format_report,
    make_policy,
    run_episode,
    run_stress,
)

PLANAR, PUMA = ENV_ALIASES["planar"], ENV_ALIASES["puma"]
ENV_ALIASES_BY_ID = {v: k for k, v in ENV_ALIASES.items()}
ROOT = Path(__file__).resolve().parents[1]


# ================================================================ stress: config and specs
@pytest.mark.parametrize(
    "changes",
    [{"episodes": 0}, {"episodes": True}, {"jobs": 0}, {"max_steps": 0}, {"modes": ()}, {"policies": ()}],
)
def test_stress_config_refuses_empty_sizes(changes):
    """Episodes and jobs are integers >= 1, the step limit >= 1, and every list a non-empty subset."""
    with pytest.raises(ConfigurationError):
        StressConfig(**changes)


def test_stress_config_step_limits_per_environment_take_aliases_and_name_what_is_missing():
    """A ``max_steps`` dict is keyed by id or alias (the keys are resolved like ``env_ids``); one
    without a limit for an environment of ``env_ids``, with an unknown name or with two limits for
    one environment is a ConfigurationError naming ``max_steps`` (it was a KeyError)."""
    config = StressConfig(env_ids=("planar",), max_steps={"planar": 50})
    assert config.max_steps == {PLANAR: 50} and config.steps_for(PLANAR) == 50
    assert StressConfig(env_ids=("puma",), max_steps={PUMA: 7, "planar": 9}).steps_for(PUMA) == 7
    assert StressConfig(env_ids=("planar",)).steps_for(PLANAR) == 320  # the default dict holds both
    for max_steps, message in (
        ({PLANAR: 50}, r"^max_steps: no step limit for \['tpsm_envs/PumaBarCarry-v0'\]"),
        ({"planar": 5, "puma": 5, "mars": 3}, r"^max_steps: unknown environment 'mars'"),
        ({"planar": 5, PLANAR: 3, "puma": 5}, r"^max_steps: two step limits for 'tpsm_envs/PlanarBarCarry-v0'"),
    ):
        with pytest.raises(ConfigurationError, match=message) as err:
            StressConfig(max_steps=max_steps)
        assert err.value.parameter == "max_steps"


def test_episodes_go_round_robin_with_the_env_index():
    """Two rounds of the 27 combinations per environment: each combination exactly twice per
    environment, in consecutive blocks of 27; ``env_index`` is the environment's position."""
    config = StressConfig(episodes=54)
    specs = episode_specs(config)
    assert len(specs) == 2 * 54
    for index, env_id in enumerate(config.env_ids):
        mine = [s for s in specs if s.env_id == env_id]
        assert [s.episode for s in mine] == list(range(54))
        assert {s.env_index for s in mine} == {index}
        combos = [(s.mode, s.policy, s.disturbance) for s in mine]
        assert len(set(combos)) == 27 and combos[:27] == combos[27:]


def test_episode_specs_reproduce_the_committed_report():
    """Every flagged episode of benchmarks/results/stress.json names its spec: the same config
    gives the same spec for that (environment, episode) (the report's episodes stay reproducible)."""
    report = json.loads((ROOT / "benchmarks" / "results" / "stress.json").read_text())
    cfg = report["config"]
    fields = {k: tuple(v) if isinstance(v, list) else v for k, v in cfg.items()}
    specs = {(s.env_id, s.episode): dataclasses.asdict(s) for s in episode_specs(StressConfig(**fields))}
    assert report["flagged"]
    for flagged in report["flagged"]:
        spec = flagged["spec"]
        assert specs[(spec["env_id"], spec["episode"])] == spec


# ================================================================ stress: sampled starts
def test_sampled_starts_follow_docs_reliability():
    """docs/reliability.md: half of the episodes start at an initial error near the paper's (planar
    ``(-0.1, -0.2, 0) + U(+-0.15, +-0.15, +-0.08)``; PUMA ``U(+-0.05 m, +-0.1 rad)``), and 80 % of
    the PUMA episodes move the sphere (centre in ``[-0.3, 0.6] x [0.75, 1.45] x [-0.15, 0.35]``,
    radius 0.08-0.3 m); every start carries the setting's ``d_c`` amplitude."""
    rng = np.random.default_rng(5)
    n = 4000
    planar = [stress._sample_options(PLANAR, 1.5, rng) for _ in range(n)]
    puma = [stress._sample_options(PUMA, 30.0, rng) for _ in range(n)]
    assert all(o["disturbance_amplitude"] == 1.5 for o in planar)
    assert all(o["disturbance_amplitude"] == 30.0 for o in puma)

    err = np.array([o["initial_error"] for o in planar if "initial_error" in o])
    assert abs(len(err) / n - 0.5) < 0.03
    centre, half = np.array([-0.1, -0.2, 0.0]), np.array([0.15, 0.15, 0.08])
    assert np.all(np.abs(err - centre) <= half) and np.all(np.abs(err - centre).max(axis=0) > 0.95 * half)

    err = np.array([o["initial_error"] for o in puma if "initial_error" in o])
    assert abs(len(err) / n - 0.5) < 0.03
    half = np.array([0.05] * 3 + [0.1] * 3)
    assert np.all(np.abs(err) <= half) and np.all(np.abs(err).max(axis=0) > 0.95 * half)
    moved = [o for o in puma if "obstacle_center" in o]
    assert abs(len(moved) / n - 0.8) < 0.03
    c = np.array([o["obstacle_center"] for o in moved])
    lo, hi = np.array([-0.3, 0.75, -0.15]), np.array([0.6, 1.45, 0.35])
    assert np.all((c >= lo) & (c <= hi))
    r = np.array([o["obstacle_radius"] for o in moved])
    assert r.min() >= 0.08 and r.max() <= 0.3 and r.min() < 0.09 and r.max() > 0.29


# ================================================================ stress: policies
class _BoxEnv:
    """Just an action space, for the policies that read nothing else."""

    def __init__(self, dim: int) -> None:
        self.action_space = gym.spaces.Box(-1.0, 1.0, (dim,), np.float32)


def test_random_policy_is_uniform_in_the_box():
    policy, rng = make_policy("random", _BoxEnv(4)), np.random.default_rng(0)
    a = np.array([policy(_BoxEnv(4), rng) for _ in range(2000)])
    assert a.shape == (2000, 4) and a.dtype == np.float32
    assert a.min() >= -1.0 and a.max() <= 1.0 and a.min() < -0.99 and a.max() > 0.99
    assert np.all(np.abs(a.mean(axis=0)) < 0.05)


def test_bang_bang_holds_a_vertex_for_1_to_25_steps_and_restarts_on_reset():
    env, rng = _BoxEnv(3), np.random.default_rng(1)
    policy = make_policy("bang_bang", env)
    policy.reset(rng)
    actions = [policy(env, rng) for _ in range(6000)]
    assert all(set(np.abs(a)) == {1.0} for a in actions)
    # Hold lengths from the draws (two draws in a row may give the same vertex, so the actions
    # alone would merge holds): a new draw happens when the previous hold ran out.
    probe, rng2 = make_policy("bang_bang", env), np.random.default_rng(2)
    probe.reset(rng2)
    lengths = []
    for _ in range(3000):
        before = probe._left
        probe(env, rng2)
        if before <= 0:
            lengths.append(probe._left + 1)
    assert min(lengths) == 1 and max(lengths) == 25

    # reset: the next action is a new draw, as from a fresh policy with the same generator state
    used, fresh = make_policy("bang_bang", env), make_policy("bang_bang", env)
    r1 = np.random.default_rng(3)
    used.reset(r1)
    for _ in range(3):
        used(env, r1)
    r2 = np.random.default_rng(3)
    r2.bit_generator.state = r1.bit_generator.state
    used.reset(r1)
    fresh.reset(r2)
    for _ in range(30):
        np.testing.assert_array_equal(used(env, r1), fresh(env, r2))


def test_unknown_policy_is_refused():
    with pytest.raises(ConfigurationError, match=r"^policy: unknown policy 'lazy'"):
        make_policy("lazy", _BoxEnv(2))


def _adversarial_expectation(env):
    """The offset direction of the docs, computed here: row = the inequality with the largest
    phi, ``g = (J_pq^+)^T L_g phi_row`` in offset units."""
    u = env.unwrapped
    sup, eng = u.scenario.supervisor, u.engine
    ctx = sup.context(eng.q, eng.qdot, eng.t)
    rows = sup.level1.rows(ctx)
    _, jac = sup.tracking.coordination(ctx)
    ineq = [i for i in range(len(rows.phi)) if not rows.equality[i]]
    row = max(ineq, key=lambda i: rows.phi[i])
    return np.linalg.pinv(jac).T @ rows.lg[row], [np.linalg.pinv(jac).T @ rows.lg[i] for i in ineq]


@pytest.mark.parametrize("env_id", [PLANAR, PUMA])
def test_adversarial_pushes_the_row_with_the_largest_phi_at_full_speed(env_id):
    env = gym.make(env_id, action_mode="speed+reference")
    env.reset(seed=0, options={"initial_error": [0.02] * (3 if env_id == PLANAR else 6)})
    u = env.unwrapped
    for _ in range(3):  # away from the start
        env.step(np.zeros(env.action_space.shape, np.float32))
    policy = make_policy("adversarial", env)
    _, scale = u._command(np.ones(env.action_space.shape))  # offset at action 1
    a = policy.direction(env)
    g, _ = _adversarial_expectation(env)
    offset = a * scale
    assert np.max(np.abs(a)) == pytest.approx(1.0)
    cos = offset @ g / (np.linalg.norm(offset) * np.linalg.norm(g))
    assert cos == pytest.approx(1.0, abs=1e-9)  # parallel and the same sign: phi increases fastest

    # the action: full speed, the direction in the last k entries; 20 % of the calls push a random row
    rng = np.random.default_rng(0)
    calls = 300
    other = 0
    for _ in range(calls):
        action = policy(env, rng)
        assert action[0] == 1.0 and action.shape == env.action_space.shape
        np.testing.assert_array_equal(action[: len(action) - u.k], 1.0)
        other += not np.allclose(action[len(action) - u.k :], a)
    _, candidates = _adversarial_expectation(env)
    share_same = 1.0 / len(candidates)  # a random row may be the largest one, or parallel to it
    expected = 0.2 * (1.0 - share_same)
    assert abs(other / calls - expected) < 0.08, (other, calls, expected)


# ================================================================ stress: NaN search
def test_nonfinite_paths_are_found_at_any_depth():
    info = {
        "a": [1.0, float("nan")],
        "b": {"c": np.array([1.0, np.inf]), "d": np.array([1, 2])},
        "e": (np.float32(-np.inf), 2.0),
        "f": "nan",
        "g": complex(0.0, np.inf),
        "h": np.float64(3.0),
    }
    out: list[str] = []
    stress._nonfinite_paths(info, "x", out)
    assert out == ["x.a[1]", "x.b.c", "x.e[0]", "x.g"]


# ================================================================ stress: one episode
def test_an_episode_counts_ticks_ends_at_the_limit_and_uses_its_backend_and_period():
    """No stop: ``ticks`` is steps times the ticks of one agent period; the TimeLimit is
    ``max_steps``; the environment has the config's backend and control_dt."""
    config = StressConfig(
        env_ids=("planar",), episodes=1, max_steps=7, backend="reference", control_dt=0.01, disturbances=("none",)
    )
    env = stress._env(PLANAR, "speed", config)
    u = env.unwrapped
    assert u.engine.backend == "reference"
    assert u.ticks_per_step == round(0.01 / u.scenario.sample_time)
    [spec] = episode_specs(config)
    res = run_episode(spec, config)
    assert res.exception is None and res.abort is None
    assert res.steps == 7 and res.truncated and not res.terminated
    assert res.ticks == 7 * round(0.01 / u.scenario.sample_time)


def test_rejected_starts_are_counted(monkeypatch):
    """A start that reset refuses is resampled and counted (a bar-length start of 10 m: no such bar)."""
    config = StressConfig(env_ids=("planar",), episodes=1, max_steps=2, disturbances=("none",))
    calls = []
    original = stress._sample_options

    def sample(env_id, amplitude, rng):
        calls.append(env_id)
        opts = original(env_id, amplitude, rng)
        if len(calls) <= 2:
            opts["initial_error"] = [10.0, 10.0, 0.0]  # both arms cannot reach: refused
        return opts

    monkeypatch.setattr(stress, "_sample_options", sample)
    [spec] = episode_specs(config)
    res = run_episode(spec, config)
    assert res.exception is None and res.rejected_starts == 2 and res.steps == 2


def test_raised_steps_are_the_steps_with_amplitude_above_one(monkeypatch):
    """``raised_steps``: steps with ``info["shield"]["amplitude"] > 1``, counted here from the infos."""
    config = StressConfig(env_ids=("planar",), episodes=27, max_steps=15)
    env = stress._env(PLANAR, "speed", config)
    seen = []
    step = env.step

    def spy(action):
        out = step(action)
        seen.append(out[4]["shield"]["amplitude"])
        return out

    monkeypatch.setattr(env, "step", spy)
    for spec in episode_specs(config)[:27:3]:  # the speed-mode episodes, every policy and disturbance
        seen.clear()
        res = run_episode(spec, config)
        assert res.exception is None
        assert res.raised_steps == sum(a > 1.0 for a in seen)
        assert res.peak_amplitude == max([1.0, *seen])


# ================================================================ stress: excess and stops
def test_tick_excess_counts_equalities_in_magnitude_and_nan_as_inf():
    """``max(phi - band, |phi_eq| - band, 0)`` (StepSummary.max_excess) per tick and row; NaN: inf."""
    env = gym.make(PLANAR)
    env.reset(seed=0)
    eng = env.unwrapped.engine
    eq, b = eng.equality, eng.band_limit
    assert eq.any() and (~eq).any()
    phi = np.zeros((3, eng.m))
    phi[0] = -5.0 * b
    phi[1] = 3.0 * b
    phi[2, 0] = np.nan
    ex = stress._tick_excess(eng, phi)
    np.testing.assert_allclose(ex[0], np.where(eq, 4.0 * b, 0.0))
    np.testing.assert_allclose(ex[1], 2.0 * b)
    assert ex[2, 0] == np.inf and np.all(ex[2, 1:] == 0.0)


def _stop_config(**changes):
    """Planar with ``u1_plus`` 0.5 and eq. (27) as written: the initial transient outruns the shield
    and the excursion limit stops it (docs/reliability.md, infeasible situations), within ~40 steps."""
    base = {
        "env_ids": ("planar",),
        "episodes": 2,
        "max_steps": 60,
        "disturbances": ("none",),
        "policies": ("random",),
        "modes": ("speed", "reference"),
        "scenario_overrides": {"u1_plus": 0.5, "max_amplitude": 1.0},
    }
    base.update(changes)
    return StressConfig(**base)


def _stopped_episode(monkeypatch, config):
    """Run the reference-mode episode, catching the arguments of the stop analysis."""
    seen = {}
    original = stress._analyse_stop

    def spy(env, snapshot, action, after_step, stop_seconds):
        seen.update(env=env, snapshot=snapshot, action=action)
        return original(env, snapshot, action, after_step, stop_seconds)

    monkeypatch.setattr(stress, "_analyse_stop", spy)
    res = run_episode(episode_specs(config)[1], config)
    assert res.exception is None and res.abort is not None, (res.exception, res.steps)
    return res, seen


def test_safe_stop_analysis_against_a_replay_written_here(monkeypatch):
    config = _stop_config()
    res, seen = _stopped_episode(monkeypatch, config)
    u = seen["env"].unwrapped
    eng = u.engine
    command, _ = u._command(seen["action"])
    ticks = u.ticks_per_step
    limit = round(config.stop_seconds / eng.sample_time)

    eng.set_state(seen["snapshot"])
    rec = Recorder(ticks + limit, eng.n, eng.k, eng.m)
    eng.run(ticks, command, recorder=rec, until_stopped=True)
    in_step = rec.size
    latch = int(np.flatnonzero(rec.arrays()["aborted"])[0])
    summary = eng.run(limit - (in_step - latch - 1), command, recorder=rec, until_stopped=True)
    arr = rec.arrays()
    phi = arr["phi"]
    mag = np.where(eng.equality, np.abs(phi), phi)
    excess = np.maximum(mag - eng.band_limit, 0.0).max(axis=1)
    ineq = ~eng.equality

    a = res.abort
    assert a["reason"] == "excursion" and a["step"] == res.steps
    assert a["latch_tick"] == latch
    assert a["latch_row"] == u.row_names[int(np.argmax(mag[latch]))]
    # the rows behind the stop: those beyond the excursion limit on the latch tick (info's names)
    assert a["stop_rows"] == [
        n for n, x in zip(u.row_names, mag[latch], strict=True) if x > u.scenario.params.excursion_limit
    ]
    assert a["latch_row"] in a["stop_rows"]
    assert a["latch_excess"] == pytest.approx(excess[latch], rel=1e-12)
    # the stop excursion limit passed on the latch tick: phi > 10 bands
    assert mag[latch].max() > u.scenario.params.excursion_limit
    assert a["stop_max_excess"] == pytest.approx(excess[latch + 1 :].max(), rel=1e-12)
    assert a["stop_max_sigma_ineq"] == pytest.approx(arr["sigma"][latch + 1 :, ineq].max(), rel=1e-12)
    assert a["stop_ticks"] == len(phi) - latch - 1 and a["stopped"] == summary.stopped
    assert a["replay_identical"]


def test_stop_max_excess_counts_only_the_ticks_after_the_latch(monkeypatch):
    """A hand-made replay: the worst excess is on the latch tick and before it, not after.

    The documented ``stop_max_excess`` is the worst over the ticks after the latch, to rest;
    ``latch_excess`` is the latch tick's own. In the natural runs the excess grows after the
    latch, so only a replay written here tells the two apart.
    """
    env = gym.make(PLANAR, backend="reference")
    env.reset(seed=0)
    u = env.unwrapped
    eng = u.engine
    m = eng.m
    band = np.broadcast_to(np.asarray(eng.band_limit, dtype=float), (m,))
    row = int(np.flatnonzero(~eng.equality)[0])
    # excess on row `row` per tick: 3 before the latch, 2 on it, then 0.5 and 0.25
    excess = np.array([3.0, 2.0, 0.5, 0.25])
    phi = np.full((4, m), -1.0)
    phi[:, eng.equality] = 0.0
    phi[:, row] = band[row] + excess
    sigma = np.full((4, m), -1.0)
    sigma[:, eng.equality] = 0.0
    sigma[:, row] = [0.3, 0.2, 0.1, 0.05]
    arr = {
        "aborted": np.array([False, True, True, True]),
        "phi": phi,
        "sigma": sigma,
        "qdot": np.zeros((4, eng.n)),
    }
    summary = dataclasses.replace(eng.run(1, u._command(np.zeros(u.action_space.shape))[0]), stopped=True)
    monkeypatch.setattr(stress, "_replay", lambda *args: (arr, summary, True))
    a = stress._analyse_stop(env, {}, np.zeros(u.action_space.shape), {}, stop_seconds=1.0)
    assert a["latch_tick"] == 1
    assert a["latch_excess"] == pytest.approx(2.0, rel=1e-12)
    assert a["stop_max_excess"] == pytest.approx(0.5, rel=1e-12)
    assert a["stop_max_sigma_ineq"] == pytest.approx(0.1, rel=1e-12)
    assert a["stop_ticks"] == 2 and a["stopped"]
    env.close()


def test_the_brake_after_a_stop_runs_at_most_stop_seconds(monkeypatch):
    """0.05 s (100 ticks) is shorter than this brake needs (~200 ticks): it stops there, not at rest."""
    config = _stop_config(stop_seconds=0.05)
    res, seen = _stopped_episode(monkeypatch, config)
    limit = round(0.05 / seen["env"].unwrapped.scenario.sample_time)
    assert not res.abort["stopped"] and res.abort["stop_ticks"] == limit


def test_excursions_are_detailed_for_at_most_max_detailed_steps_and_the_worst_is_kept(monkeypatch):
    """An undisturbed bang-bang episode of the stop config leaves the band 13 times without a stop:
    at most MAX_DETAILED steps are detailed, each against a replay written here (the tick and row
    with the largest excess, ``ticks_beyond`` the ticks with any row beyond the band), and
    ``worst_excess`` is the largest ``max_excess`` of the infos."""
    config = _stop_config(
        episodes=27,
        modes=("speed", "reference", "speed+reference"),
        policies=stress.POLICIES,
        disturbances=stress.DISTURBANCES,
    )
    spec = episode_specs(config)[3]
    assert (spec.mode, spec.policy, spec.disturbance) == ("speed", "bang_bang", "none")
    env = stress._env(PLANAR, spec.mode, config)
    u = env.unwrapped
    eng = u.engine
    seen = []
    step = env.step

    def spy(action):
        before = eng.get_state()
        out = step(action)
        seen.append((out[4]["shield"]["max_excess"], before, np.array(action), eng.get_state()))
        return out

    monkeypatch.setattr(env, "step", spy)
    res = run_episode(spec, config)
    assert res.exception is None and res.abort is None
    excess = [x[0] for x in seen]
    assert res.excursion_steps == sum(x > 0 for x in excess) > MAX_DETAILED
    assert len(res.excursions) == MAX_DETAILED
    assert res.worst_excess == max(excess)
    ticks = u.ticks_per_step
    for detail in res.excursions:
        _, before, action, _ = seen[detail["step"] - 1]
        assert excess[detail["step"] - 1] > 0
        eng.set_state(before)
        rec = Recorder(ticks, eng.n, eng.k, eng.m)
        eng.run(ticks, u._command(action)[0], recorder=rec)
        phi = rec.arrays()["phi"]
        beyond = np.maximum(np.where(eng.equality, np.abs(phi), phi) - eng.band_limit, 0.0)
        tick, row = np.unravel_index(np.argmax(beyond), beyond.shape)
        assert (detail["tick"], detail["row"]) == (tick, u.row_names[row])
        assert detail["excess"] == pytest.approx(beyond[tick, row], rel=1e-12)
        assert detail["ticks_beyond"] == int(np.sum(beyond.max(axis=1) > 0))
        assert detail["replay_identical"]
    eng.set_state(seen[-1][3])


def test_disturbed_episodes_detail_at_most_max_detailed_excursions_too():
    """Under a disturbance every excursion step is replayed (for the disturbed-band test), and still
    at most MAX_DETAILED are detailed: the first ones, before the stop."""
    config = _stop_config(
        episodes=27,
        modes=("speed", "reference", "speed+reference"),
        policies=stress.POLICIES,
        disturbances=stress.DISTURBANCES,
        bounded_amplitude=0.5,
    )
    spec = episode_specs(config)[10]
    assert (spec.mode, spec.policy, spec.disturbance) == ("reference", "random", "bounded")
    res = run_episode(spec, config)
    assert res.exception is None and res.excursion_steps > MAX_DETAILED + 1
    assert len(res.excursions) == MAX_DETAILED
    steps = [x["step"] for x in res.excursions]
    assert steps == sorted(set(steps)) and steps[-1] < res.abort["step"]


def test_an_excess_past_the_excursion_limit_without_a_stop_is_counted(monkeypatch):
    """The supervisor stops once a row's phi passes the excursion limit (``max_excess`` is beyond the
    band, so past ``limit - band_limit``): a step that reports such an excess and no stop is counted
    as ``unstopped_beyond_limit``; one just short of it is not. (The infos are doctored here: the
    environment itself never does this.)"""
    config = StressConfig(env_ids=("planar",), episodes=1, max_steps=3, disturbances=("none",))
    env = stress._env(PLANAR, "speed", config)
    u = env.unwrapped
    limit, band = u.scenario.params.excursion_limit, u.engine.band_limit
    doctored = iter([limit - 0.5 * band, limit - 1.5 * band, 0.0])
    step = env.step

    def lying(action):
        obs, reward, terminated, truncated, info = step(action)
        info["shield"] = {**info["shield"], "max_excess": next(doctored), "abort": False, "reason": ""}
        info["cost_terms"] = {**info["cost_terms"], "violation": 1.0}
        return obs, reward, terminated, truncated, info

    monkeypatch.setattr(env, "step", lying)
    res = run_episode(episode_specs(config)[0], config)
    assert res.exception is None, res.exception
    assert res.excursion_steps == 2 and res.unstopped_beyond_limit == 1 and res.unreported_excursions == 0


def test_excursion_detail_counts_ticks_not_rows():
    """``ticks_beyond``: ticks of the step beyond the band; two rows beyond on one tick count once."""
    env = gym.make(PLANAR)
    env.reset(seed=0)
    u = env.unwrapped
    eng = u.engine
    ineq = np.flatnonzero(~eng.equality)
    phi = np.full((4, eng.m), -1.0)
    phi[:, eng.equality] = 0.0
    phi[1, ineq[:2]] = 2.0 * eng.band_limit
    phi[2, ineq[1]] = 3.0 * eng.band_limit
    arr = {"phi": phi, "t": 0.1 + 5e-4 * np.arange(4)}
    detail = stress._excursion_detail(env, arr, True, 7)
    assert detail["ticks_beyond"] == 2 and (detail["tick"], detail["row"]) == (2, u.row_names[ineq[1]])
    assert detail["step"] == 7 and detail["excess"] == pytest.approx(2.0 * eng.band_limit)


# ================================================================ stress: the report
def _fake_report(monkeypatch, changes=None, config=None):
    """run_stress with every episode replaced: 3 steps of 10 ticks, nothing flagged, except the
    fields of ``changes[(alias, episode)]``."""
    changes = changes or {}
    config = config or StressConfig(
        env_ids=("planar", "puma"),
        episodes=8,
        modes=("speed", "reference"),
        policies=("random", "bang_bang"),
        disturbances=("none", "beyond_eq20"),
        max_steps=3,
        backend="reference",
    )

    def fake(spec, config):
        res = EpisodeResult(spec=dataclasses.asdict(spec), steps=3, ticks=30, truncated=True)
        for k, v in changes.get((ENV_ALIASES_BY_ID[spec.env_id], spec.episode), {}).items():
            setattr(res, k, v)
        return res

    monkeypatch.setattr(stress, "run_episode", fake)
    return run_stress(config, progress=False), config


def _abort(**changes):
    a = {
        "reason": "excursion",
        "step": 2,
        "latch_excess": 0.5,
        "stop_max_excess": 0.0,
        "stop_max_sigma_ineq": 0.0,
        "stop_ticks": 12,
        "stopped": True,
        "replay_identical": True,
    }
    a.update(changes)
    return a


def test_report_verdict_passes_when_nothing_happened(monkeypatch):
    report, _ = _fake_report(monkeypatch)
    assert report["passed"] and report["flagged_count"] == 0 and report["flagged"] == []
    assert report["excursion_steps_within_eq20"] == 0
    json.dumps(report, allow_nan=False)  # "JSON-ready": strict JSON, no -inf for a run without stops
    assert report["totals"]["all"]["worst_stop_sigma_ineq"] is None
    text = format_report(report)
    assert text.splitlines()[-1].startswith(
        "PASSED (each count must be 0): exceptions 0, NaN 0, observations outside the space 0, unreported "
        "excursions 0, unstopped beyond the limit 0, excursion steps outside the beyond_eq20 setting 0. 16 episodes in "
    )


def test_report_records_its_command_line_and_config(monkeypatch):
    """The report names the command that made it (``tpsm stress`` passes its own) and its config."""
    _, config = _fake_report(monkeypatch)
    report = run_stress(config, progress=False, command="tpsm stress --episodes 8")
    assert report["command"] == "tpsm stress --episodes 8"
    assert json.loads(json.dumps(report["config"])) == json.loads(json.dumps(config.to_json()))


def test_results_with_several_workers_come_back_in_episode_order(monkeypatch):
    """With ``jobs > 1`` the chunks finish in any order; the report lists episodes in spec order.

    The pool is replaced by one that runs each chunk at once and hands the futures back last
    first, the worst order ``as_completed`` can give.
    """
    from concurrent.futures import Future

    class InlinePool:
        def __init__(self, max_workers, mp_context):
            assert max_workers == 2 and mp_context.get_start_method() in {"forkserver", "spawn"}

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            return False

        def submit(self, fn, *args):
            future = Future()
            future.set_result(fn(*args))
            return future

    monkeypatch.setattr(stress, "ProcessPoolExecutor", InlinePool)
    monkeypatch.setattr(stress, "as_completed", lambda futures: list(futures)[::-1])
    config = StressConfig(
        env_ids=("planar", "puma"),
        episodes=8,
        modes=("speed", "reference"),
        policies=("random", "bang_bang"),
        disturbances=("none",),
        max_steps=3,
        backend="reference",
        jobs=2,
    )
    flagged = {("planar", 0), ("planar", 5), ("puma", 1), ("puma", 6)}
    report, _ = _fake_report(monkeypatch, {key: {"excursion_steps": 1} for key in flagged}, config=config)
    specs = episode_specs(config)
    want = [(s.env_id, s.episode) for s in specs if (ENV_ALIASES_BY_ID[s.env_id], s.episode) in flagged]
    assert [(f["spec"]["env_id"], f["spec"]["episode"]) for f in report["flagged"]] == want
    assert report["totals"]["all"]["episodes"] == len(specs)


def test_worker_processes_give_the_single_process_report():
    """``jobs=2`` in real worker processes, not forked (forkserver where the platform has it,
    else spawn, as stable-baselines3's SubprocVecEnv): the report equals ``jobs=1``'s but for
    the clocks."""
    assert stress.worker_context().get_start_method() == (
        "forkserver" if "forkserver" in multiprocessing.get_all_start_methods() else "spawn"
    )

    def counts(report):
        def drop_seconds(summary):
            return {k: v for k, v in summary.items() if k != "seconds"}

        return (
            {k: drop_seconds(v) for k, v in report["totals"].items()},
            [drop_seconds(v) for v in report["by_setting"]],
            [drop_seconds(v) for v in report["by_mode"]],
            [{k: v for k, v in f.items() if k != "seconds"} for f in report["flagged"]],
        )

    config = StressConfig(
        env_ids=("planar", "puma"),
        episodes=4,
        modes=("speed", "reference"),
        policies=("random",),
        disturbances=("none", "beyond_eq20"),
        max_steps=3,
        backend="reference",
    )
    single = run_stress(config, progress=False)
    pooled = run_stress(dataclasses.replace(config, jobs=2), progress=False)
    assert single["totals"]["all"]["episodes"] == pooled["totals"]["all"]["episodes"] == 8
    assert single["totals"]["all"]["steps"] == 8 * 3
    assert counts(pooled) == counts(single)
    assert pooled["passed"] == single["passed"]


# Episode 0 is (speed, random, none), episode 4 is (speed, random, beyond_eq20) in the fake config.
@pytest.mark.parametrize(
    ("changes", "count"),
    [
        ({("planar", 0): {"exception": {"type": "E", "message": "m", "traceback": "tb"}}}, "exceptions 1"),
        ({("puma", 1): {"nonfinite": ["step1.obs"]}}, "NaN 1"),
        ({("puma", 1): {"obs_outside": 1}}, "observations outside the space 1"),
        ({("planar", 4): {"unreported_excursions": 1, "excursion_steps": 1}}, "unreported excursions 1"),
        ({("planar", 4): {"unstopped_beyond_limit": 1, "excursion_steps": 1}}, "unstopped beyond the limit 1"),
        ({("planar", 0): {"excursion_steps": 1}}, "excursion steps outside the beyond_eq20 setting 1"),
        ({("puma", 2): {"excursion_steps": 2}}, "excursion steps outside the beyond_eq20 setting 2"),
    ],
)
def test_report_verdict_fails_on_each_condition(monkeypatch, changes, count):
    """run_stress's verdict: no exception, NaN, observation outside, unreported or unstopped
    excursion, and no excursion outside beyond_eq20; each alone fails it, and the text says
    FAILED and which count is not 0."""
    report, _ = _fake_report(monkeypatch, changes)
    assert report["passed"] is False
    assert report["flagged_count"] == 1
    verdict = format_report(report).splitlines()[-1]
    assert verdict.startswith("FAILED (each count must be 0): ") and f" {count}," in verdict.replace(".", ",")
    assert sum(not part.endswith(" 0") for part in verdict.split(": ", 1)[1].split(". ")[0].split(", ")) == 1


def test_report_excursions_under_beyond_eq20_alone_pass(monkeypatch):
    report, _ = _fake_report(monkeypatch, {("planar", 4): {"excursion_steps": 3}, ("puma", 1): {"excursion_steps": 0}})
    assert report["passed"] and report["excursion_steps_within_eq20"] == 0 and report["flagged_count"] == 1
    report, _ = _fake_report(monkeypatch, {("planar", 0): {"excursion_steps": 3}, ("puma", 3): {"excursion_steps": 2}})
    assert report["excursion_steps_within_eq20"] == 5


def test_report_counts_per_setting_and_mode(monkeypatch):
    changes = {
        ("planar", 0): {"excursion_steps": 4, "success": True, "terminated": True, "truncated": False},
        ("planar", 1): {"excursion_steps": 1},
        ("puma", 5): {"terminated": True, "truncated": False},
    }
    report, config = _fake_report(monkeypatch, changes)
    specs = episode_specs(config)
    for row in report["by_setting"]:
        want = [
            s
            for s in specs
            if (s.env_id, s.disturbance, s.policy) == (row["env_id"], row["disturbance"], row["policy"])
        ]
        assert row["episodes"] == len(want) == 2 and row["steps"] == 6
    assert len(report["by_setting"]) == 2 * 2 * 2
    for row in report["by_mode"]:
        assert row["episodes"] == 4
    assert len(report["by_mode"]) == 2 * 2
    planar = report["totals"][PLANAR]
    assert planar["excursion_steps"] == 5 and planar["excursion_episodes"] == 2
    assert planar["successes"] == 1 and report["totals"][PUMA]["successes"] == 0
    assert report["totals"]["all"]["episodes"] == 16 and report["totals"]["all"]["truncated"] == 14


def test_report_stop_counts_at_their_boundaries(monkeypatch):
    """In band: no excess after the latch (0 counts); not growing: no more than at the latch
    (equal counts); sigma held: no inequality sigma > 0 (0 counts)."""
    changes = {
        ("planar", 0): {"abort": _abort()},
        ("planar", 1): {"abort": _abort(stop_max_excess=0.5, stop_max_sigma_ineq=1e-3, stopped=False)},
        ("puma", 2): {"abort": _abort(reason="level1_infeasible", stop_max_excess=0.7, stop_max_sigma_ineq=-1.0)},
    }
    report, _ = _fake_report(monkeypatch, changes)
    s = report["totals"]["all"]
    assert s["aborts"] == 3 and s["aborts_by_reason"] == {"excursion": 2, "level1_infeasible": 1}
    assert s["stops"] == {
        "within_band": 1,
        "excess_not_growing": 2,
        "inequalities_held": 2,
        "came_to_rest": 2,
        "replay_identical": 3,
    }
    assert s["worst_stop_excess"] == 0.7 and s["worst_stop_sigma_ineq"] == 1e-3
    text = format_report(report)
    assert (
        "| all | 16 | 0 | 48 | 480 | 0 (0) | 0 | 0 (0) | 0 | excursion 2, level1_infeasible 1 | 1 / 2 / 2 / 2 of 3 |"
        in text
    )


def test_report_flags_outside_beyond_eq20_first_without_tracebacks(monkeypatch):
    changes = {
        ("planar", 4): {"abort": _abort()},  # beyond_eq20
        ("planar", 6): {"obs_outside": 2},  # beyond_eq20
        ("puma", 3): {"exception": {"type": "E", "message": "boom", "traceback": "TB"}},  # none
        ("puma", 0): {"nonfinite": ["step2.reward"]},  # none
    }
    report, _ = _fake_report(monkeypatch, changes)
    order = [(f["spec"]["env_id"], f["spec"]["episode"]) for f in report["flagged"]]
    assert order == [(PUMA, 0), (PUMA, 3), (PLANAR, 4), (PLANAR, 6)]
    assert report["flagged_count"] == 4
    assert report["flagged"][1]["exception"] == {"type": "E", "message": "boom"}
    assert report["first_traceback"] == "TB"


def test_format_report_columns(monkeypatch):
    """The unreported column counts the unreported and the unstopped excursions (docs/reliability.md:
    "`unreported` = 0: ... and none passes the limit without a stop"); the per-setting table shows
    the disturbed-band steps apart from the excursion steps."""
    changes = {
        ("planar", 4): {
            "unreported_excursions": 1,
            "unstopped_beyond_limit": 2,
            "excursion_steps": 3,
            "disturbed_band_steps": 7,
            "worst_excess": 0.25,
        }
    }
    report, _ = _fake_report(monkeypatch, changes)
    lines = format_report(report).splitlines()
    planar = next(line for line in lines if line.startswith("| planar | 8 |"))
    assert planar.split(" | ")[8] == "3"
    row = next(line for line in lines if line.startswith("| planar | beyond_eq20 | random |"))
    cells = row.split(" | ")
    assert cells[3:8] == ["2", "6", "3", "0.25", "7"]


def test_format_report_states_the_verdicts_criteria_and_the_bands(monkeypatch):
    """A review: the verdict line did not say what PASSED checks, the totals table had no
    observations-outside column (the verdict reads it), and worst_excess (phi's units) could not be
    read as bands from the report alone. The report records each environment's band and limits."""
    changes = {("puma", 3): {"obs_outside": 2}}
    report, _ = _fake_report(monkeypatch, changes)
    assert report["limits"] == {
        ENV_ALIASES["planar"]: {"band": 0.005, "band_limit": pytest.approx(0.00525), "excursion_limit": 0.05},
        ENV_ALIASES["puma"]: {"band": 0.002, "band_limit": pytest.approx(0.0021), "excursion_limit": 0.02},
    }
    assert report["passed"] is False
    text = format_report(report)
    lines = text.splitlines()
    assert lines[0].endswith("| exceptions | observations outside the space |")
    puma = next(line for line in lines if line.startswith("| puma | 8 |"))
    assert puma.endswith("| 0 | 0 | 2 |")
    assert "planar band 0.005, band limit 0.00525, excursion limit 0.05; puma band 0.002" in text
    assert lines[-1].startswith(
        "FAILED (each count must be 0): exceptions 0, NaN 0, observations outside the space 2, "
        "unreported excursions 0, unstopped beyond the limit 0, excursion steps outside the beyond_eq20 setting 0. "
        "16 episodes in "
    )


def test_stress_defaults_are_the_documented_settings():
    """docs/reliability.md: ``bounded`` is 1 rad/s^2, ``beyond_eq20`` 30 rad/s^2, the brake after a
    stop at most 2 s, and the full run's step limits 320 (planar) and 250 (PUMA)."""
    config = StressConfig()
    assert [config.amplitude(d) for d in stress.DISTURBANCES] == [0.0, 1.0, 30.0]
    assert config.stop_seconds == 2.0
    assert (config.steps_for(PLANAR), config.steps_for(PUMA)) == (320, 250)


# ================================================================ shared policy
def _toy_class():
    """A two-agent parallel environment that records its resets and joint actions; observations
    tell the agent, the seed and the options or step; the episode ends after ``length`` steps,
    truncated (``terminate``: also terminated)."""
    from pettingzoo import ParallelEnv

    class Toy(ParallelEnv):
        metadata = {"name": "toy"}

        def __init__(self, length=3, terminate=False, render_mode=None, dim=3):
            self.possible_agents = ["a", "b"]
            self.agents = []
            self.length, self.terminate, self.render_mode, self.dim = length, terminate, render_mode, dim
            self.resets, self.actions, self.label = [], [], ""

        def observation_space(self, agent):
            return gym.spaces.Box(-100.0, 100.0, (self.dim,), np.float32)

        def action_space(self, agent):
            return gym.spaces.Box(-1.0, 1.0, (2,), np.float32)

        def _obs(self, seed, level):
            return {
                a: np.array([i, -1.0 if seed is None else seed, level][: self.dim], np.float32)
                for i, a in enumerate(self.possible_agents)
            }

        def reset(self, seed=None, options=None):
            self.resets.append((seed, options))
            self.agents, self.t = list(self.possible_agents), 0
            level = float((options or {}).get("level", 0.0))
            return self._obs(seed, level), {a: {"reset_of": a, "seed": seed} for a in self.agents}

        def step(self, actions):
            self.actions.append(actions)
            self.t += 1
            ended = self.t >= self.length
            obs = self._obs(None, 10.0 + self.t)
            rewards = {a: float(i + 1) for i, a in enumerate(self.possible_agents)}
            term = dict.fromkeys(self.possible_agents, ended and self.terminate)
            trunc = dict.fromkeys(self.possible_agents, ended)
            infos = {a: {"agent": a, "t": self.t} for a in self.possible_agents}
            if ended:
                self.agents = []
            return obs, rewards, term, trunc, infos

        def render(self):
            return np.full((2, 2, 3), len(self.resets), np.uint8)

    return Toy


@pytest.fixture
def toy():
    pytest.importorskip("stable_baselines3")  # the [rl] extra
    return _toy_class()


def test_shared_policy_seeds_and_options_reach_the_next_reset_only(toy):
    """SB3's ``seed()`` / ``set_options()``: copy ``c`` gets the seed and options of its first
    sub-environment at the next reset, after which both are used up (the later resets, and the
    automatic one at an episode's end, get neither)."""
    from tpsm_envs.multiagent.shared_policy import SharedPolicyVecEnv

    envs = [toy(length=2), toy(length=2)]
    venv = SharedPolicyVecEnv(envs)
    venv.seed(10)  # sub-environments 10..13: copy 0 gets 10, copy 1 gets 12
    venv.set_options({"level": 5.0})
    obs = venv.reset()
    assert [e.resets for e in envs] == [[(10, {"level": 5.0})], [(12, {"level": 5.0})]]
    np.testing.assert_array_equal(obs[:, 1:3], [[10, 5], [10, 5], [12, 5], [12, 5]])
    assert [i["seed"] for i in venv.reset_infos] == [10, 10, 12, 12]
    assert [i["reset_of"] for i in venv.reset_infos] == ["a", "b", "a", "b"]
    venv.reset()
    assert [e.resets[-1] for e in envs] == [(None, None), (None, None)]
    venv.seed(20)
    venv.set_options({"level": 7.0})
    for _ in range(2):  # the episodes end: automatic reset with the pending seed and options
        _, _, dones, _ = venv.step(np.zeros((4, 2), np.float32))
    assert dones.all() and [e.resets[-1] for e in envs] == [(20, {"level": 7.0}), (22, {"level": 7.0})]
    assert [i["seed"] for i in venv.reset_infos] == [20, 20, 22, 22]
    for _ in range(2):
        venv.step(np.zeros((4, 2), np.float32))
    assert [e.resets[-1] for e in envs] == [(None, None), (None, None)]


def test_shared_policy_step_layout_terminal_observations_and_truncation(toy):
    """Sub-env ``j`` is agent ``j % A`` of copy ``j // A``; at an episode's end ``terminal_observation``
    is the last observation (not the reset one) and ``TimeLimit.truncated`` is true only for a
    truncation without termination."""
    from tpsm_envs.multiagent.shared_policy import SharedPolicyVecEnv

    envs = [toy(length=1), toy(length=1, terminate=True)]
    venv = SharedPolicyVecEnv(envs)
    assert venv.observation_space == gym.spaces.Box(
        np.array([-100.0] * 3 + [0.0, 0.0], np.float32), np.array([100.0] * 3 + [1.0, 1.0], np.float32)
    )
    venv.reset()
    actions = np.arange(8, dtype=np.float32).reshape(4, 2)
    obs, rewards, dones, infos = venv.step(actions)
    for c, e in enumerate(envs):
        [joint] = e.actions
        np.testing.assert_array_equal(joint["a"], actions[2 * c])
        np.testing.assert_array_equal(joint["b"], actions[2 * c + 1])
    np.testing.assert_array_equal(rewards, [1, 2, 1, 2])
    assert dones.all()
    assert [i["agent"] for i in infos] == ["a", "b", "a", "b"]
    assert [i["TimeLimit.truncated"] for i in infos] == [True, True, False, False]
    for j, info in enumerate(infos):
        np.testing.assert_array_equal(info["terminal_observation"], [j % 2, -1, 11, j % 2 == 0, j % 2 == 1])
        np.testing.assert_array_equal(obs[j], [j % 2, -1, 0, j % 2 == 0, j % 2 == 1])  # reset again
    assert all(obs[j] in venv.observation_space for j in range(4))


def test_shared_policy_step_wait_needs_step_async(toy):
    from tpsm_envs.multiagent.shared_policy import SharedPolicyVecEnv

    venv = SharedPolicyVecEnv([toy()])
    venv.reset()
    venv.step(np.zeros((2, 2), np.float32))
    with pytest.raises(gym.error.ResetNeeded):
        venv.step_wait()


def test_shared_policy_attributes_and_methods_go_to_each_sub_environments_copy(toy):
    from tpsm_envs.multiagent.shared_policy import SharedPolicyVecEnv

    envs = [toy(), toy(), toy()]
    for c, e in enumerate(envs):
        e.label = f"copy{c}"
    venv = SharedPolicyVecEnv(envs)
    assert venv.get_attr("label") == ["copy0", "copy0", "copy1", "copy1", "copy2", "copy2"]
    assert venv.get_attr("label", indices=[3, 4]) == ["copy1", "copy2"]
    venv.set_attr("label", "x", indices=[2])
    assert [e.label for e in envs] == ["copy0", "x", "copy2"]
    venv.env_method("reset", indices=[4, 5], seed=3)  # once per sub-environment: twice on copy 2
    assert [len(e.resets) for e in envs] == [0, 0, 2]
    assert venv.env_is_wrapped(gym.Wrapper, indices=[0, 5]) == [False, False]


def test_shared_policy_images_one_per_copy_only_for_rgb_array(toy):
    from tpsm_envs.multiagent.shared_policy import SharedPolicyVecEnv

    assert SharedPolicyVecEnv([toy(), toy()]).get_images() == [None, None]
    images = SharedPolicyVecEnv([toy(render_mode="rgb_array"), toy(render_mode="rgb_array")]).get_images()
    assert len(images) == 2 and all(i.shape == (2, 2, 3) for i in images)


def test_shared_policy_refuses_other_agents_and_non_flat_observations(toy):
    from tpsm_envs.multiagent.shared_policy import SharedPolicyVecEnv

    other = toy()
    other.possible_agents = ["a", "c"]
    with pytest.raises(ConfigurationError, match=r"^envs: every copy must have the agents \['a', 'b'\]"):
        SharedPolicyVecEnv([toy(), other])
    wide = toy()
    wide.observation_space = lambda agent: gym.spaces.Box(-1.0, 1.0, (2, 2), np.float32)
    with pytest.raises(ConfigurationError, match=r"^envs: needs flat Box observations"):
        SharedPolicyVecEnv([wide])
    bounds = toy()
    bounds.observation_space = lambda agent: (
        gym.spaces.Box(-1.0, 1.0, (3,), np.float32) if agent == "b" else toy().observation_space(agent)
    )
    with pytest.raises(ConfigurationError, match=r"\(observation bounds differ\): a shared policy needs one$"):
        SharedPolicyVecEnv([bounds])


def test_joint_action_maps_the_live_agents_and_passes_deterministic():
    """The rows are those of the live agents, in ``possible_agents`` order, each with its own id."""
    pytest.importorskip("stable_baselines3")
    from tpsm_envs.multiagent.shared_policy import joint_action

    class Model:
        def predict(self, obs, deterministic=True):
            self.seen = (obs.copy(), deterministic)
            return obs[:, :2] * 10.0, None

    model = Model()
    agents = ["a", "b", "c"]
    observations = {"c": np.array([3.0, 4.0], np.float32), "a": np.array([1.0, 2.0], np.float32)}
    actions = joint_action(model, observations, agents, deterministic=False)
    assert set(actions) == {"a", "c"}
    np.testing.assert_array_equal(actions["a"], [10.0, 20.0])
    np.testing.assert_array_equal(actions["c"], [30.0, 40.0])
    np.testing.assert_array_equal(model.seen[0], [[1, 2, 1, 0, 0], [3, 4, 0, 0, 1]])
    assert model.seen[1] is False


# ================================================================ reference engine
def _check_summary_against_recording(eng, before, summary, arr):
    """Every StepSummary field that the recorded ticks determine, computed here."""
    eq, ts = eng.equality, eng.sample_time
    n = len(arr["t"])
    assert summary.ticks == n
    np.testing.assert_allclose(arr["t"], before["t"] + ts * np.arange(n), rtol=0, atol=1e-12)
    assert summary.ds == pytest.approx(summary.s - before["s"], abs=1e-15)
    assert summary.f_ar_min == min(before["f_ar"], arr["f_ar"].min())
    assert summary.regulated == bool(np.any(arr["u_ar"] < 0))
    np.testing.assert_array_equal(summary.active, arr["active"].any(axis=0))
    np.testing.assert_array_equal(summary.active_last, arr["active"][-1])
    assert summary.intervention == pytest.approx(np.mean(np.any(arr["active"] & ~eq, axis=1)))
    mag = np.where(eq, np.abs(arr["phi"]), arr["phi"])
    assert summary.max_excess == pytest.approx(max(0.0, (mag - eng.band_limit).max()), abs=1e-15)
    assert summary.max_sigma_ineq == arr["sigma"][:, ~eq].max()
    assert summary.max_abs_sigma_eq == (np.abs(arr["sigma"][:, eq]).max() if eq.any() else 0.0)
    assert summary.e_sq_sum == pytest.approx(np.sum(eng.weights * arr["e"] ** 2), rel=1e-12)
    after_qdot = np.vstack([arr["qdot"][1:], eng.qdot[None]])  # each tick's qdot after its step
    assert summary.max_abs_qdot == np.abs(after_qdot).max()
    assert summary.peak_amplitude == max(1.0, arr["amplitude"].max())
    np.testing.assert_array_equal(summary.phi, arr["phi"][-1])
    np.testing.assert_array_equal(summary.sigma, arr["sigma"][-1])
    np.testing.assert_array_equal(summary.e, arr["e"][-1])
    # the recorded qddot is the one integrated (no disturbance): exact zero-order hold, eq. (5)
    q, qd, qdd = arr["q"], arr["qdot"], arr["qddot"]
    np.testing.assert_allclose(q[1:], q[:-1] + ts * qd[:-1] + 0.5 * ts**2 * qdd[:-1], rtol=0, atol=1e-13)
    np.testing.assert_allclose(qd[1:], qd[:-1] + ts * qdd[:-1], rtol=0, atol=1e-12)


def test_reference_summary_is_what_its_ticks_recorded_wall():
    """From the start (f_ar rising from f_ar0, nothing active) into the wall (active, regulated)."""
    from tpsm_envs.engine import ReferenceEngine

    eng = ReferenceEngine(wall_scenario())
    rec = Recorder(1000, eng.n, eng.k, eng.m)
    for ticks in (150, 850):  # the wall is active from ~0.25 s
        before = {"t": eng.t, "s": eng.s, "f_ar": eng.f_ar}
        start = rec.size
        summary = eng.run(ticks, recorder=rec)
        arr = {k: v[start:] for k, v in rec.arrays().items()}
        _check_summary_against_recording(eng, before, summary, arr)
    assert rec.size == 1000 and np.all(np.diff(rec.arrays()["t"]) > 0)  # two runs, one series
    assert summary.active.any() and summary.intervention > 0
    with pytest.raises(ConfigurationError, match=r"^recorder: has room for 0 more ticks, not 1$"):
        eng.run(1, recorder=rec)


def test_reference_summary_is_what_its_ticks_recorded_planar():
    """The planar task (equality rows: the rigid bar), a set-point offset held, reference engine."""
    env = gym.make(PLANAR, backend="reference", action_mode="reference")
    env.reset(seed=0)
    eng = env.unwrapped.engine
    assert eng.equality.any() and not np.all(eng.weights == 1.0)
    action = np.where(np.arange(env.action_space.shape[0]) % 2 == 0, 1.0, -1.0).astype(np.float32)
    command, _ = env.unwrapped._command(action)
    eng.run(160, command)
    rec = Recorder(40, eng.n, eng.k, eng.m)
    before = {"t": eng.t, "s": eng.s, "f_ar": eng.f_ar}
    summary = eng.run(40, command, recorder=rec)
    arr = rec.arrays()
    assert -arr["sigma"][:, eng.equality].min() > arr["sigma"][:, eng.equality].max()  # |sigma_eq| from below
    _check_summary_against_recording(eng, before, summary, arr)


def test_a_run_of_no_ticks():
    """StepSummary: ``peak_amplitude`` is 1 when no tick ran, ``max_sigma_ineq`` NaN; nothing moves."""
    from tpsm_envs.engine import ReferenceEngine

    eng = ReferenceEngine(wall_scenario())
    last = eng.run(7)
    state = eng.get_state()
    s = eng.run(0)
    assert s.ticks == 0 and s.ds == 0.0 and s.intervention == 0.0 and s.peak_amplitude == 1.0
    assert math.isnan(s.max_sigma_ineq) and s.max_excess == 0.0
    np.testing.assert_array_equal(s.phi, last.phi)  # the phi of the last tick is kept
    np.testing.assert_array_equal(eng.get_state()["phi"], last.phi)
    after = eng.get_state()
    for key in ("q", "qdot", "phi"):
        np.testing.assert_array_equal(after[key], state[key])


def test_recorder_arrays_are_trimmed_and_nbytes_counts_every_field():
    """nbytes at full capacity: per tick 3n + 2k + 2m + 6 floats (t, q, qdot, qddot, s, sdot,
    f_ar, u_ar, e, edot, phi, sigma, amplitude) and m + 1 booleans (active, aborted)."""
    from tpsm_envs.engine import ReferenceEngine

    n, k, m, c = 2, 2, 2, 10
    rec = Recorder(c, n, k, m)
    assert rec.nbytes == c * (8 * (3 * n + 2 * k + 2 * m + 6) + m + 1)
    eng = ReferenceEngine(wall_scenario())
    eng.run(3, recorder=rec)
    arr = rec.arrays()
    assert set(arr) == set(Recorder.FIELDS) and all(len(v) == 3 for v in arr.values())


def test_engine_state_copies_are_independent():
    """get_state is a deep copy, and set_state takes a copy: editing either later changes nothing."""
    from tpsm_envs.engine import ReferenceEngine

    eng = ReferenceEngine(wall_scenario())
    eng.run(20)
    state = eng.get_state()
    q, qdot = eng.q, eng.qdot
    state["q"][:] = 9.0
    state["qdot"][:] = 9.0
    np.testing.assert_array_equal(eng.q, q)
    np.testing.assert_array_equal(eng.qdot, qdot)
    state = eng.get_state()
    eng.set_state(state)
    state["q"][:] = 9.0
    state["qdot"][:] = 9.0
    np.testing.assert_array_equal(eng.q, q)
    np.testing.assert_array_equal(eng.qdot, qdot)


def test_engine_excess_is_never_negative_and_takes_equalities_in_magnitude():
    """``max(phi - band, |phi_eq| - band, 0)`` (StepSummary.max_excess)."""
    from tpsm_envs.engine import ReferenceEngine

    eng = ReferenceEngine(wall_scenario())
    assert eng.excess(np.array([-1.0, 0.5 * eng.band_limit])) == 0.0
    assert eng.excess(np.array([-1.0, 3.0 * eng.band_limit])) == pytest.approx(2.0 * eng.band_limit)
    env = gym.make(PLANAR, backend="reference")
    env.reset(seed=0)
    planar = env.unwrapped.engine
    phi = np.where(planar.equality, -3.0 * planar.band_limit, -1.0)
    assert planar.excess(phi) == pytest.approx(2.0 * planar.band_limit)


def test_engine_start_and_ticks_are_checked():
    """Engine.reset: q0 / qdot0 must be n finite numbers (a ConfigurationError naming them, the engine
    unchanged); run: ticks an integer >= 0, not a bool."""
    from tpsm_envs.engine import ReferenceEngine

    eng = ReferenceEngine(wall_scenario())
    eng.run(5)
    state = eng.get_state()
    for kwargs, name in (
        ({"q0": [np.nan, 0.0]}, "q0"),
        ({"qdot0": [0.0, np.inf]}, "qdot0"),
        ({"qdot0": [0.0, 0.0, 0.0]}, "qdot0"),
        ({"q0": [[0.0, 0.0]]}, "q0"),
    ):
        with pytest.raises(ConfigurationError) as err:
            eng.reset(**kwargs)
        assert err.value.parameter == name and str(err.value).startswith(f"{name}: must ")
        np.testing.assert_array_equal(eng.get_state()["q"], state["q"])
        assert eng.t == state["supervisor"].t
    for ticks in (True, -1, 2.0):
        with pytest.raises(ConfigurationError, match=r"^ticks: must be an integer >= 0"):
            eng.run(ticks)


def test_the_path_end_ends_the_run_and_the_next_is_empty():
    """Started near the end of the path: the run ends on the tick s reaches s_end; then no tick runs."""
    from tpsm_envs.engine import ReferenceEngine

    eng = ReferenceEngine(wall_scenario())
    state = eng.get_state()
    state["supervisor"].s = 1.0 - 1e-3  # the path speed is about 1 per second: ~2 ticks from the end
    eng.set_state(state)
    s = eng.run(500)
    assert s.finished and s.s == 1.0 and 0 < s.ticks < 500
    again = eng.run(10)
    assert again.ticks == 0 and again.finished


def test_a_latched_stop_brakes_on_in_the_next_runs_until_rest():
    """A safe stop ends the run on its tick; later runs brake for all their ticks (the stop latched
    earlier), until the joints are at rest; at rest no tick runs."""
    from tpsm_envs.engine import ReferenceEngine

    eng = ReferenceEngine(wall_scenario(wall_system(u_plus=0.05)))
    eng.reset(q0=[0.45, 0.0], qdot0=[0.4, 0.0])  # towards the wall, u1+ far too small to hold it
    state = eng.get_state()
    rec = Recorder(400, eng.n, eng.k, eng.m)
    s = eng.run(400, recorder=rec)
    assert s.aborted and s.reason == "excursion" and s.ticks < 400 and not s.stopped
    active = rec.arrays()["active"] & ~eng.equality
    assert s.intervention == pytest.approx(np.mean(active.any(axis=1)))  # of the ticks run
    assert s.intervention > 0
    # until_stopped through advance: the same call brakes on to rest within its ticks
    after = eng.get_state()
    eng.set_state(state)
    braked = eng.advance(2000, 1.0, None, until_stopped=True)
    assert braked.aborted and braked.stopped and braked.ticks > s.ticks
    eng.set_state(after)
    s = eng.run(50)
    assert s.ticks == 50 and not s.stopped
    s = eng.run(5000)
    assert s.stopped and s.ticks < 5000
    assert eng.run(10).ticks == 0


@pytest.mark.parametrize("field", ["q", "qdot"])
def test_a_nonfinite_state_stops_alike_on_both_engines(field):
    """The fast engine is the same tick compiled: a NaN in the state gives the same summary, braking
    or not, on the reference engine."""
    from tpsm_envs.engine import ReferenceEngine
    from tpsm_envs.fast import FastEngine

    env = gym.make(PLANAR, backend="reference")
    env.reset(seed=0)
    sc = env.unwrapped.scenario
    ref, fast = ReferenceEngine(sc), FastEngine(sc)
    for eng in (ref, fast):
        eng.run(20)
        state = eng.get_state()
        state[field] = np.array(state[field], dtype=float)
        state[field][0] = np.nan
        eng.set_state(state)
    for until_stopped in (False, True):
        a, b = ref.run(10, until_stopped=until_stopped), fast.run(10, until_stopped=until_stopped)
        assert (a.ticks, a.aborted, a.reason, a.stopped) == (b.ticks, b.aborted, b.reason, b.stopped)
        assert a.max_abs_qdot == pytest.approx(b.max_abs_qdot, rel=1e-12)
