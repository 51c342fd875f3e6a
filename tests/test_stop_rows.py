"""Which level-1 rows caused a safe stop (Section 5.3.1), on both engines and in the environments.

``Supervisor.tick`` reports the cause on the latching tick (``TickInfo.stop_rows``) and keeps it
in ``SupervisorState.stop_rows``; the engines expose it as ``Engine.stop_rows`` (the compiled
kernel records it in its state row) and the environments as ``info["shield"]["stop_rows"]``.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import tpsm_envs  # noqa: F401  (registration)
from tpsm_envs import scenarios
from tpsm_envs.backends import make_engine
from tpsm_envs.engine import Recorder, ReferenceEngine, integrate
from tpsm_envs.fast import FastEngine
from tpsm_envs.fast.engine import BatchEngine
from tpsm_envs.scenarios import SinusoidalDisturbance
from tpsm_envs.supervisor import AbortReason

ENGINES = ("reference", "fast")


def _run_to_stop(sc, engine: str, ticks: int):
    eng = make_engine(sc, engine)
    assert not eng.stop_rows.any() and eng.stop_row_names() == []
    rec = Recorder(ticks, eng.n, eng.k, eng.m)
    with np.errstate(all="ignore"):
        summary = eng.run(ticks, recorder=rec)
    return eng, summary, rec.arrays()


def _pushed_puma():
    dist = SinusoidalDisturbance(amplitude=(100.0,) * 12, frequency=(1.0,) * 12, phase=(0.0,) * 12)
    return scenarios.make("puma", disturbance=dist, max_amplitude=1.0)


@pytest.mark.parametrize("engine", ENGINES)
def test_an_excursion_names_the_rows_beyond_the_excursion_limit(engine):
    """A disturbance far beyond eq. (20) pushes PUMA's rows out of the band: the stop's rows are
    exactly those whose phi (|phi| for an equality) passed the excursion limit on the latching
    tick, and they are not the whole level 1."""
    sc = _pushed_puma()
    eng, summary, rec = _run_to_stop(sc, engine, 4_000)
    assert summary.reason == AbortReason.EXCURSION
    latch = int(np.flatnonzero(rec["aborted"])[0])
    phi = rec["phi"][latch]
    eq = sc.supervisor.level1.equality
    beyond = np.where(eq, np.abs(phi), phi) > sc.supervisor.excursion_limit
    assert beyond.any() and not beyond.all()
    np.testing.assert_array_equal(eng.stop_rows, beyond)
    names = np.asarray(sc.supervisor.level1.row_names)
    assert eng.stop_row_names() == list(names[beyond])


@pytest.mark.parametrize("engine", ENGINES)
def test_level1_infeasible_names_the_rows_of_the_solve_that_missed(engine):
    """PUMA with lambda = 0.1 on level 1 (docs/reproduction.md) misses its rigid-body rows by
    60-71 % of u1+ from the first tick (test_reliability): the stop's rows are the active set of
    that solve, the six rigid-body equalities among them."""
    sc = scenarios.make("puma", damping=(0.1, 0.1, 0.1))
    eng, summary, _ = _run_to_stop(sc, engine, 50)
    assert summary.reason == AbortReason.LEVEL1_INFEASIBLE
    names = eng.stop_row_names()
    assert {n for n in sc.supervisor.level1.row_names if n.startswith("rigid.")} <= set(names)


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize(("field", "joint", "every_row"), [("q", 4, False), ("qdot", 1, True)])
def test_nonfinite_names_the_rows_whose_phi_is_not_finite(engine, field, joint, every_row):
    """A NaN joint position of the planar task: the stop's rows are those whose phi or L_g phi is
    not finite, the rows that read that joint (robot B's second joint: the bar rows and robot
    B's later points), and no others. An infinite joint speed makes every phi NaN (eq. 24's
    grad sigma . qdot has 0 * inf terms), so every row."""
    sc = scenarios.make("planar")
    eng = make_engine(sc, engine)
    eng.run(50)
    state = eng.get_state()
    state[field] = state[field].copy()
    state[field][joint] = np.nan if field == "q" else np.inf
    eng.set_state(state)
    with np.errstate(all="ignore"):
        summary = eng.run(5)
        sup = sc.supervisor
        rows = sup.level1.rows(sup.context(state["q"], state["qdot"], eng.t - sc.sample_time))
    want = ~np.isfinite(rows.phi) | ~np.all(np.isfinite(rows.lg), axis=1)
    assert summary.reason == AbortReason.NONFINITE
    assert want.any() and bool(want.all()) is every_row
    np.testing.assert_array_equal(eng.stop_rows, want)


def test_both_engines_name_the_same_rows_and_keep_them_in_their_state():
    """Fast and reference agree on every reason; the rows travel with get_state / set_state (also
    between the engines), a reset clears them, and a batch reports them per copy."""
    cases = [
        (_pushed_puma(), 4_000),
        (scenarios.make("puma", damping=(0.1, 0.1, 0.1)), 50),
        (scenarios.make("planar", u1_plus=0.05, max_amplitude=1.0), 5_000),
    ]
    for sc, ticks in cases:
        ref, fast = ReferenceEngine(sc), FastEngine(sc)
        with np.errstate(all="ignore"):
            a, b = ref.run(ticks), fast.run(ticks)
        assert a.aborted and b.aborted and a.reason == b.reason
        np.testing.assert_array_equal(ref.stop_rows, fast.stop_rows)
        assert ref.stop_rows.any()
        other = FastEngine(sc)
        other.set_state(ref.get_state())
        np.testing.assert_array_equal(other.stop_rows, ref.stop_rows)
        back = ReferenceEngine(sc)
        back.set_state(fast.get_state())
        np.testing.assert_array_equal(back.stop_rows, ref.stop_rows)
        assert fast.get_state()["supervisor"].stop_rows.tolist() == ref.stop_rows.tolist()
        fast.reset()
        ref.reset()
        assert not fast.stop_rows.any() and not ref.stop_rows.any()
        assert fast.get_state()["supervisor"].stop_rows is None
    sc = _pushed_puma()
    batch = BatchEngine([sc, scenarios.make("puma")])
    with np.errstate(all="ignore"):
        batch.run(4_000)
    ref = ReferenceEngine(sc)
    with np.errstate(all="ignore"):
        ref.run(4_000)
    assert batch.stop_rows.shape == (2, ref.m)
    np.testing.assert_array_equal(batch.stop_rows[0], ref.stop_rows)
    assert not batch.stop_rows[1].any()


def test_the_supervisor_keeps_the_latching_ticks_rows_in_its_state():
    """SupervisorState.stop_rows is None until the stop and then TickInfo.stop_rows of the latching
    tick, kept while the brake runs (later ticks report None)."""
    sc = scenarios.make("planar", u1_plus=0.05, max_amplitude=1.0)
    sup = sc.supervisor
    state = sup.initial_state(sc.q0, sc.qdot0)
    q, qdot = sc.q0.copy(), sc.qdot0.copy()
    latched = None
    for _ in range(5_000):
        info = sup.tick(state, q, qdot)
        if info.stop_rows is not None:
            latched = info.stop_rows.copy()
        elif latched is None:
            assert state.stop_rows is None
        else:
            np.testing.assert_array_equal(state.stop_rows, latched)
            break
        q, qdot = integrate(q, qdot, info.qddot, sc.sample_time)
    assert latched is not None and latched.any()
    assert state.stop_rows is not latched


@pytest.mark.parametrize("backend", ENGINES)
def test_the_environment_reports_the_stop_rows(backend):
    """info["shield"]["stop_rows"]: empty on reset and on every step before the stop, then the
    engine's stop_row_names() (a tuple), on the terminating step."""
    env = gym.make("tpsm_envs/PlanarBarCarry-v0", backend=backend)
    _, info = env.reset(seed=0, options={"disturbance_amplitude": 200.0})
    assert info["shield"]["stop_rows"] == ()
    for _ in range(100):
        _, _, terminated, _, info = env.step(np.zeros(env.action_space.shape, dtype=np.float32))
        if terminated:
            break
        assert info["shield"]["stop_rows"] == ()
    shield = info["shield"]
    assert terminated and shield["reason"] == "excursion"
    assert isinstance(shield["stop_rows"], tuple) and shield["stop_rows"]
    assert list(shield["stop_rows"]) == env.unwrapped.engine.stop_row_names()


def test_simulate_metrics_and_the_report_name_the_stop_rows():
    """The Appendix as written on the 3R task (docs/reproduction.md, deviation 1): the safe stop is
    an excursion of x_max[4], the end of robot 2's first link. The Trajectory, metrics.json and
    report.md's tables say so; the committed planar report has it."""
    from pathlib import Path

    from tpsm_envs import simulate
    from tpsm_envs.reproduce import _stop_text, metrics

    tr = simulate(scenarios.make("planar", literal=True), duration=1.0)
    assert tr.reason == AbortReason.EXCURSION and tr.stop_rows == ["x_max[4]"]
    m = metrics(tr)
    assert m["stop_rows"] == ["x_max[4]"]
    assert (
        _stop_text(m["reason"], m["stop_rows"], m["t_safe_stop"])
        == f"excursion of x_max[4] at {m['t_safe_stop']:.3f} s"
    )
    assert _stop_text("", []) == "none" and _stop_text("nonfinite", []) == "nonfinite"
    six = [f"rigid.{c}" for c in "Luvabg"]
    assert _stop_text("level1_infeasible", six) == "level1_infeasible of rigid.L, rigid.u, rigid.v, +3 more"
    report = (Path(__file__).resolve().parents[1] / "docs" / "reproduction" / "planar" / "report.md").read_text()
    assert "| Appendix as written | none | excursion of x_max[4] at 0.603 s |" in report
    assert simulate(scenarios.make("planar"), duration=0.2).stop_rows == []
