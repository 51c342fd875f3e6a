"""The compiled fast path (tpsm_envs.fast) against the NumPy reference, its specification.

How equivalence is tested, and why so. The reference tick is sensitive to
round-off: level 1 chatters (two-sided sliding of the equality rows, eq. 41),
and every tick takes a sign and an active-set decision on phi values of the
size of the band, so a round-off difference that lands on such a decision
changes the command by u_1+ and the trajectories separate. Measured: moving
q0[0] of the 3R experiment by ONE ulp makes the reference itself differ from
itself by 0.28 rad in q before the end of the run (and by 10 rad/s^2 in qddot
at the first tick), while s(t) stays identical. No reimplementation can match
a free-running 3R trajectory tightly everywhere. So:

1. Re-synchronised windows, the tight test: the reference run is cut into
   windows of ``WINDOW`` ticks; at each window start the fast engine takes
   the reference's full state (``set_state``; both engines share the state
   format) and runs the window. Over every tick of both paper experiments
   the active set must be identical and q, qdot, qddot, phi, f_AR and s
   within the tolerances below. The deviation measured on this machine is
   written next to each tolerance; the tolerances leave headroom for other
   CPUs and NumPy/BLAS builds (different summation orders and FMA use).
2. Free runs: PUMA follows the reference free-running to ~2e-9 rad over all
   50,125 ticks with identical active sets; the 3R run to ~1e-7 rad until
   t ~ 5.5 s and within 7.3e-6 rad to the end (identical active sets on this
   machine; another CPU may separate it, as above). The 3R run is asserted
   tightly until t = 4.5 s only, and after that to finish the path within
   0.02 s of the reference.
3. A PUMA run with a sinusoidal disturbance and a moved, moving obstacle,
   windowed as in 1; and both scenarios with joint-speed limits (``qdot_max``)
   low enough to engage, windowed.

The reference runs (~60 s together on the 2-core machine) are made once per
session by module-scoped fixtures.
"""

from __future__ import annotations

import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pytest

from tpsm_envs import scenarios
from tpsm_envs.engine import Recorder, ReferenceEngine, StepSummary
from tpsm_envs.errors import ConfigurationError
from tpsm_envs.fast import BatchEngine, FastEngine, supports
from tpsm_envs.fast._jit import CACHE_WARNING
from tpsm_envs.fast.engine import UNCACHED_MESSAGE
from tpsm_envs.fast.layout import solve_work_size
from tpsm_envs.fast.linalg import damped_triangular, jacobi_rows, lq_pivoted, solve_stacked
from tpsm_envs.scenarios import SinusoidalDisturbance, planar_bar, puma_bar
from tpsm_envs.scenarios.base import ContextBuilder
from tpsm_envs.supervisor import AbortReason, Command, JointDamping
from tpsm_envs.supervisor.linalg import priority_solve as reference_priority_solve

#: Ticks per re-synchronised window.
WINDOW = 500

#: Tolerances of the windowed comparison (max over every tick of a run). Measured on
#: this machine (worst of the two paper runs and the disturbed run, all three the
#: 3R run's): q 1.7e-14 rad, qdot 4.8e-13 rad/s, qddot 1.0e-9 rad/s^2 (|qddot| up to
#: ~600), phi 4.6e-14, s and f_AR identical, active sets identical. The tolerances are
#: 1e4 or more above: room for
#: other CPUs and NumPy/BLAS builds (summation order, FMA), still far below any
#: physical scale (the band of eq. 41 is Ts u_1+ = 2e-3 .. 5e-3).
TOL = {"q": 1e-9, "qdot": 1e-8, "qddot": 1e-5, "phi": 1e-9, "s": 1e-12, "f_ar": 1e-12, "sdot": 1e-12, "amplitude": 1e-6}

#: Free-run bounds (see the module docstring). Measured: PUMA q 2.0e-9 rad over the
#: whole run, 3R q ~1e-7 rad until t = 4.5 s, both with identical active sets.
FREE_PUMA_Q = 1e-6
FREE_PLANAR_Q = 1e-5


# ---------------------------------------------------------------- fixtures
def _reference_windows(sc, ticks: int | None = None):
    """Run the reference to the end (or ``ticks``) in windows, keeping each window's start state."""
    eng = ReferenceEngine(sc)
    n_max = ticks or int(np.ceil(2.0 * sc.s_end / sc.supervisor.config.sdot_max / sc.sample_time))
    rec = Recorder(n_max, eng.n, eng.k, eng.m)
    starts, summaries = [], []
    while rec.size < n_max:
        starts.append((rec.size, eng.get_state()))
        summary = eng.run(min(WINDOW, n_max - rec.size), recorder=rec, until_stopped=True)
        summaries.append(summary)
        if summary.finished or summary.stopped or summary.ticks == 0:
            break
    return {"rec": rec.arrays(), "starts": starts, "summaries": summaries}


def _disturbed_puma():
    rng = np.random.default_rng(7)
    dist = SinusoidalDisturbance.random(12, amplitude=2.0, rng=rng, max_frequency=3.0)
    return scenarios.make(
        "puma", obstacle_center=(0.15, 0.95, 0.2), obstacle_velocity=(0.04, 0.0, 0.0), disturbance=dist
    )


@pytest.fixture(scope="module")
def planar():
    return scenarios.make("planar")


@pytest.fixture(scope="module")
def puma():
    return scenarios.make("puma")


@pytest.fixture(scope="module")
def ref_planar(planar):
    return _reference_windows(planar)


@pytest.fixture(scope="module")
def ref_puma(puma):
    return _reference_windows(puma)


@pytest.fixture(scope="module")
def disturbed():
    sc = _disturbed_puma()
    return sc, _reference_windows(sc, ticks=7_500)


# ------------------------------------------------------------ comparisons
def _windowed(sc, ref):
    """Max deviation per field of the fast engine re-synchronised at every window start."""
    fast = FastEngine(sc)
    total = ref["rec"]["t"].size
    rec = Recorder(total, fast.n, fast.k, fast.m)
    worst = dict.fromkeys(TOL, 0.0)
    for (start, state), ref_summary in zip(ref["starts"], ref["summaries"], strict=True):
        fast.set_state(state)
        rec.size = start
        summary = fast.run(ref_summary.ticks, recorder=rec, until_stopped=True)
        assert summary.ticks == ref_summary.ticks
        assert summary.finished == ref_summary.finished
        assert summary.reason == ref_summary.reason
        np.testing.assert_array_equal(summary.active, ref_summary.active)
        assert summary.peak_amplitude == pytest.approx(ref_summary.peak_amplitude, rel=0, abs=TOL["amplitude"])
    got = rec.arrays()
    np.testing.assert_array_equal(got["active"], ref["rec"]["active"], err_msg="active sets differ")
    np.testing.assert_array_equal(got["aborted"], ref["rec"]["aborted"])
    for key in worst:
        worst[key] = float(np.max(np.abs(got[key] - ref["rec"][key])))
    return worst


def _assert_within(worst):
    bad = {k: v for k, v in worst.items() if not v <= TOL[k]}
    assert not bad, f"deviations beyond tolerance: {bad} (tolerances {TOL})"


def test_planar_paper_run_windowed(planar, ref_planar):
    _assert_within(_windowed(planar, ref_planar))


def test_puma_paper_run_windowed(puma, ref_puma):
    _assert_within(_windowed(puma, ref_puma))


def test_disturbed_moving_obstacle_windowed(disturbed):
    sc, ref = disturbed
    assert np.any(ref["rec"]["active"][:, sc.supervisor.level1.groups["collision"]]), "the obstacle must be met"
    _assert_within(_windowed(sc, ref))


@pytest.mark.parametrize(("name", "limit", "ticks"), [("planar", 5.0, 8_000), ("puma", 1.0, 12_500)])
def test_joint_speed_limits_windowed(name, limit, ticks):
    """Level-1 joint-speed rows (``qdot_max``, eqs. 22-23) set below the paper run's fastest joint
    (planar 8.3 rad/s; PUMA 3.7, 2.1 by t = 2.5 s) so they engage: the fast tick follows the
    reference, and the limit holds within the band ``Ts u1+`` (rad/s) on every tick."""
    sc = scenarios.make(name, qdot_max=limit)
    assert supports(sc)
    ref = _reference_windows(sc, ticks=ticks)
    rows = sc.supervisor.level1.groups["joint_speed"]
    assert np.count_nonzero(np.any(ref["rec"]["active"][:, rows], axis=1)) > 50, "the limit must engage"
    assert np.max(np.abs(ref["rec"]["qdot"])) <= limit + sc.supervisor.band_limit
    _assert_within(_windowed(sc, ref))


def test_level_3_damping_windowed():
    """lambda_3 apart from lambda_2 (the defaults damp levels 2 and 3 alike, so an engine that took one
    for the other would pass every other test): the planar task has two joints left for level 3, and
    the two orders move it apart by tenths of a radian in 1.5 s; the fast tick follows the reference in each."""
    ends = []
    for damping in ((1e-3, 0.1, 0.01), (1e-3, 0.01, 0.1)):
        sc = scenarios.make("planar", damping=damping)
        ref = _reference_windows(sc, ticks=3_000)
        _assert_within(_windowed(sc, ref))
        ends.append(ref["rec"]["q"][-1])
    assert np.max(np.abs(ends[0] - ends[1])) > 0.1


def test_eq42_with_and_without_the_equalities_windowed():
    """``count_equalities`` (eq. 42 counting the two-sided rows or not, the literal reading): a joint
    disturbance of 10 rad/s^2 (beyond eq. 20, with eq. 27 as written: ``max_amplitude=1``) pushes
    the bar-length row out of its band on consecutive samples, so the flag changes f_AR (by up to
    0.8 before the excursion stop at ~0.65 s); the fast tick follows the reference with the flag on
    and off."""
    f_ar = []
    for flag in (True, False):
        dist = SinusoidalDisturbance.random(6, amplitude=10.0, rng=np.random.default_rng(3), max_frequency=3.0)
        sc = scenarios.make("planar", count_equalities=flag, disturbance=dist, max_amplitude=1.0)
        ref = _reference_windows(sc, ticks=1_400)
        assert ref["summaries"][-1].reason == "excursion"
        _assert_within(_windowed(sc, ref))
        f_ar.append(ref["rec"]["f_ar"])
    n = min(f_ar[0].size, f_ar[1].size)
    assert np.max(np.abs(f_ar[0][:n] - f_ar[1][:n])) > 0.5


@pytest.mark.parametrize("switching", ["predictive", "current"])
def test_amplitude_ceiling_windowed(switching):
    """The switching-amplitude ceiling (``max_amplitude``, default 5) where it acts: the joint
    disturbance of the test above (10 rad/s^2, beyond eq. 20), with either switching rule. The
    run differs from eq. (27) as written (``max_amplitude=1``; with the predictive rule that one
    ends in an ``excursion`` stop, the default holds every row in the band), and the fast tick
    follows the reference, the reported amplitude (``TickInfo.amplitude``) included."""
    dist = SinusoidalDisturbance.random(6, amplitude=10.0, rng=np.random.default_rng(3), max_frequency=3.0)
    sc = scenarios.make("planar", disturbance=dist, switching=switching)
    ref = _reference_windows(sc, ticks=1_400)
    _assert_within(_windowed(sc, ref))
    as_written = scenarios.make("planar", disturbance=dist, switching=switching, max_amplitude=1.0)
    literal = _reference_windows(as_written, ticks=1_400)
    n = min(ref["rec"]["t"].size, literal["rec"]["t"].size)
    assert np.max(np.abs(ref["rec"]["q"][:n] - literal["rec"]["q"][:n])) > 1e-3
    # TickInfo.amplitude reports it: above 1 (and within the ceiling) where it acts, 1 as written.
    assert 1.0 < np.max(ref["rec"]["amplitude"]) <= 5.0
    assert max(s.peak_amplitude for s in ref["summaries"]) == np.max(ref["rec"]["amplitude"])
    assert np.all(literal["rec"]["amplitude"] == 1.0)
    # One recorded fast run longer than a record chunk (2,048 ticks, run as continued calls): the
    # summary's peak is the recorded maximum (it lies in the first chunk here).
    fast = FastEngine(sc)
    rec = Recorder(5_000, fast.n, fast.k, fast.m)
    summary = fast.run(5_000, recorder=rec)
    amplitude = rec.arrays()["amplitude"]
    assert summary.ticks == 5_000 and summary.peak_amplitude == np.max(amplitude) > 1.0
    if switching == "predictive":
        assert literal["summaries"][-1].reason == "excursion" and not ref["summaries"][-1].aborted
        assert max(s.max_excess for s in ref["summaries"]) == 0.0


def _free_run(sc, ref):
    fast = FastEngine(sc)
    rec = Recorder(ref["rec"]["t"].size, fast.n, fast.k, fast.m)
    fast.run(rec.capacity, recorder=rec, until_stopped=True)
    return rec.arrays()


def test_puma_free_run(puma, ref_puma):
    got, want = _free_run(puma, ref_puma), ref_puma["rec"]
    assert got["t"].size == want["t"].size
    np.testing.assert_array_equal(got["active"], want["active"])
    np.testing.assert_allclose(got["s"], want["s"], rtol=0, atol=TOL["s"])
    np.testing.assert_allclose(got["f_ar"], want["f_ar"], rtol=0, atol=TOL["f_ar"])
    assert np.max(np.abs(got["q"] - want["q"])) <= FREE_PUMA_Q


def test_planar_free_run(planar, ref_planar):
    """Tight until t = 4.5 s, coarse after: from the x-limit phase on, the 3R run's
    path follows round-off (one ulp of q0 moves the reference itself by 3 rad there,
    docs/reproduction.md), so another CPU may separate the two engines. Both must
    finish the path, within 0.02 s of each other."""
    want = ref_planar["rec"]
    fast = FastEngine(planar)
    rec = Recorder(want["t"].size + 2000, fast.n, fast.k, fast.m)
    fast.run(rec.capacity, recorder=rec, until_stopped=True)
    got = rec.arrays()
    n = int(np.sum(want["t"] <= 4.5))
    np.testing.assert_allclose(got["s"][:n], want["s"][:n], rtol=0, atol=TOL["s"])
    np.testing.assert_allclose(got["f_ar"][:n], want["f_ar"][:n], rtol=0, atol=TOL["f_ar"])
    np.testing.assert_array_equal(got["active"][:n], want["active"][:n])
    assert np.max(np.abs(got["q"][:n] - want["q"][:n])) <= FREE_PLANAR_Q
    assert got["s"][-1] == want["s"][-1] == planar.supervisor.tracking.path.s_end
    assert abs(got["t"][-1] - want["t"][-1]) <= 0.02


# ------------------------------------------------- engine interface, batch
def test_step_summaries_match_reference(planar):
    """Every StepSummary field of a few chunked calls, with a command (speed and offset)."""
    ref, fast = ReferenceEngine(planar), FastEngine(planar)
    cmd = Command(speed=0.7, offset=np.array([0.02, -0.01, 0.0]))
    for ticks in (1, 0, 120, 250):
        a, b = ref.run(ticks, cmd), fast.run(ticks, cmd)
        for name in a.__dataclass_fields__:
            va, vb = getattr(a, name), getattr(b, name)
            if (isinstance(va, np.ndarray) and va.dtype == bool) or isinstance(va, (bool, str, int)):
                np.testing.assert_array_equal(vb, va, err_msg=name)
            else:
                np.testing.assert_allclose(vb, va, rtol=1e-9, atol=1e-9, err_msg=name)
    for name in ("t", "s", "f_ar", "aborted", "reason"):
        assert getattr(fast, name) == pytest.approx(getattr(ref, name), abs=1e-12)
    np.testing.assert_allclose(fast.q, ref.q, atol=1e-12)


def _assert_same_summary(a, b):
    """Two StepSummary objects equal bit for bit, field by field, with the same Python types."""
    assert type(a) is type(b)
    for name in a.__dataclass_fields__:
        va, vb = getattr(a, name), getattr(b, name)
        assert type(va) is type(vb), name
        if isinstance(va, np.ndarray):
            assert va.dtype == vb.dtype and va.shape == vb.shape, name
            assert va.tobytes() == vb.tobytes(), name
        else:
            assert va == vb or (va != va and vb != vb), name  # NaN == NaN here


@pytest.mark.parametrize("backend", [ReferenceEngine, FastEngine])
def test_advance_is_run_with_the_command(planar, backend):
    """Engine.advance (the environments' step) gives run(ticks, Command(...)) bit for bit;
    the fast engine's summary (built without the dataclass constructor) equals one that is."""
    a, b = backend(planar), backend(planar)
    for speed, offset, ticks in ((1.0, None, 40), (0.3, np.array([0.05, -0.02, 0.01]), 40), (0.0, None, 7)):
        want = a.run(ticks, Command(speed=speed, offset=offset), until_stopped=True)
        got = b.advance(ticks, speed, offset, until_stopped=True)
        _assert_same_summary(got, want)
        rebuilt = StepSummary(**{name: getattr(got, name) for name in got.__dataclass_fields__})
        _assert_same_summary(got, rebuilt)
    np.testing.assert_array_equal(a.get_state()["q"], b.get_state()["q"])
    with pytest.raises(ConfigurationError):
        b.advance(1, float("nan"), None)
    with pytest.raises(ConfigurationError):
        b.advance(1, 1.0, np.zeros(4))


def test_state_roundtrip_and_exchange(puma):
    ref, fast = ReferenceEngine(puma), FastEngine(puma)
    ref.run(300)
    fast.set_state(ref.get_state())
    snap = fast.get_state()
    a = fast.run(200)
    fast.set_state(snap)
    b = fast.run(200)
    np.testing.assert_array_equal(a.phi, b.phi)  # deterministic from a snapshot
    c = ref.run(200)
    np.testing.assert_allclose(a.phi, c.phi, atol=1e-10)
    assert fast.get_state()["supervisor"].ticks == 500


def test_batch_copies_are_independent(planar):
    """B copies with their own speed, offset, disturbance and start equal B single runs."""
    rng = np.random.default_rng(3)
    dists = [None, SinusoidalDisturbance.random(6, 1.0, rng), SinusoidalDisturbance.random(6, 3.0, rng)]
    speed = np.array([1.0, 0.5, 0.8])
    offset = np.array([[0.0, 0.0, 0.0], [0.05, 0.0, 0.0], [0.0, -0.03, 0.01]])
    batch = BatchEngine(planar, 3, disturbances=dists)
    q0 = planar.q0 + np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    batch.reset(1, q0=q0)
    out = [batch.run(200, speed, offset) for _ in range(2)][-1]
    assert out.ticks.shape == (3,) and out.phi.shape == (3, planar.supervisor.level1.size)
    for i in range(3):
        single = BatchEngine(planar, 1, disturbances=[dists[i]])
        for _ in range(2):
            s = single.run(200, speed[i], offset[i])
        np.testing.assert_array_equal(s.phi[0], out.phi[i])
        np.testing.assert_array_equal(single.q[0], batch.q[i])
        assert out.copy_summary(i).ticks == 200
    assert len({float(x) for x in batch.s}) == 3


def test_batch_reset_subset_and_scenario_list():
    a = scenarios.make("puma")
    b = scenarios.make("puma", obstacle_center=(0.1, 0.9, 0.25), K2p=300.0)
    batch = BatchEngine([a, b])
    batch.run(50)
    q_b = batch.q[1].copy()
    batch.reset([0])
    assert batch.t[0] == 0.0 and batch.t[1] > 0.0
    np.testing.assert_array_equal(batch.q[1], q_b)
    with pytest.raises(ValueError, match="share"):
        BatchEngine([a, scenarios.make("puma", N_cp=5)])


@pytest.mark.parametrize("backend", ["reference", "fast"])
def test_engine_reset_names_a_bad_start_and_changes_nothing(backend):
    """Both engines refuse a bad ``q0`` / ``qdot0`` with an error naming it, before any copy changes."""
    sc = scenarios.make("planar")
    eng = ReferenceEngine(sc) if backend == "reference" else FastEngine(sc)
    eng.run(20)
    q, t = eng.q, eng.t
    for kwargs, parameter in (
        ({"q0": np.zeros(3)}, "q0"),
        ({"q0": np.zeros(3), "qdot0": np.zeros(3)}, "q0"),
        ({"qdot0": [0.0, 0.0]}, "qdot0"),
        ({"q0": "abc"}, "q0"),
        ({"qdot0": [np.nan] * 6}, "qdot0"),
        ({"qdot0": (0.0, 0.0, 0.0, 0.0, 0.0, 3.0)}, "qdot0"),  # the bar turns past its limit at once
    ):
        with pytest.raises(ConfigurationError) as err:
            eng.reset(**kwargs)
        assert err.value.parameter == parameter, kwargs
        np.testing.assert_array_equal(eng.q, q)
        assert eng.t == t
    batch = BatchEngine([sc, sc])
    batch.run(20)
    qs = batch.q.copy()
    with pytest.raises(ConfigurationError, match=r"q0: must have shape \(6,\) or \(2, 6\)"):
        batch.reset(q0=np.zeros((3, 6)))
    bad = np.array([sc.q0, sc.q0])
    bad[1, 5] += 0.5  # copy 1 outside level 1 (bar length): copy 0 must not be reset either
    with pytest.raises(ConfigurationError, match="outside level 1"):
        batch.reset(q0=bad)
    np.testing.assert_array_equal(batch.q, qs)


def test_a_deep_copy_of_a_fast_engine_is_an_independent_engine():
    """copy.deepcopy (found by a review: the copy's state views no longer reached the buffers its
    kernel writes, so it reported no progress and lost its resets). The copy continues bit for bit
    as the original, moves on its own, resets, and keeps a disturbance set after construction."""
    import copy

    sc = scenarios.make("planar")
    eng = FastEngine(sc)
    eng.run(200, Command(speed=0.7))
    twin = copy.deepcopy(eng)
    a, b = eng.run(300, Command(speed=0.7)), twin.run(300, Command(speed=0.7))
    assert a.t == b.t == pytest.approx(0.25)
    np.testing.assert_array_equal(a.phi, b.phi)
    np.testing.assert_array_equal(eng.q, twin.q)
    twin.run(100)
    assert twin.t == pytest.approx(0.3) and eng.t == pytest.approx(0.25)
    twin.reset()
    assert twin.t == 0.0 and twin.run(1).t == pytest.approx(sc.sample_time) and eng.t == pytest.approx(0.25)
    batch = BatchEngine([sc, sc])
    batch.set_disturbance([1], SinusoidalDisturbance(amplitude=(2.0,) * 6, frequency=(1.0,) * 6, phase=(0.0,) * 6))
    batch.run(100)
    other = copy.deepcopy(batch)
    batch.run(400)
    other.run(400)
    np.testing.assert_array_equal(batch.q, other.q)
    assert not np.array_equal(other.q[0], other.q[1])  # the disturbance of copy 1 came along


@pytest.mark.parametrize("name", ["planar", "puma"])
def test_built_scenarios_and_their_engines_pickle_and_continue_identically(name):
    """A known leftover: the built-in scenarios held closures (context, coordination,
    geometry), so a scenario, its supervisor or an engine could not go through pickle (a
    process pool: ``pool.map(simulate, scenarios)``). Both engines now pickle mid-run, the
    disturbance of a batch copy comes along, and the copy continues bit for bit."""
    import pickle

    sc = scenarios.make(name, literal=True)  # not the defaults: the parameters travel too
    again = pickle.loads(pickle.dumps(sc))
    assert again.params == sc.params and supports(again)
    assert again.geometry(again.q0).keys() == sc.geometry(sc.q0).keys()
    for eng in (FastEngine(sc), ReferenceEngine(sc)):
        eng.run(150, Command(speed=0.8))
        twin = pickle.loads(pickle.dumps(eng))
        assert twin.backend == eng.backend
        a, b = eng.run(100, Command(speed=0.8)), twin.run(100, Command(speed=0.8))
        assert a.t == b.t and a.s == b.s
        np.testing.assert_array_equal(a.phi, b.phi)
        np.testing.assert_array_equal(eng.q, twin.q)
        np.testing.assert_array_equal(eng.qdot, twin.qdot)
    n = sc.q0.size
    batch = BatchEngine([sc, sc])
    batch.set_disturbance([1], SinusoidalDisturbance(amplitude=(2.0,) * n, frequency=(1.0,) * n, phase=(0.0,) * n))
    batch.run(50)
    other = pickle.loads(pickle.dumps(batch))
    batch.run(200)
    other.run(200)
    np.testing.assert_array_equal(batch.q, other.q)
    assert not np.array_equal(other.q[0], other.q[1])


def _brake_stages(sc, rec):
    """Which stages of the brake cascade (``Supervisor._brake``) the recorded aborted ticks show:
    below all of level 1, below its equalities only (an inequality with phi > 0 left out
    of the active set), or none (``qddot = -k qdot`` exactly; level 3 would damp it)."""
    aborted = rec["aborted"]
    ineq = ~sc.supervisor.level1.equality
    eq_only = np.any((rec["phi"] > 0.0) & ineq & ~rec["active"], axis=1)
    pure = np.all(rec["qddot"] == -sc.supervisor.config.brake_gain * rec["qdot"], axis=1)
    return {
        "all": bool(np.any(aborted & ~eq_only & ~pure)),
        "eq_only": bool(np.any(aborted & eq_only)),
        "pure": bool(np.any(aborted & pure)),
    }


@pytest.mark.parametrize(("push", "max_amplitude"), [(100.0, 1.0), (200.0, 5.0)])
def test_safe_stop_brake_cascade_matches_reference(push, max_amplitude):
    """A disturbance beyond what u_1+ dominates (eq. 20) trips the safe stop, with eq. (27) as
    written (``max_amplitude=1``) and, twice as strong, with the default ceiling (which it
    saturates: amplitude 5); the brake then keeps all of level 1, its equalities only, or none
    (Supervisor._brake): every stage occurs here, and the fast engine follows the reference
    through them, windowed, the reported amplitude included (1 on the pure brake's ticks)."""
    dist = SinusoidalDisturbance(amplitude=(push,) * 12, frequency=(1.0,) * 12, phase=(0.0,) * 12)
    sc = scenarios.make("puma", disturbance=dist, max_amplitude=max_amplitude)
    with np.errstate(all="ignore"):
        ref = _reference_windows(sc, ticks=4_000)
    assert ref["summaries"][-1].reason == AbortReason.EXCURSION
    assert _brake_stages(sc, ref["rec"]) == {"all": True, "eq_only": True, "pure": True}
    rec = ref["rec"]
    assert np.max(rec["amplitude"]) == max_amplitude
    pure = rec["aborted"] & np.all(rec["qddot"] == -sc.supervisor.config.brake_gain * rec["qdot"], axis=1)
    assert np.all(rec["amplitude"][pure] == 1.0)
    _assert_within(_windowed(sc, ref))


def test_safe_stop_until_stopped_matches_reference():
    """A stop that brakes to rest (eq. 27 as written): the same abort tick, reason, stop and trajectory."""
    dist = SinusoidalDisturbance(amplitude=(400.0,) * 12, frequency=(1.0,) * 12, phase=(3.0,) * 12)
    sc = scenarios.make("puma", disturbance=dist, max_amplitude=1.0)
    ref, fast = ReferenceEngine(sc), FastEngine(sc)
    ra, fa = Recorder(1000, 12, 6, 14), Recorder(1000, 12, 6, 14)
    a = ref.run(1000, recorder=ra, until_stopped=True)
    b = fast.run(1000, recorder=fa, until_stopped=True)
    assert a.aborted and b.aborted and a.stopped and b.stopped
    assert b.reason == a.reason == AbortReason.EXCURSION
    assert a.ticks == b.ticks
    got, want = fa.arrays(), ra.arrays()
    np.testing.assert_array_equal(got["aborted"], want["aborted"])  # the same abort tick
    np.testing.assert_array_equal(got["active"], want["active"])
    for key in ("q", "qddot", "sdot", "f_ar"):
        np.testing.assert_allclose(got[key], want[key], rtol=0, atol=TOL[key], err_msg=key)


@pytest.mark.parametrize("name", ["planar", "puma"])
def test_absolute_limit_rows_match_reference(name):
    """The bar angle (eq. 53) / tilt (eq. 68) row as AbsoluteLimit: ``phi = |g + K g_dot| - limit``,
    ``sigma = |g| - limit``. A joint speed (off the equality rows) puts ``g + K g_dot`` at
    1.3 limit on either side: on the side opposite to g the row is active, where
    ``sign(g) (g + K g_dot) - limit`` would not be; the fast tick follows the reference."""
    # PUMA: a tilt limit whose 0.3 limit stays inside the excursion stop (10 bands, 0.02).
    sc = scenarios.make(name, **({"theta_max": 0.05} if name == "puma" else {}))
    sup = sc.supervisor
    ref = ReferenceEngine(sc)
    ref.run(400)
    start = ref.get_state()
    row = sup.level1.size - 1
    limit_row = sup.level1.constraints[-1]
    k = limit_row.approach_time[0]
    ctx = sup.context(start["q"], start["qdot"], start["supervisor"].t)
    g, grad = limit_row.value(ctx)
    lg_eq = sup.level1.rows(ctx).lg[sup.level1.equality]
    direction = grad - np.linalg.pinv(lg_eq) @ (lg_eq @ grad)  # leaves the equality rows' phi alone
    for side in (-np.sign(g), np.sign(g)):
        ahead = side * 1.3 * limit_row.limit
        qdot = start["qdot"] + direction * ((ahead - g) / k - grad @ start["qdot"]) / (grad @ direction)
        state = {**start, "qdot": qdot}
        ref.set_state(state)
        fast = FastEngine(sc)
        fast.set_state(state)
        ra, fa = Recorder(1, sc.n, ref.k, ref.m), Recorder(1, sc.n, ref.k, ref.m)
        ref.run(1, recorder=ra)
        fast.run(1, recorder=fa)
        want, got = ra.arrays(), fa.arrays()
        assert not want["aborted"][0]
        assert want["phi"][0, row] == pytest.approx(0.3 * limit_row.limit, abs=1e-9)
        assert want["sigma"][0, row] == pytest.approx(abs(g) - limit_row.limit, abs=1e-12)
        assert want["active"][0, row]
        np.testing.assert_array_equal(got["active"], want["active"])
        for key in ("phi", "sigma", "qddot"):
            np.testing.assert_allclose(got[key], want[key], rtol=0, atol=TOL.get(key, TOL["phi"]), err_msg=key)


@pytest.mark.parametrize(("name", "autoregulation"), [("planar", True), ("planar", False), ("puma", False)])
def test_speed_command_is_the_ceiling_of_f_ar(name, autoregulation):
    """Command.speed below 1 and changed between run() calls: f_AR moves towards it at Ts / tau_AR
    (eq. 43 under a ceiling), sdot = f_AR sdot_max (eq. 44); with auto-regulation off the ceiling
    still applies. Every call starts from the reference's state (windows of one call)."""
    sc = scenarios.make(name, autoregulation=autoregulation)
    ref, fast = ReferenceEngine(sc), FastEngine(sc)
    steps = [(300, 0.3), (200, 0.9), (150, 0.0), (250, 1.0), (100, 0.55)]
    n_ticks = sum(t for t, _ in steps)
    ra, fa = Recorder(n_ticks, sc.n, ref.k, ref.m), Recorder(n_ticks, sc.n, ref.k, ref.m)
    for ticks, speed in steps:
        fast.set_state(ref.get_state())
        fa.size = ra.size
        cmd = Command(speed=speed)
        a, b = ref.run(ticks, cmd, recorder=ra), fast.run(ticks, cmd, recorder=fa)
        assert b.ticks == a.ticks == ticks
        assert b.f_ar == pytest.approx(a.f_ar, abs=TOL["f_ar"])
        assert b.f_ar_min == pytest.approx(a.f_ar_min, abs=TOL["f_ar"])
    got, want = fa.arrays(), ra.arrays()
    step = sc.sample_time / sc.supervisor.config.tau_ar
    assert np.max(np.abs(np.diff(want["f_ar"]))) <= step * (1 + 1e-12)  # never a jump
    assert want["f_ar"][299] == pytest.approx(0.3, abs=1e-12)  # reached the first ceiling
    assert np.max(want["f_ar"][600:650]) < 0.9  # going down to 0 after the third command
    np.testing.assert_allclose(want["sdot"], want["f_ar"] * sc.supervisor.config.sdot_max, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(got["active"], want["active"])
    for key in ("q", "qddot", "s", "sdot", "f_ar"):
        np.testing.assert_allclose(got[key], want[key], rtol=0, atol=TOL[key], err_msg=key)


@pytest.mark.parametrize(
    ("field", "index", "value"),
    [
        ("qdot", 2, np.nan),
        ("qdot", 1, np.inf),
        ("q", 4, np.nan),
        ("v_ref_prev", 0, np.nan),
        ("lgx_prev", 0, np.nan),
    ],
)
def test_nonfinite_state_latches_nonfinite(planar, field, index, value):
    """A non-finite joint speed, or a non-finite memory that makes the command non-finite:
    'nonfinite' latches on that tick and the joints get the finite brake (Supervisor.tick).
    The bar-length row's memory is moved so that its drift would raise its amplitude (3 bands
    per sample): the tick's command holds no level-1 row, so both engines report 1."""
    ref, fast = ReferenceEngine(planar), FastEngine(planar)
    ref.run(50)
    state = ref.get_state()
    sup = state["supervisor"].copy()
    row = planar.supervisor.level1.row_names.index("bar_length")
    sup.phi_prev[row] -= 3 * planar.band * np.sign(state["phi"][row] or 1.0)
    state = {**state, "supervisor": sup}
    if field in ("q", "qdot"):
        state[field] = state[field].copy()
        state[field][index] = value
    else:
        sup = state["supervisor"].copy()
        getattr(sup, field)[index] = value
        state = {**state, "supervisor": sup}
    ref.set_state(state)
    fast.set_state(state)
    ra, fa = Recorder(5, 6, 3, 14), Recorder(5, 6, 3, 14)
    with np.errstate(all="ignore"):
        a = ref.run(5, recorder=ra)
    b = fast.run(5, recorder=fa)
    assert a.reason == b.reason == AbortReason.NONFINITE
    assert a.ticks == b.ticks == 1
    want, got = ra.arrays(), fa.arrays()
    assert np.all(np.isfinite(got["qddot"]))
    np.testing.assert_array_equal(got["qddot"], want["qddot"])
    np.testing.assert_array_equal(got["active"], want["active"])
    np.testing.assert_array_equal(got["f_ar"], want["f_ar"])
    assert got["amplitude"].tolist() == want["amplitude"].tolist() == [1.0]
    assert a.peak_amplitude == b.peak_amplitude == 1.0


def test_a_joint_brake_beyond_the_largest_float_is_held_at_it_alike_on_both_engines(planar):
    """A finite joint speed so large that ``-k qdot`` overflows (1e307 rad/s, k = 50): the safe stop
    latches and the brake that reaches the joints is finite, held at the largest float on that
    joint, the same on both engines (it was -inf: the final check re-applied the same product)."""
    ref, fast = ReferenceEngine(planar), FastEngine(planar)
    ref.run(50)
    state = ref.get_state()
    state["qdot"] = state["qdot"].copy()
    state["qdot"][1] = 1e307
    ref.set_state(state)
    fast.set_state(state)
    ra, fa = Recorder(1, 6, 3, 14), Recorder(1, 6, 3, 14)
    with np.errstate(all="ignore"):  # the overflow itself is real: the rows are ~1e306
        a = ref.run(1, recorder=ra)
    b = fast.run(1, recorder=fa)
    assert a.aborted and b.aborted and a.reason == b.reason
    want, got = ra.arrays()["qddot"][0], fa.arrays()["qddot"][0]
    assert np.all(np.isfinite(want)) and want[1] == -np.finfo(float).max
    np.testing.assert_array_equal(got, want)


def test_supports():
    assert supports(scenarios.make("planar"))
    assert supports(scenarios.make("puma", literal=True))
    assert supports(scenarios.make("planar", level2_mode="switching"))
    assert supports(scenarios.make("puma", qdot_max=4.0))
    sc = scenarios.make("planar")
    sc.supervisor.lower = [JointDamping(10.0), JointDamping(1.0)]
    assert not supports(sc)
    sc = scenarios.make("puma")
    own = sc.supervisor.context
    sc.supervisor.context = lambda q, qdot, t: own(q, qdot, t)  # other kinematics (a review found it taken)
    assert not supports(sc)
    for name, module, field, value in (("planar", planar_bar, "L_sep", 1.2), ("puma", puma_bar, "base_B", (0, 2.2, 0))):
        sc = scenarios.make(name)
        own = sc.supervisor.context  # the builder's context class, on the chains of other parameters:
        sc.supervisor.context = ContextBuilder(own.context_type, module.chains(sc.params.replace(**{field: value})))
        assert not supports(sc)
        sc.supervisor.context = ContextBuilder(own.context_type, module.chains(sc.params))
        assert supports(sc)
    sc = scenarios.make("puma")
    sc.supervisor.tracking.coordination = puma_bar.PumaCoordination(0.5)  # not the bar's length
    assert not supports(sc)
    sc.supervisor.tracking.coordination = puma_bar.PumaCoordination(sc.params.L_bar)
    assert supports(sc)
    sc = scenarios.make("planar", qdot_max=9.0)
    sc.supervisor.level1.constraints.reverse()  # the joint-speed rows must come last
    assert not supports(sc)


def test_switching_level2_and_current_switching_match(planar):
    """Eq. (35) in level 2 and the literal switching rule, over a short stretch."""
    sc = scenarios.make("planar", level2_mode="switching", switching="current")
    ref, fast = ReferenceEngine(sc), FastEngine(sc)
    ra, fa = Recorder(400, 6, 3, 14), Recorder(400, 6, 3, 14)
    ref.run(400, recorder=ra)
    fast.run(400, recorder=fa)
    np.testing.assert_array_equal(fa.active, ra.active)
    np.testing.assert_allclose(fa.q, ra.q, atol=TOL["q"])


def test_recorder_without_room_is_refused(planar):
    fast = FastEngine(planar)
    with pytest.raises(ValueError, match="room"):
        fast.run(10, recorder=Recorder(5, 6, 3, 14))


def test_import_does_not_load_numba():
    code = "import tpsm_envs, tpsm_envs.fast, sys; print('numba' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_no_writable_cache_folder_compiles_without_the_cache():
    """A read-only install with a read-only home: Numba has no folder for its cache and
    refuses cache=True at decoration ("cannot cache function"). The kernels are then
    compiled without the cache, with one warning, instead of failing the import."""
    code = (
        "import logging, numba.core.caching as c\n"
        "impl = getattr(c, 'CacheImpl', None) or c._CacheImpl  # its name in older Numba\n"
        "impl._locator_classes = []  # as where no folder can be written\n"
        "logging.basicConfig(level=logging.WARNING, format='%(message)s')\n"
        "import tpsm_envs.fast.tick as tick, tpsm_envs.fast._jit as jit, tpsm_envs.fast.engine as eng\n"
        "assert not jit.caching() and tick.run.stats.cache_path is None\n"
        "eng._drop_stale_cache(tick.run)  # nothing to refresh\n"
        "assert eng.cache_info() == eng.clear_cache() == {'folder': None, 'files': 0, 'bytes': 0}\n"
        "eng._notice()  # the slow-first-call notice says it is not cached\n"
        "@jit.kernel\n"
        "def twice(x):\n"
        "    return 2.0 * x\n"
        "print(twice(1.5))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "3.0"
    lines = [ln for ln in out.stderr.splitlines() if ln.strip()]
    assert len(lines) == 2 and lines[0].startswith(CACHE_WARNING), out.stderr
    assert lines[1] == UNCACHED_MESSAGE


def _unrolls(options) -> bool:
    """Whether pass-pipeline options let LLVM unroll loops: a new pass manager's
    ``PipelineTuningOptions`` or a legacy ``PassManagerBuilder``."""
    if hasattr(options, "loop_unrolling"):
        return options.loop_unrolling
    return not options.disable_unroll_loops


def test_kernel_compiles_without_loop_unrolling_and_nothing_else_does():
    """LLVM's loop unrolling is off for the kernel's compilation only: the pipeline
    options llvmlite makes inside the switch have it off, the factories are llvmlite's
    own again afterwards (also after an error), and with unrolling allowed nothing is
    wrapped. Every factory this llvmlite has: the new pass manager's (llvmlite >= 0.44),
    the legacy one (before 0.45), or both."""
    import llvmlite.binding as llvm

    from tpsm_envs.fast import engine as eng

    assert eng._LOOP_UNROLLING is False  # the kernel's setting (see _compile_inlined)
    names = [name for name in eng._PIPELINE_FACTORIES if hasattr(llvm, name)]
    assert names, "llvmlite has neither pass-pipeline factory"
    for name in names:
        factory = getattr(llvm, name)
        assert _unrolls(factory()) is True, name  # LLVM's default
        with eng._loop_unrolling(False):
            assert getattr(llvm, name) is not factory, name
            assert _unrolls(getattr(llvm, name)()) is False, name
        assert getattr(llvm, name) is factory, name
        assert _unrolls(getattr(llvm, name)()) is True, name
        with pytest.raises(RuntimeError, match="inside"), eng._loop_unrolling(False):
            raise RuntimeError("inside")
        assert getattr(llvm, name) is factory, name
        with eng._loop_unrolling(True):
            assert getattr(llvm, name) is factory, name
    if "create_pipeline_tuning_options" in names:  # the wrapper passes the caller's arguments on
        with eng._loop_unrolling(False):
            assert llvm.create_pipeline_tuning_options(speed_level=3).speed_level == 3
    legacy = SimpleNamespace(disable_unroll_loops=False)  # a legacy PassManagerBuilder
    eng._no_unrolling(legacy)
    assert legacy.disable_unroll_loops is True
    new_pm = SimpleNamespace(loop_unrolling=True)  # a new pass manager's PipelineTuningOptions
    eng._no_unrolling(new_pm)
    assert new_pm.loop_unrolling is False


def test_numba_builds_its_pipelines_through_the_wrapped_factory(monkeypatch):
    """The switch reaches Numba: compiling a function inside it builds every pass pipeline
    from options that went through _no_unrolling (were Numba to bind llvmlite's factory
    by name, the kernel would be unrolled again, silently)."""
    from numba import njit

    from tpsm_envs.fast import engine as eng

    seen = []
    original = eng._no_unrolling
    # Read at once: a legacy PassManagerBuilder is disposed of after its pipeline is built.
    monkeypatch.setattr(eng, "_no_unrolling", lambda options: (original(options), seen.append(_unrolls(options))))

    def horner(c, x):
        acc = 0.0
        for i in range(c.size):
            acc = acc * x + c[i]
        return acc

    with eng._loop_unrolling(False):
        compiled = njit(cache=False)(horner)
        assert compiled(np.array([1.0, 2.0, 3.0]), 2.0) == 11.0
    assert seen and not any(seen)


def test_cached_kernels_are_dropped_when_the_compiler_options_change(tmp_path, monkeypatch):
    """The cache's digest covers the compiler options of _compile_inlined, not only the
    kernel sources: a kernel cached with loop unrolling is compiled again without it."""
    from tpsm_envs.fast import engine as eng

    dispatcher = SimpleNamespace(stats=SimpleNamespace(cache_path=str(tmp_path)))
    cached = [tmp_path / "tick.run-1.py311.nbi", tmp_path / "linalg.solve-2.py311.1.nbc"]
    other = tmp_path / "user_module.f-3.py311.nbi"  # not a kernel module: never touched

    def fill():
        for f in (*cached, other):
            f.write_text("x")

    fill()
    eng._drop_stale_cache(dispatcher)  # no stamp yet: dropped, stamp written
    assert not any(f.exists() for f in cached) and other.exists()
    fill()
    eng._drop_stale_cache(dispatcher)  # same sources and options: kept
    assert all(f.exists() for f in cached)
    monkeypatch.setattr(eng, "_LOOP_UNROLLING", True)
    eng._drop_stale_cache(dispatcher)
    assert not any(f.exists() for f in cached) and other.exists()
    fill()
    monkeypatch.setattr(eng, "_LOOP_UNROLLING", False)
    monkeypatch.setattr(eng, "_INLINE_THRESHOLD", 1000)
    eng._drop_stale_cache(dispatcher)
    assert not any(f.exists() for f in cached)


# ------------------------------------------------------------ linear algebra
def _stack(levels, identity_last=False):
    a = np.vstack([lv[0] for lv in levels])
    b = np.concatenate([lv[1] for lv in levels])
    rows = np.zeros((len(levels), 3), dtype=np.int64)
    i = 0
    for j, (aj, _) in enumerate(levels):
        rows[j] = (i, i + aj.shape[0], int(identity_last and j == len(levels) - 1))
        i += aj.shape[0]
    return a, b, rows


def _fast_solve(levels, lams, rtol=1e-8, use_lq=True, identity_last=False):
    a, b, rows = _stack(levels, identity_last)
    n = a.shape[1]
    buf = np.zeros(solve_work_size(a.shape[0], n))
    x = np.zeros(n)
    ranks = np.zeros(len(levels), dtype=np.int64)
    r = solve_stacked(a, b, rows, np.asarray(lams, dtype=float), rtol, x, ranks, buf, True, use_lq)
    p = max(a.shape[0], n)
    z = buf[n * p + 3 * n * n + 8 * p :][: n * n].reshape(n, n)[:, :r]
    return x, ranks, z @ z.T


def _random_levels(rng, n, sizes, deficient):
    levels = []
    for m in sizes:
        a = rng.standard_normal((m, n))
        if deficient and m >= 2:
            a[-1] = 0.6 * a[0] - 0.4 * a[1 % m]  # an exactly dependent row
        levels.append((a, rng.standard_normal(m)))
    return levels


@pytest.mark.parametrize("use_lq", [True, False], ids=["lq", "svd"])
@pytest.mark.parametrize("deficient", [False, True], ids=["full", "rank-deficient"])
def test_priority_solve_matches_numpy(use_lq, deficient):
    """x, ranks and the final projector N_M (= Z Z^T) against the reference solve."""
    rng = np.random.default_rng(11)
    for _ in range(60):
        n = int(rng.choice([6, 12]))
        sizes = (int(rng.integers(0, 10)), int(rng.integers(0, 7)))
        levels = [*_random_levels(rng, n, sizes, deficient), (np.eye(n), rng.standard_normal(n))]
        lams = (1e-3, 0.1, 0.1)
        want = reference_priority_solve(levels, lams, 1e-8)
        x, ranks, proj = _fast_solve(levels, lams, use_lq=use_lq, identity_last=True)
        np.testing.assert_array_equal(ranks, want.ranks)
        np.testing.assert_allclose(x, want.x, rtol=0, atol=1e-9 * max(1.0, np.abs(want.x).max()))
        np.testing.assert_allclose(proj, want.projector, rtol=0, atol=1e-10)


@pytest.mark.parametrize("deficient", [False, True], ids=["full", "rank-deficient"])
def test_priority_solve_chain_of_levels(deficient):
    """Three general levels above an identity one: the null space kept as the chain of
    the LQ reflectors over two levels, then (rank-deficient: a row dependent to round-off)
    the third level by the pivoted LQ's rank-deficient route when it is wide, else made
    explicit for the SVD."""
    rng = np.random.default_rng(23)
    for _ in range(40):
        n = int(rng.choice([6, 12]))
        sizes = (int(rng.integers(1, 4)), int(rng.integers(1, 4)), int(rng.integers(1, 4)))
        levels = [*_random_levels(rng, n, sizes, False), (np.eye(n), rng.standard_normal(n))]
        if deficient:  # the third level's last row depends on the rows above it
            levels[2][0][-1] = 0.7 * levels[0][0][0] - 0.2 * levels[1][0][-1]
        lams = (1e-3, 0.1, 0.1, 0.1)
        want = reference_priority_solve(levels, lams, 1e-8)
        for last in (True, False):
            x, ranks, proj = _fast_solve(levels if last else levels[:3], lams, identity_last=last)
            ref = want if last else reference_priority_solve(levels[:3], lams[:3], 1e-8)
            np.testing.assert_array_equal(ranks, ref.ranks)
            np.testing.assert_allclose(x, ref.x, rtol=0, atol=1e-9 * max(1.0, np.abs(ref.x).max()))
            np.testing.assert_allclose(proj, ref.projector, rtol=0, atol=1e-10)


@pytest.mark.parametrize("lam_last", [0.1, 0.0])
def test_priority_solve_identity_level_taken_with_the_level_above(lam_last):
    """A last identity level is taken in the backward pass of the general level above it
    (the chain): wide full rank, wide rank-deficient (a dependent row), one row, square,
    tall, an empty level between them, and a level above it that needs the SVD."""
    rng = np.random.default_rng(31)
    n = 6
    cases = []
    for m2 in (1, 2, 3, 5, 7):  # rows of the level above the identity, below a 1-3 row level
        for m1 in (1, 2, 3):
            cases.append((m1, m2, "full"))
        cases.append((1, m2, "empty-between"))
    cases += [(2, 3, "deficient"), (1, 3, "deficient"), (2, 3, "svd"), (1, 2, "above-only")]
    for m1, m2, kind in cases:
        for _ in range(5):
            a1 = rng.standard_normal((m1, n))
            a2 = rng.standard_normal((m2, n))
            if kind == "deficient":
                a2[-1] = 0.6 * a1[0] - 0.4 * a2[0]  # dependent on the rows above (wide LQ route)
            if kind == "svd":
                a2[-1] = a2[0] + 1e-9 * rng.standard_normal(n)  # near the tolerance: the SVD
            levels = [(a1, rng.standard_normal(m1)), (a2, rng.standard_normal(m2))]
            if kind == "empty-between":
                levels.append((np.zeros((0, n)), np.zeros(0)))
            if kind == "above-only":
                levels = levels[:1]
            levels.append((np.eye(n), rng.standard_normal(n)))
            lams = (1e-3,) + (0.1,) * (len(levels) - 2) + (lam_last,)
            want = reference_priority_solve(levels, lams, 1e-8)
            x, ranks, proj = _fast_solve(levels, lams, identity_last=True)
            np.testing.assert_array_equal(ranks, want.ranks)
            np.testing.assert_allclose(x, want.x, rtol=0, atol=1e-9 * max(1.0, np.abs(want.x).max()))
            np.testing.assert_allclose(proj, want.projector, rtol=0, atol=1e-10)


def test_priority_solve_empty_and_zero_levels():
    rng = np.random.default_rng(5)
    n = 6
    levels = [
        (np.zeros((0, n)), np.zeros(0)),  # an empty level
        (np.zeros((2, n)), np.ones(2)),  # a zero matrix: rank 0
        (rng.standard_normal((3, n)), np.ones(3)),
    ]
    want = reference_priority_solve(levels, 0.01, 1e-8)
    x, ranks, proj = _fast_solve(levels, (0.01, 0.01, 0.01))
    np.testing.assert_array_equal(ranks, want.ranks)
    np.testing.assert_allclose(x, want.x, atol=1e-12)
    np.testing.assert_allclose(proj, want.projector, atol=1e-12)


def test_priority_solve_near_tolerance_uses_the_svd_decision():
    """A singular value just above / below rtol * s_max: the rank is the reference's."""
    rng = np.random.default_rng(2)
    u, _, vt = np.linalg.svd(rng.standard_normal((3, 6)), full_matrices=False)
    for sv_min in (3e-8, 5e-9):
        a = (u * np.array([1.0, 0.5, sv_min])) @ vt
        levels = [(a, rng.standard_normal(3)), (np.eye(6), rng.standard_normal(6))]
        want = reference_priority_solve(levels, (1e-3, 0.1), 1e-8)
        x, ranks, proj = _fast_solve(levels, (1e-3, 0.1), identity_last=True)
        np.testing.assert_array_equal(ranks, want.ranks)
        np.testing.assert_allclose(proj, want.projector, atol=1e-10)
        np.testing.assert_allclose(x, want.x, atol=1e-9 * np.abs(want.x).max())


def test_jacobi_rows_is_an_svd():
    rng = np.random.default_rng(4)
    for p, q in ((6, 12), (6, 6), (3, 5), (5, 3)):
        g0 = rng.standard_normal((p, q))
        g, v = g0.copy(), np.zeros((p, p))
        jacobi_rows(g, p, q, v)
        np.testing.assert_allclose(v.T @ g0, g, atol=1e-13)
        np.testing.assert_allclose(v.T @ v, np.eye(p), atol=1e-13)
        gram = g @ g.T
        np.testing.assert_allclose(gram - np.diag(np.diag(gram)), 0.0, atol=1e-12)
        sv = np.sort(np.sqrt(np.diag(gram)))[::-1][: min(p, q)]
        np.testing.assert_allclose(sv, np.linalg.svd(g0, compute_uv=False), rtol=1e-12)


def test_lq_pivoted_and_damped_triangular():
    rng = np.random.default_rng(6)
    p, q = 5, 9
    g0 = rng.standard_normal((p, q))
    g = g0.copy()
    perm, rdiag, beta = np.zeros(p, dtype=np.int64), np.zeros(p), np.zeros(p)
    lq_pivoted(g, p, q, perm, rdiag, beta, np.zeros(p))
    low = np.tril(g[:, :p], -1) + np.diag(rdiag)
    qmat = np.eye(q)  # Q = H_{p-1} ... H_0
    for j in range(p):
        v = np.zeros(q)
        v[j:] = g[j, j:]
        qmat = (np.eye(q) - beta[j] * np.outer(v, v)) @ qmat
    np.testing.assert_allclose(low @ qmat[:p], g0[perm], atol=1e-13)
    np.testing.assert_allclose(qmat @ qmat.T, np.eye(q), atol=1e-13)
    assert np.all(np.diff(np.abs(rdiag)) <= 1e-15)
    for p in (5, 1, 2, 3):  # 2 and 3 in scalars
        r = np.triu(rng.standard_normal((p, p))) + 2 * np.eye(p)
        for lam in (0.05, 0.0, 3.0):
            rhs = rng.standard_normal(p)
            u = np.zeros(p)
            damped_triangular(r.copy(), p, rhs.copy(), lam, np.zeros((p, p)), np.zeros(p), u)
            want = np.linalg.lstsq(np.vstack([r, lam * np.eye(p)]), np.concatenate([rhs, np.zeros(p)]), rcond=None)[0]
            np.testing.assert_allclose(u, want, atol=1e-13)


def test_the_brake_judges_each_sphere_row_on_its_own_rate_on_both_engines():
    """A sphere rising at 3 m/s level with the bar's first point: that row's own rate
    d(sigma)/dt = e . v is exactly 0, the other six rows move. Found by a review: the reference
    marked the whole group moving and its brake dropped the row, the compiled brake kept it, and
    the commands differed by 298 rad/s^2. Both now judge row by row (the row that does not move
    is kept) and agree to round-off."""
    import copy

    base = scenarios.make("puma")
    p = base.supervisor.context(base.q0, np.zeros(12), 0.0).a.position
    sc = scenarios.make(
        "puma", obstacle_center=(float(p[0]) + 0.36, float(p[1]), float(p[2])), obstacle_velocity=(0, 0, 3.0)
    )
    sup = sc.supervisor
    coll = sup.level1.groups["collision"]
    jx = sup.context(sc.q0, np.zeros(12), 0.0).jac_pos_a[0]
    qdot = jx / (jx @ jx) * 0.5  # the tool towards the sphere at 0.5 m/s: P1's phi > 0
    rows = sup.level1.rows(sup.context(sc.q0, qdot, 0.0))
    assert rows.phi[coll][0] > 0 and list(rows.moving[coll]) == [False] + [True] * 6
    ref = ReferenceEngine(sc)
    ref.reset()
    state = ref.get_state()
    state["qdot"] = qdot.copy()
    state["supervisor"].aborted, state["supervisor"].reason = True, "excursion"
    out = {}
    for name, eng in (("reference", ref), ("fast", FastEngine(sc))):
        eng.reset()
        eng.set_state(copy.deepcopy(state))
        rec = Recorder(3, eng.n, eng.k, eng.m)
        eng.run(3, recorder=rec)
        out[name] = rec.arrays()
    assert list(out["fast"]["active"][0][coll]) == list(out["reference"]["active"][0][coll]) == [True] + [False] * 6
    np.testing.assert_allclose(out["fast"]["qddot"], out["reference"]["qddot"], rtol=0, atol=1e-8)
