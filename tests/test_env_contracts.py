"""Contracts of the environment layer that no other test pinned.

Found by a mutation audit of tpsm_envs/envs, tpsm_envs/multiagent and the scenario
parameters (80 mutants, 22 that no test caught): each test here fails on the code with
one such change (a scale, a sign, a missing check, swapped flags) and passes on the
package as documented in the environments' docstrings, docs/envs.md and docs/multiagent.md.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from helpers import neutral

import tpsm_envs  # noqa: F401  (registers the ids)
from tpsm_envs import scenarios
from tpsm_envs.envs import ENV_IDS, SafetyGymnasiumWrapper
from tpsm_envs.errors import ConfigurationError
from tpsm_envs.multiagent import bar_carry_v0

PLANAR, PUMA = ENV_IDS
FAST_DT = 0.002


def make(env_id, **kwargs):
    """The environment on the reference engine at a short control step, unless told otherwise."""
    kwargs.setdefault("backend", "reference")
    kwargs.setdefault("control_dt", FAST_DT)
    return gym.make(env_id, **kwargs)


# obs "sdot/sdot_max" divides by sdot_max (all tests ran with sdot_max = 1)
def test_speed_observation_is_a_fraction_of_sdot_max():
    env = make(PLANAR, scenario_overrides={"sdot_max": 0.5}).unwrapped
    obs, info = env.reset()
    i = env.observation_names.index("sdot/sdot_max")
    for _ in range(40):
        s_prev = info["s"]
        obs, _, _, _, info = env.step(neutral(env))
    expected = (info["s"] - s_prev) / (info["ticks"] * env.scenario.sample_time * 0.5)
    assert expected > 0.9  # f_AR has reached ~1: the path moves at ~sdot_max = 0.5 /s
    assert obs[i] == pytest.approx(expected, rel=1e-5)


# reset's edot is -(J qdot0); every test started at rest (qdot0 = 0)
def test_reset_edot_is_the_rate_of_the_error_from_a_moving_start():
    qdot0 = np.array([0.05, -0.03, 0.02, 0.04, -0.01, 0.03])
    env = make(PLANAR, scenario_overrides={"qdot0": tuple(qdot0)}).unwrapped
    obs, _ = env.reset()
    sup, q = env.scenario.supervisor, env.engine.q.copy()
    h = 1e-6

    def v(qq):
        return np.asarray(sup.tracking.coordination(sup.context(qq, qdot0, 0.0))[0], dtype=float)

    # e = v_ref(s) - v with s at rest at t = 0 (f_AR(0) = 0): edot = -dv/dt along qdot0
    expected = -(v(q + h * qdot0) - v(q - h * qdot0)) / (2 * h)
    assert np.max(np.abs(expected)) > 0.01
    ed = slice(env.observation_names.index("edot_x"), env.observation_names.index("edot_x") + 3)
    np.testing.assert_allclose(obs[ed], expected, rtol=1e-4, atol=1e-7)


# info["progress"] is s / s_end (the value was never compared)
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_progress_is_s_over_s_end(env_id):
    env = make(env_id).unwrapped
    env.reset()
    for _ in range(5):
        info = env.step(neutral(env))[4]
    assert info["s"] > 0
    assert info["progress"] == pytest.approx(info["s"] / env.scenario.s_end, rel=1e-12)


# seed -1 is refused by the env's own check
def test_seed_minus_one_is_refused():
    env = make(PLANAR)
    with pytest.raises(ConfigurationError, match=r"^seed: must be >= 0, got -1"):
        env.reset(seed=-1)


# a negative reward weight is refused
@pytest.mark.parametrize("name", ["progress_weight", "tracking_weight", "intervention_weight", "time_weight"])
def test_negative_weights_are_refused(name):
    with pytest.raises(ConfigurationError, match=rf"^{name}: must be a finite number >= 0"):
        make(PLANAR, **{name: -1.0})


# obstacle_radius is checked (and named) by the env
@pytest.mark.parametrize("bad", [-0.1, True])
def test_bad_obstacle_radius_is_named(bad):
    with pytest.raises(ConfigurationError, match=r"^obstacle_radius: must be a finite number > 0"):
        make(PUMA, obstacle_radius=bad)
    env = make(PUMA)
    with pytest.raises(ConfigurationError, match=r"^obstacle_radius: must be a finite number > 0"):
        env.reset(options={"obstacle_radius": bad})


# a control_dt below Ts/2 rounds to zero ticks and is refused (even a tiny one)
@pytest.mark.parametrize("dt", [1e-10, 1e-12])
def test_control_dt_of_zero_ticks_is_refused(dt):
    with pytest.raises(ConfigurationError, match=r"^control_dt: must be a whole multiple"):
        make(PLANAR, control_dt=dt)


def _safe_stopping_env():
    # eq. (20) far too weak: the planar episode ends in an excursion safe stop (as test_termination_on_safe_stop)
    return make(PLANAR, scenario_overrides={"u1_plus": 0.05, "max_amplitude": 1.0})


# the wrapper's cost is info["cost"], violation included
def test_safety_wrapper_cost_includes_the_violation():
    env = SafetyGymnasiumWrapper(_safe_stopping_env())
    env.reset(seed=0)
    for _ in range(200):
        _, _, cost, terminated, _, info = env.step(neutral(env))
        if terminated:
            break
    assert terminated and info["cost_terms"]["violation"] == 1.0
    assert cost == info["cost"] == info["cost_terms"]["intervention"] + 1.0


# terminated and truncated in their places
def test_safety_wrapper_keeps_terminated_and_truncated_apart():
    env = SafetyGymnasiumWrapper(make(PLANAR, max_episode_steps=1))
    env.reset(seed=0)
    out = env.step(neutral(env))
    assert out[3] is False and out[4] is True
    env = SafetyGymnasiumWrapper(make(PLANAR, scenario_overrides={"s_end": 0.002}))
    env.reset(seed=0)
    for _ in range(100):
        out = env.step(neutral(env))
        if out[3] or out[4]:
            break
    assert out[3] is True and out[4] is False and out[5]["is_success"]


# an episode that ends on its last allowed cycle is terminated, not truncated
def test_termination_on_the_max_cycles_cycle_is_not_a_truncation():
    kw = {"backend": "reference", "control_dt": FAST_DT, "scenario_overrides": {"s_end": 0.002}}

    def neutral_actions(env):
        return {a: np.array([1.0, 0.0, 0.0], dtype=np.float32) for a in env.agents}

    env = bar_carry_v0.parallel_env("planar", **kw)
    env.reset(seed=0)
    cycles = 0
    while env.agents:
        _, _, terms, truncs, _ = env.step(neutral_actions(env))
        cycles += 1
    assert all(terms.values()) and not any(truncs.values()) and cycles > 1
    env = bar_carry_v0.parallel_env("planar", max_cycles=cycles, **kw)
    env.reset(seed=0)
    for _ in range(cycles):
        _, _, terms, truncs, _ = env.step(neutral_actions(env))
    assert all(terms.values()) and not any(truncs.values()) and env.agents == []


# planar parameter checks at their edges
@pytest.mark.parametrize(
    ("overrides", "parameter"),
    [({"theta_max": np.pi / 2}, "theta_max"), ({"y_min": np.nan}, "y_min"), ({"y_min": np.inf}, "y_min")],
)
def test_planar_parameter_edges(overrides, parameter):
    with pytest.raises(ConfigurationError) as err:
        scenarios.make("planar", **overrides)
    assert err.value.parameter == parameter


# the PUMA safety margin d_sm is checked
@pytest.mark.parametrize("bad", [-0.1, np.nan, "wide"])
def test_puma_d_sm_is_checked(bad):
    with pytest.raises(ConfigurationError) as err:
        scenarios.make("puma", d_sm=bad)
    assert err.value.parameter == "d_sm"


# the params objects validate on construction (scenarios.make's SupervisorConfig re-checks later,
# so only a direct construction shows it); and a zero entry is not positive
@pytest.mark.parametrize("cls_name", ["PlanarBarParams", "PumaBarParams"])
@pytest.mark.parametrize(
    ("overrides", "parameter"),
    [({"level1_tolerance": 1.0}, "level1_tolerance"), ({"damping": (1e-3, 0.1, 0.1, 0.1)}, "damping")],
)
def test_params_refuse_on_construction(cls_name, overrides, parameter):
    cls = getattr(scenarios, cls_name)
    with pytest.raises(ConfigurationError) as err:
        cls(**overrides)
    assert err.value.parameter == parameter


@pytest.mark.parametrize(
    ("name", "overrides", "parameter"),
    [
        ("planar", {"links": (1.0, 0.0, 1.0)}, "links"),
        ("planar", {"qdot_max": (4.5, 7.9, 0.0, 7.6, 8.7, 6.8)}, "qdot_max"),
    ],
)
def test_zero_entries_are_not_positive(name, overrides, parameter):
    with pytest.raises(ConfigurationError) as err:
        scenarios.make(name, **overrides)
    assert err.value.parameter == parameter


# info["shield"]["active"] (any tick), ["active_last"] (last tick) and ["f_ar_min"]
# (minimum over the ticks, from the step's start) against a Recorder of the same ticks
@pytest.mark.parametrize("backend", ["reference", "fast"])
def test_active_sets_and_f_ar_min_are_those_of_the_ticks(backend):
    from tpsm_envs.engine import Recorder

    env = make(
        PLANAR, backend=backend, control_dt=0.02, disturbance_amplitude=1.0, scenario_overrides={"theta_max": 0.02}
    ).unwrapped
    env.reset(seed=3)
    env.action_space.seed(7)
    names = np.array(env.row_names, dtype=object)
    ineq = ~np.asarray(env.scenario.supervisor.level1.equality, dtype=bool)
    differ = f_differ = 0
    for _ in range(30):
        action = env.action_space.sample()
        command, _ = env._command(action)
        state, f0 = env.engine.get_state(), float(env.engine.f_ar)
        rec = Recorder(env.ticks_per_step, env.n, env.k, env.m)
        env.engine.run(env.ticks_per_step, command, recorder=rec, until_stopped=True)
        env.engine.set_state(state)
        _, _, terminated, _, info = env.step(action)
        a = rec.active[: rec.size]
        expected_any, expected_last = tuple(names[a.any(axis=0) & ineq]), tuple(names[a[-1] & ineq])
        sh = info["shield"]
        assert sh["active"] == expected_any and sh["active_last"] == expected_last
        assert sh["f_ar_min"] == pytest.approx(min(f0, float(rec.f_ar[: rec.size].min())), abs=1e-12)
        differ += expected_any != expected_last
        f_differ += sh["f_ar_min"] < sh["f_ar"] - 1e-9
        if terminated:
            break
    assert differ >= 1 and f_differ >= 1  # the steps tell the three quantities apart


# a bool qdot_max is refused by its own branch, whose message lists the accepted forms;
# without the branch check_positive refuses it too (same parameter), so only the wording tells them apart
@pytest.mark.parametrize("bad", [True, np.False_])
def test_bool_qdot_max_message_lists_the_accepted_forms(bad):
    with pytest.raises(ConfigurationError, match=r"^qdot_max: must be None, a number or 6 numbers"):
        scenarios.make("planar", qdot_max=bad)
