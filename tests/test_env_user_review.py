"""Environment behaviour a safe-RL user's review found wrong (2026-12-24): an error from an
AsyncVectorEnv worker, bounds on values so large that they lost the tracking error to
round-off or made phi infinite, and the option named when a variation puts the start outside
level 1 (each of these tests fails on the code before its fix); and two documentation
claims checked as written: the PUMA docstring's violation under a disturbance, and the
module-qualified id of docs/envs.md.
"""

from __future__ import annotations

import math
import pickle

import gymnasium as gym
import numpy as np
import pytest
from helpers import add_note, neutral

import tpsm_envs  # noqa: F401  (registers the ids)
from tpsm_envs import scenarios
from tpsm_envs.envs import ENV_IDS
from tpsm_envs.errors import ConfigurationError, InfeasibleStartError

PLANAR, PUMA = ENV_IDS


def make(env_id, **kwargs):
    kwargs.setdefault("backend", "reference")
    kwargs.setdefault("control_dt", 0.002)
    return gym.make(env_id, **kwargs)


# ------------------------------------------------------------------ errors across processes
@pytest.mark.parametrize("cls", [ConfigurationError, InfeasibleStartError])
def test_an_error_copied_from_itself_keeps_its_parameter_and_message(cls):
    """Gymnasium's AsyncVectorEnv re-raises a worker's error as ``type(error)(error)``."""
    err = cls("obstacle_radius", "must be a finite number > 0, got -0.1")
    add_note(err, "a note")
    copy = cls(err)
    assert type(copy) is cls and str(copy) == str(err) == "obstacle_radius: must be a finite number > 0, got -0.1"
    assert (copy.parameter, copy.message, copy.__notes__) == (err.parameter, err.message, ["a note"])
    again = pickle.loads(pickle.dumps(copy))
    assert (again.parameter, again.message, str(again)) == (err.parameter, err.message, str(err))
    with pytest.raises(TypeError, match=r"needs a message"):
        cls("obstacle_radius")
    add_note(copy, "the copy's note")  # notes are the copy's own (a review)
    assert err.__notes__ == ["a note"] and copy.__notes__ == ["a note", "the copy's note"]


def test_an_error_is_not_copied_into_a_subclass():
    with pytest.raises(TypeError, match=r"needs a message"):
        InfeasibleStartError(ConfigurationError("p", "m"))


@pytest.mark.filterwarnings("ignore::UserWarning:gymnasium.vector.async_vector_env")
def test_an_async_vector_env_raises_the_workers_configuration_error():
    envs = gym.vector.AsyncVectorEnv([lambda: make(PLANAR) for _ in range(2)], context="spawn")
    try:
        envs.reset(seed=0)
        with pytest.raises(ConfigurationError, match=r"^options: unknown reset option 'bogus'") as err:
            envs.reset(options={"bogus": 1})
        assert err.value.parameter == "options"
        with pytest.raises(AttributeError):  # docs/envs.md: Gymnasium has shut the workers down
            envs.reset(seed=1)
    finally:
        envs.close(terminate=True)


def test_sb3_keeps_bad_reset_options_until_they_are_replaced():
    """docs/envs.md: after a bad ``set_options`` every ``reset()`` raises, until good options are set."""
    vec_env = pytest.importorskip("stable_baselines3.common.vec_env")
    envs = vec_env.DummyVecEnv([lambda: make(PLANAR)])
    envs.set_options({"bogus": 1})
    for _ in range(2):
        with pytest.raises(ConfigurationError, match=r"^options: unknown reset option 'bogus'"):
            envs.reset()
    envs.set_options({})
    assert envs.reset().shape == (1, *envs.observation_space.shape)
    envs.close()


# ------------------------------------------------------------------ bounds
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_set_point_offsets_are_bounded(env_id):
    """At max_offset_position = 1e20 the tracking error after one step read 0 (round-off)."""
    make(env_id, max_offset_position=10.0, max_offset_angle=math.pi)  # the largest accepted
    with pytest.raises(ConfigurationError, match=r"^max_offset_position: must be <= 10.0 m, got 1e\+20"):
        make(env_id, max_offset_position=1e20)
    with pytest.raises(ConfigurationError, match=r"^max_offset_angle: must be <= pi"):
        make(env_id, max_offset_angle=3.2)


@pytest.mark.parametrize("scenario", ["planar", "puma"])
def test_multi_agent_offsets_are_bounded(scenario):
    from tpsm_envs.multiagent import bar_carry_v0

    with pytest.raises(ConfigurationError, match=r"^max_offset_position: must be <= 10.0 m"):
        bar_carry_v0.parallel_env(scenario, max_offset_position=1e20)


@pytest.mark.parametrize("big", [11.0, 1e200, 1e308])
def test_a_far_initial_error_is_refused_by_name(big, capfd):
    """1e308 raised numpy's LinAlgError (and LAPACK printed to stderr)."""
    match = r"^initial_error\[0\]: is a position error and must lie within 10.0 m"
    with pytest.raises(ConfigurationError, match=match):
        make(PLANAR, initial_error=[big, 0.0, 0.0])
    env = make(PLANAR)
    env.reset(seed=0)
    with pytest.raises(ConfigurationError, match=match):
        env.reset(options={"initial_error": [big, 0.0, 0.0]})
    assert "DLASCL" not in capfd.readouterr().err
    env.step(neutral(env))  # the episode before the failed reset goes on


@pytest.mark.parametrize("name", ["obstacle_center", "obstacle_velocity", "base_B"])
def test_puma_positions_are_bounded(name):
    """An obstacle at 1e200 m made the collision rows' phi -inf: a 'nonfinite' stop on tick 0."""
    with pytest.raises(ConfigurationError, match=rf"^{name}: entries must be within \+-1e\+06"):
        scenarios.params_for("puma", **{name: (0.0, 1e200, 0.0)})
    scenarios.params_for("puma", obstacle_center=(0.0, 1e5, 0.0))  # far, and accepted


def test_a_far_obstacle_option_is_refused_and_a_far_one_within_the_bound_is_no_obstacle():
    env = make(PUMA)
    env.reset(seed=0)
    with pytest.raises(ConfigurationError, match=r"^obstacle_center: entries must be within"):
        env.reset(options={"obstacle_center": (0.0, 1e200, 0.0)})
    env.reset(seed=0, options={"obstacle_center": (0.0, 1e5, 0.0)})
    _, _, terminated, _, info = env.step(neutral(env))
    assert not terminated and info["shield"]["reason"] == "" and info["cost_terms"]["violation"] == 0.0


# ------------------------------------------------------------------ the variation named
def test_a_sphere_grown_onto_the_bar_is_named_as_the_cause():
    """It named the scenario's start, qA0/qB0, which the user did not change."""
    match = r"^obstacle_radius: puts the start outside level 1: collision\[P1\]"
    with pytest.raises(InfeasibleStartError, match=match) as err:
        make(PUMA, obstacle_radius=0.6)
    assert err.value.parameter == "obstacle_radius"
    env = make(PUMA)
    env.reset(seed=0)
    with pytest.raises(InfeasibleStartError, match=r"^obstacle_radius: .*\(with obstacle_center\): collision"):
        env.reset(options={"obstacle_radius": 0.6, "obstacle_center": (0.0, 0.96, 0.2)})
    # an option passed at its current value is not named (a review)
    with pytest.raises(InfeasibleStartError, match=r"^obstacle_radius: puts the start outside level 1: collision"):
        env.reset(options={"obstacle_center": (0.0, 0.95, 0.2), "obstacle_radius": 0.6})
    env.step(neutral(env))


def test_a_start_the_overrides_put_outside_level_1_is_not_blamed_on_the_sphere():
    """A review: with a harmless obstacle_radius beside a bad start in scenario_overrides,
    the error named obstacle_radius for rigid-body rows the sphere has nothing to do with."""
    q_b0 = list(scenarios.params_for("puma").qB0)
    q_b0[0] += 0.3
    bad = {"scenario_overrides": {"qB0": tuple(q_b0)}}
    for kwargs in ({}, {"obstacle_radius": 0.2}):
        with pytest.raises(InfeasibleStartError, match=r"^qA0/qB0: start state is outside level 1: rigid") as err:
            make(PUMA, **bad, **kwargs)
        assert err.value.parameter == "qA0/qB0"


# ------------------------------------------------------------------ the PUMA docstring
def test_puma_violation_under_a_disturbance_as_its_docstring_says():
    """The docstring said that with the shield working violation is always 0; a disturbance
    can push a row past the band by its one-sample term (eq. 41), reported as a violation."""
    env = make(PUMA, backend="auto", control_dt=0.02, disturbance_amplitude=2.0)
    env.reset(seed=20)
    _, _, terminated, _, info = env.step(neutral(env))
    assert info["cost_terms"]["violation"] == 1.0 and not terminated
    assert 0.0 < info["shield"]["max_excess"] < 1e-4
    plain = make(PUMA, backend="auto", control_dt=0.02)
    plain.reset(seed=20)
    assert plain.step(neutral(plain))[4]["cost_terms"]["violation"] == 0.0
    assert np.isfinite(info["shield"]["max_excess"])


def test_the_module_qualified_id_makes_the_env_in_a_fresh_interpreter():
    """docs/envs.md: a worker that has not imported the package (spawn) uses this form."""
    import subprocess
    import sys

    code = "import gymnasium as gym; print(gym.make('tpsm_envs:tpsm_envs/PlanarBarCarry-v0').spec.id)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=300)
    assert out.stdout.strip() == "tpsm_envs/PlanarBarCarry-v0"


def test_a_two_dimensional_vector_is_refused():
    """A (1, 3) initial_error was read as its three entries (a review); so was a (1, 6) qA0."""
    with pytest.raises(
        ConfigurationError, match=r"^initial_error: must be 3 numbers in one dimension, got shape \(1, 3\)"
    ):
        make(PLANAR, initial_error=[[-0.1, -0.2, 0.0]])
    q_a0 = np.array(scenarios.params_for("puma").qA0)
    with pytest.raises(ConfigurationError, match=r"^qA0: must be 6 numbers in one dimension"):
        scenarios.params_for("puma", qA0=q_a0[None, :])
    make(PLANAR, initial_error=np.array([-0.1, -0.2, 0.0]))  # one dimension: accepted
