"""The reproduction report's own logic, on runs with known answers.

`tpsm_envs.reproduce.metrics` and `checks` turn a run into the headline numbers and
the pass/fail verdicts of `report.md`. The tests in test_reproduction.py judge real
paper runs, which sit far from most thresholds; these pin the rules themselves
(found by a mutation audit: a check's threshold could be loosened 2-10x, the stall rule
or an equality's magnitude changed, without any test failing). Each takes a short run
or a hand-built metrics dict, moves one quantity just past a rule, and asserts that
exactly that verdict changes.
"""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pytest
from helpers import passing_planar

from tpsm_envs import simulate
from tpsm_envs.reproduce import _at, checks, metrics, paper_frame_times

BAND = 0.01
LIMIT = 1.05 * BAND


@pytest.fixture(scope="module")
def short_planar():
    """3 s of the paper's 3R run: the path neither finished nor stopped."""
    tr = simulate("planar", duration=3.0, progress=False)
    assert tr.t_end is None and not tr.aborted[-1]
    return tr


def _with_f_ar(tr, f_ar):
    return dataclasses.replace(tr, f_ar=np.asarray(f_ar, dtype=float))


def test_stall_starts_after_the_last_tick_at_exactly_half_speed(short_planar):
    """R1 (f_ar >= 0.5 -> > 0.5): a tick at exactly f_AR = 0.5 still counts as moving."""
    tr = short_planar
    i = int(np.searchsorted(tr.t, 1.0))
    f = np.where(np.arange(len(tr)) < i, 1.0, 0.2)
    f[i] = 0.5
    assert metrics(_with_f_ar(tr, f))["t_stall"] == pytest.approx(float(tr.t[i + 1]))


def test_a_slowdown_shorter_than_one_second_at_the_end_is_no_stall(short_planar):
    """R3 (< 1.0 -> < 0.5): the stall must last at least the run's last second."""
    tr = short_planar
    t_end = float(tr.t[-1])
    short = np.where(tr.t < t_end - 0.7, 1.0, 0.2)
    long = np.where(tr.t < t_end - 1.2, 1.0, 0.2)
    assert metrics(_with_f_ar(tr, short))["t_stall"] is None
    i = int(np.flatnonzero(long < 0.5)[0])
    assert metrics(_with_f_ar(tr, long))["t_stall"] == pytest.approx(float(tr.t[i]))


def test_a_safe_stop_is_timed_at_its_first_tick_and_is_no_stall(short_planar):
    """R7 (t_safe_stop from the last aborted tick) and R4 (no `aborted[-1]` guard in
    _stall_time): a run that latched a safe stop at t = 1 s and then sat at f_AR = 0 for
    2 s reports the stop at 1 s and no stall."""
    tr = short_planar
    i = int(np.searchsorted(tr.t, 1.0))
    stopped = np.arange(len(tr)) >= i
    run = dataclasses.replace(tr, aborted=stopped, f_ar=np.where(stopped, 0.0, 1.0), reason="excursion")
    m = metrics(run)
    assert m["t_safe_stop"] == pytest.approx(float(tr.t[i]))
    assert m["t_stall"] is None
    assert m["aborted"] and m["frac_f_ar_below_1"] == 0.0


def test_equality_extremes_are_taken_in_magnitude(short_planar):
    """R8 (max_abs_phi_eq = max phi instead of max |phi|): an equality row far on the
    negative side is as much a violation as one on the positive side."""
    tr = short_planar
    j = int(np.flatnonzero(tr.equality)[0])
    phi, sigma = tr.phi.copy(), tr.sigma.copy()
    phi[len(tr) // 2, j] = -1.0
    sigma[len(tr) // 2, j] = -1.0
    m = metrics(dataclasses.replace(tr, phi=phi, sigma=sigma))
    assert m["max_abs_phi_eq"] == 1.0
    assert m["max_abs_sigma_eq"] == 1.0


def passing_puma():
    """PUMA metrics that meet every check, at its thresholds where it has one."""
    return {
        "scenario": "puma",
        "band": BAND,
        "max_phi_ineq": 0.0,
        "max_sigma_ineq": 0.0,
        "reason": "",
        "aborted": False,
        "max_abs_qdot": [3.0, 1.5],
        "e0": [0.0] * 6,
        "max_abs_phi_eq": BAND,
        "max_abs_sigma_eq": 1e-3,
        "active_intervals": {"collision": [[1.8, 3.0], [4.0, 8.2]], "bar_tilt": [[4.4, 5.8]]},
        "max_abs_e_gamma": 0.5,
        "t_end": 10.0,
        "frac_f_ar_below_1": 0.01,
        "max_active_inequalities": 3,
        "max_active_level1": 9,
    }


def ok(m):
    """Each check's verdict by its quantity."""
    return {c.quantity: c.ok for c in checks(m, LIMIT)}


def test_the_passing_puma_metrics_pass_every_check():
    assert all(ok(passing_puma()).values())  # R17: the collision check spans first start..last end


@pytest.mark.parametrize(
    "field, value, quantity",
    [
        ("max_phi_ineq", 0.5 * (BAND + LIMIT), None),  # R14: above the band, within band_limit: passes
        ("max_phi_ineq", LIMIT + 1e-4, "max phi_1 (inequalities)"),
        ("max_sigma_ineq", 1e-7, "max sigma_1 (inequalities)"),  # R15
        ("e0", [2e-4] + [0.0] * 5, "e(0)"),  # R16
        ("active_intervals", {"collision": [[1.8, 8.6]], "bar_tilt": [[4.4, 5.8]]}, "collision constraints active"),
        ("max_abs_e_gamma", 0.55, "e_gamma (the paper's yaw) stops growing at"),  # R19
        ("t_end", 10.5, "path end (full speed)"),  # R20
        ("frac_f_ar_below_1", 0.1, "f_AR"),  # R21
        ("max_abs_qdot", [3.0, 2.5], "max abs qdot_B"),  # R23
        ("max_active_inequalities", 2, "active inequalities at once"),  # R24
        ("max_active_level1", 8, "active level-1 rows at once"),  # R25
    ],
)
def test_each_puma_threshold_is_tight(field, value, quantity):
    m = copy.deepcopy(passing_puma())
    m[field] = value
    got = ok(m)
    if quantity is None:  # above the band, within its 5 % tolerance: passes
        assert all(got.values())
        return
    assert not got[quantity]
    assert all(v for q, v in got.items() if q != quantity)


def test_active_intervals_list_the_inequality_groups_only(short_planar):
    """R10: equality groups (the bar length) have no active intervals in metrics."""
    tr = short_planar
    m = metrics(tr)
    ineq = {g for g, sl in tr.groups.items() if not np.all(tr.equality[sl])}
    assert set(m["active_intervals"]) == ineq and ineq != set(tr.groups)


def test_the_last_tick_is_an_instant_the_run_reached(short_planar):
    """R13: _at(t) of the last tick's time is the last tick, not None."""
    tr = short_planar
    assert _at(tr, float(tr.t[-1])) == len(tr) - 1
    assert _at(tr, float(tr.t[-1]) + 1.0) is None


def test_the_passing_planar_metrics_pass_every_check():
    assert all(ok(passing_planar()).values())


@pytest.mark.parametrize(
    "field, value, quantities",
    [
        ("events.error_at_0.35", 0.015, ["initial error removed by"]),  # R26
        ("events.y_limit_both_end_effectors", 6.0, ["y-limit, both end-effectors"]),  # R27
        ("events.x_limit_and_bar_angle_nearest_8.7", 8.1, ["x-limit and bar angle together"]),  # R28
        ("events.bar_angle_longest_interval", [7.0, 9.6], ["bar-angle limit hit"]),  # R29
        ("events.x_limit_and_bar_angle", 6.9, ["event order y -> x -> x+angle -> end"]),  # R30: ties are no order
        ("max_abs_sigma_eq", 1.02 * BAND, ["bar-length error, abs sigma_1,R"]),  # R31: the band, no tolerance
        ("max_abs_qdot", [31.0, 5.0], ["joint speeds bounded"]),  # R32
        ("e0", [-0.1, -0.2, 0.005], ["e(0)"]),  # R33
    ],
)
def test_each_planar_threshold_is_tight(field, value, quantities):
    m = copy.deepcopy(passing_planar())
    if field.startswith("events."):
        m["events"][field[len("events.") :]] = value
    else:
        m[field] = value
    got = ok(m)
    assert {q for q, v in got.items() if not v} == set(quantities)


def test_a_safe_stop_fails_the_safe_stop_check(short_planar):
    """R43: the 'safe stop' verdict is False for a run that latched a safe stop."""
    tr = short_planar
    ok = {c.quantity: c.ok for c in checks(metrics(tr), LIMIT)}
    assert ok["safe stop"] is True
    stopped = np.arange(len(tr)) >= len(tr) // 2
    run = dataclasses.replace(tr, aborted=stopped, f_ar=np.where(stopped, 0.0, 1.0), reason="excursion")
    ok = {c.quantity: c.ok for c in checks(metrics(run), LIMIT)}
    assert ok["safe stop"] is False


def test_frame_times_are_kept_in_time_order(short_planar):
    """R38: events found out of order (frame 9's before frame 8's) still give non-decreasing instants."""
    tr = short_planar
    m = metrics(tr)
    ev = dict(m["events"])
    ev.update(
        {
            "y_limit_both_end_effectors": 2.0,
            "error_zero_after_y_limit": 1.0,
            "x_limit": 2.5,
            "x_limit_and_bar_angle_last": 2.8,
        }
    )
    times, _ = paper_frame_times(tr, {**m, "events": ev})
    assert np.all(np.diff(times) >= 0.0)
    assert times[8] == times[7]  # frame 9 waits for frame 8


def test_error_zero_again_waits_until_no_y_row_is_active(short_planar):
    """R34: frame 9's 'tracking error zero again' needs |e_xy| <= 1 cm AND no y_min row active."""
    tr = short_planar
    ymin = tr.groups["y_min"]
    n = len(tr)
    i, j, k = n // 4, n // 4 + 20, n // 2  # both end effectors at y_min from i; error zero from j; y rows free from k
    active = tr.active.copy()
    active[:, ymin] = False
    active[i:k, ymin.start + 2] = True
    active[i:k, ymin.start + 5] = True
    e = tr.e.copy()
    e[:j, :2] = 0.1
    e[j:, :2] = 0.0
    ev = metrics(dataclasses.replace(tr, active=active, e=e))["events"]
    assert ev["y_limit_both_end_effectors"] == pytest.approx(float(tr.t[i]))
    assert ev["error_zero_after_y_limit"] == pytest.approx(float(tr.t[k]))


def test_puma_error_after_the_obstacle_counts_every_position_axis():
    """R42: max_abs_e_after_obstacle[0] is over x, y AND z."""
    tr = simulate("puma", duration=9.2, progress=False)
    i = int(np.searchsorted(tr.t, 9.1))
    e = tr.e.copy()
    e[i:, 2] = 0.3  # a z error after frame 11 only
    m = metrics(dataclasses.replace(tr, e=e))
    assert m["max_abs_e_after_obstacle"][0] == pytest.approx(0.3)


def test_min_f_ar_after_start_skips_the_first_tenth_of_a_second(short_planar):
    """R48: min_f_ar_after_start is the minimum from t = 0.1 s on (the ramp from rest would set it)."""
    tr = short_planar
    m = metrics(tr)
    i = int(np.searchsorted(tr.t, 0.1))
    assert m["min_f_ar_after_start"] == pytest.approx(float(tr.f_ar[i:].min()))
    assert m["min_f_ar_after_start"] > float(tr.f_ar.min())  # the ramp up from rest is not counted


@pytest.mark.parametrize(
    "metrics_of, quantities",
    [
        (passing_puma, ["f_AR", "max abs qdot_A", "max abs qdot_B"]),
        (passing_planar, ["joint speeds bounded"]),
    ],
)
def test_a_run_cut_short_by_a_safe_stop_does_not_meet_the_whole_run_bounds(metrics_of, quantities):
    """A review: a PUMA run that stopped at 2.05 s (docs/reproduction.md, lambda = 0.1 on every
    level) "matched" |qdot_B| < 2 rad/s and f_AR ~1: bounds the paper states over its whole run,
    which a run of 2 s meets trivially. They fail, and say why, once a safe stop cut the run short."""
    m = copy.deepcopy(metrics_of())
    m.update(aborted=True, reason="level1_infeasible", t_safe_stop=2.05)
    got = {c.quantity: c for c in checks(m, LIMIT)}
    failed = {q for q, c in got.items() if not c.ok}
    assert failed == {"safe stop", *quantities}
    for q in quantities:
        assert got[q].ours.endswith(" until the safe stop at 2.05 s")
        assert got[q].note.endswith("; over the whole run, which the stop cut short")
    m = copy.deepcopy(metrics_of())
    m["max_abs_qdot"] = [40.0, 40.0]
    m.update(aborted=True, reason="excursion", t_safe_stop=2.05)
    speeds = "max abs qdot_B" if m["scenario"] == "puma" else "joint speeds bounded"
    c = {c.quantity: c for c in checks(m, LIMIT)}[speeds]
    assert not c.ok and "until the safe stop" not in c.ours  # a bound missed anyway: reported as before
