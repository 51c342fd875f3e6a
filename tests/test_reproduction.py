"""The paper's headline results (NOTES, "Headline results to reproduce") and the CLI.

Every expected value comes from the paper (Sections 7.4 and 8.4) or from NOTES;
the tolerances are tight enough that a drift of the behaviour fails the test.
Where our default supervisor deliberately differs from the paper, the test pins
our measured value and says so (docs/reproduction.md, "Deviations").
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from tpsm_envs import scenarios, simulate
from tpsm_envs.reproduce import PAPER_FRAMES, checks, metrics, paper_frame_times
from tpsm_envs.scenarios.puma_bar import PAPER_QA0, PAPER_QB0


@pytest.fixture(scope="module")
def puma():
    sc = scenarios.make("puma")
    tr = simulate(sc, duration=12.0)
    return sc, tr, metrics(tr)


@pytest.fixture(scope="module")
def planar():
    sc = scenarios.make("planar")
    tr = simulate(sc, duration=12.0)
    return sc, tr, metrics(tr)


# --------------------------------------------------------------------- PUMA
def test_puma_initial_error_is_zero(puma):
    _, _, m = puma
    assert max(abs(x) for x in m["e0"]) < 1e-4  # 8.3 v: e(0) = 0


def test_puma_rigid_body_within_chattering_band(puma):
    sc, _, m = puma
    band = sc.params.band
    assert band == pytest.approx(2e-3)  # Ts u1+ = 2e-4 * 10 (eq. 41)
    # Paper: max |phi_1,eq| <= 2e-3. Ours: 2.010e-3, the one-step prediction's
    # second-order error (0.5 % of the band); a drift beyond 1 % fails.
    assert m["max_abs_phi_eq"] <= 1.01 * band
    # Paper: max |sigma_1,eq| "around 1e-3".
    assert 0.5e-3 <= m["max_abs_sigma_eq"] <= 1.2e-3


def test_puma_inequalities_hold(puma):
    sc, _, m = puma
    assert m["max_phi_ineq"] <= 0.01 * sc.params.band  # "all inequality constraints fulfilled"
    assert m["max_sigma_ineq"] < 0.0


def test_puma_active_intervals(puma):
    _, _, m = puma
    (coll,) = m["active_intervals"]["collision"]
    (tilt,) = m["active_intervals"]["bar_tilt"]
    assert coll[0] == pytest.approx(1.8, abs=0.15) and coll[1] == pytest.approx(8.2, abs=0.15)
    assert tilt[0] == pytest.approx(4.4, abs=0.15) and tilt[1] == pytest.approx(5.8, abs=0.15)


def test_puma_yaw_error_stops_at_bar_tilt_limit(puma):
    _, _, m = puma
    assert m["max_abs_e_gamma"] == pytest.approx(0.5, abs=0.02)


def test_puma_full_speed_to_the_end(puma):
    _, tr, m = puma
    assert m["t_end"] == pytest.approx(10.0, abs=0.05)
    # f_AR ~ 1 throughout: below 1 only during the 0.05 s start ramp (f_AR(0) = 0).
    assert m["frac_f_ar_below_1"] < 0.01
    assert np.all(tr.f_ar[tr.t > 0.06] == 1.0)
    assert not m["aborted"]


def test_puma_joint_speeds(puma):
    _, _, m = puma
    qa, qb = m["max_abs_qdot"]
    assert qa < 4.0  # paper: |qdot_A| < 4 rad/s
    # Paper: |qdot_B| < 2 rad/s; ours peaks at 2.12 rad/s at the first contact
    # (t ~ 2.5 s). A documented difference; pinned so drift is seen.
    assert 1.9 < qb < 2.2


def test_puma_no_level2_damping_meets_every_headline_result():
    """The sweep behind docs/reproduction.md, "Why max |qdot_B| is above 2 rad/s".

    lambda_2 trades the joint speeds against the contact intervals: the values
    that bring |qdot_B| under 2 rad/s move the collision and bar-tilt intervals
    by more than the 0.15 s the checks allow, and the paper's own 0.01 roughly
    doubles both peaks. If a change makes one value meet all fifteen checks, this
    fails and the documentation has to be revisited.
    """
    from tpsm_envs.reproduce import sweep

    rows = {r["value"][-1]: r for r in sweep("puma")}
    assert all(r["passed"] < r["of"] for r in rows.values())
    assert rows[0.1]["failed"] == ["max abs qdot_B"]  # the default
    qa, qb = rows[0.01]["max_abs_qdot"]  # the paper's lambda = 0.01 at level 2
    assert qa > 5.0 and qb > 2.8
    fast_b = [lam for lam, r in rows.items() if r["max_abs_qdot"][1] >= 2.0]
    slow_b = [lam for lam, r in rows.items() if r["max_abs_qdot"][1] < 2.0]
    assert max(fast_b) < min(slow_b) and min(slow_b) == 0.19
    for lam in slow_b:
        assert any("constraints active" in f for f in rows[lam]["failed"]), lam
    # Frame 11 (t = 9.09 s): "there is no tracking error". The position error is
    # gone for every lambda_2; the angles recover exactly with the paper's 0.01,
    # oscillate with a few hundredths of a rad with our 0.1 (the weak angular
    # rows of W2 J N1 are damped), and stay off by > 0.1 rad from 0.15 on.
    assert all(r["max_abs_e_after_obstacle"][0] < 3e-3 for r in rows.values())
    assert rows[0.01]["max_abs_e_after_obstacle"][1] < 1e-3
    assert 0.02 < rows[0.1]["max_abs_e_after_obstacle"][1] < 0.05
    assert all(rows[lam]["max_abs_e_after_obstacle"][1] > 0.1 for lam in rows if lam >= 0.15)


def _q0_within_rounding(seed: int = 0) -> dict:
    """A start drawn inside the rounding of Section 8.3 v (4 decimals: +-5e-5 rad per joint)."""
    rng = np.random.default_rng(seed)
    return {
        "qA0": tuple(np.add(PAPER_QA0, rng.uniform(-5e-5, 5e-5, 6))),
        "qB0": tuple(np.add(PAPER_QB0, rng.uniform(-5e-5, 5e-5, 6))),
    }


@pytest.mark.parametrize(
    "overrides",
    [
        {"f_ar0": 1.0},  # the path starts at full speed (deviation 3 undone)
        {"count_equalities": False},  # eq. (42) on inequalities only (deviation 4 undone)
        {"damping": (0.01, 0.1, 0.1)},  # the paper's lambda at level 1
        {"damping": (1e-3, 0.1, 0.01)},  # the paper's lambda at level 3
        {"projector_rtol": 1e-6},
        _q0_within_rounding(),
    ],
    ids=["f_ar0", "count_equalities", "lambda_1", "lambda_3", "projector_rtol", "q0_rounding"],
)
def test_puma_qdot_b_peak_depends_on_lambda_2_only(puma, overrides):
    """docs/reproduction.md, "Why max |qdot_B| is above 2 rad/s": the 2.12 rad/s peak
    is set by lambda_2. The other choices the paper leaves open, and the rounding of
    q(0), move it by less than 0.02 rad/s, so none of them gives the paper's < 2.
    """
    qb_default = puma[2]["max_abs_qdot"][1]
    qb = metrics(simulate(scenarios.make("puma", **overrides), duration=12.0))["max_abs_qdot"][1]
    assert 2.0 < qb_default < 2.15
    assert abs(qb - qb_default) < 0.02, (overrides, qb, qb_default)


def test_puma_literal_appendix_overshoots_at_the_bar_tilt_limit():
    """docs/reproduction.md, deviation 2: the Appendix as written reproduces the
    collision rows inside the band, but the bar-tilt row is pushed past zero
    faster than u1+ takes it back (4.46-6.28 s), the bar tilts beyond theta_max and
    eq. (42) brakes the path, which ends at 10.41 s instead of 10 s.

    From t = 4.53 s on, the literal run is one draw of a chaotic spread (a two-sided
    row's sign at phi ~ 1e-8 decides the rest; docs/reproduction.md): with one joint of
    q(0) moved by 1e-9 rad, or all by up to 1e-7 rad (21 runs), the path ends at
    10.16-10.48 s, min f_AR is 0-0.42, the tilt row is beyond the band until
    6.01-6.34 s. The bounds below hold across that spread, so round-off on another
    machine does not fail them; the onset (before 4.53 s) is pinned tightly."""
    sc = scenarios.make("puma", literal=True)
    tr = simulate(sc, duration=13.0)
    band = sc.params.band_limit
    tilt, coll = tr.groups["bar_tilt"], tr.groups["collision"]
    assert tr.phi[:, tilt].max() > 4 * band  # measured 0.0118, 5.9 bands
    assert 1e-3 < tr.sigma[:, tilt].max() < 5e-3  # +2.9e-3 rad beyond theta_max
    over = tr.t[np.flatnonzero(tr.phi[:, tilt].max(axis=1) > band)]
    assert over[0] == pytest.approx(4.46, abs=0.02) and 5.9 < over[-1] < 6.5
    assert tr.phi[:, coll].max() <= band and tr.sigma[:, coll].max() < 0.0
    slow = tr.t[np.flatnonzero(tr.f_ar < 1.0)]
    assert 0.08 < slow.size / tr.t.size < 0.2 and slow[0] == pytest.approx(4.45, abs=0.02) and slow[-1] < 6.5
    assert tr.f_ar.min() < 0.6
    assert 10.1 < tr.t_end < 10.6


def test_puma_active_counts(puma):
    _, _, m = puma
    assert m["max_active_inequalities"] == 3  # "up to three active inequality constraints"
    assert m["max_active_level1"] == 9  # "up to nine constraints of level 1"


# ----------------------------------------------------------------------- 3R
def test_planar_initial_error(planar):
    _, _, m = planar
    np.testing.assert_allclose(m["e0"], (-0.1, -0.2, 0.0), atol=1e-3)  # 7.3 viii


def test_planar_sequence_of_tracking_errors(planar):
    _, _, m = planar
    ev = m["events"]
    assert ev["error_at_0.35"] < 0.01  # frame 2: initial error removed
    assert 0.3 < ev["error_at_1.0"] < 0.6  # frames 3-4: arms stretched, tracking error
    assert ev["error_at_2.5"] < 0.01  # frames 5-6: error zero again
    assert 0.3 < ev["error_at_3.7"] < 0.6  # frame 7: stretched again


def test_planar_level1_within_band(planar):
    sc, _, m = planar
    band = sc.params.band
    assert band == pytest.approx(5e-3)
    assert m["max_phi_ineq"] <= 0.05 * band  # max(phi_1,i) <= 0 within the band
    assert m["max_sigma_ineq"] < 0.0
    # Bar length, two-sided. phi_R: 1.025 bands in this run, but the 3R run's
    # chattering decisions follow round-off (docs/reproduction.md): over 2,000 starts
    # moved by up to 1e-7 rad, level 1 left the toleranced band by at most 1.01 bands
    # (benchmarks/results/roundoff.json), so a bound that holds across them is asserted.
    assert m["max_abs_phi_eq"] <= 2.5 * band
    assert m["max_abs_sigma_eq"] <= band  # bar length error within Ts u1+
    assert not m["aborted"]


def test_planar_constraint_events(planar):
    """The paper's events: y-limit (both end-effectors), x-limit, x-limit with bar
    angle, end of path, in that order when the x-limit is any link end's (robot 2's
    elbow); an end-effector reaches it only after the bar angle, the one swap
    (test_planar_checks_name_what_differs). Up to three active constraints at once.

    Deviation (docs/reproduction.md): our level 1 never needs the auto-regulation,
    so the path runs at full speed and the events come earlier in time than the
    paper's (5.45, 6.9, 8.7, 9.7 s); they occur at the same path positions.
    """
    _, _, m = planar
    ev = m["events"]
    seq = [ev["y_limit_both_end_effectors"], ev["x_limit_any_link_end"], ev["x_limit_and_bar_angle"], m["t_end"]]
    assert all(x is not None for x in seq)
    assert seq == sorted(seq)
    # Where on the path (s) the events happen: y_ref goes below y_min for
    # 2.6 sin(s + pi/4) < -2.2, i.e. s in (3.36, 4.50).
    assert 3.36 < ev["s_at_y_limit_both"] < 4.5
    assert m["t_end"] == pytest.approx(6.21, abs=0.05)
    assert m["max_active_inequalities"] in (2, 3)  # 3 here; 2 in one of 16 round-off draws
    # Our measured instants (deviation, above): y-limit 3.75 s, the error zero again
    # 4.59 s; robot 2's elbow (point 5) reaches x_max at 4.76 s, just before the bar
    # angle (4.77 s), and an end-effector only at 5.09 s (5.09-5.20 s over 16
    # round-off draws), so the paper's "x-limit for one end-effector, then x-limit
    # with bar angle" comes in the other order here.
    assert ev["y_limit_both_end_effectors"] == pytest.approx(3.75, abs=0.05)
    assert ev["error_zero_after_y_limit"] == pytest.approx(4.59, abs=0.05)
    assert ev["x_limit_any_link_end"] == pytest.approx(4.76, abs=0.05)
    assert 5.05 < ev["x_limit"] < 5.25
    assert ev["x_limit_and_bar_angle"] < ev["x_limit"]
    assert ev["bar_angle_longest_interval"] == pytest.approx([4.77, 5.72], abs=0.05)


def test_planar_checks_name_what_differs(planar):
    """The 3R checks: the event order says which events swap, the bar-angle interval
    is its own check, and the x-limit check is an end-effector's (frame 10)."""
    sc, _, m = planar
    ev = m["events"]
    by_name = {c.quantity: c for c in checks(m, sc.band_limit)}
    assert by_name["event order y -> x -> x+angle -> end"].ours == "different: y -> x+angle -> x -> end"
    angle = by_name["bar-angle limit hit"]
    first, last = ev["bar_angle_longest_interval"]
    assert angle.paper == "7-9 s" and angle.ours == f"{first:.2f}-{last:.2f} s" and not angle.ok
    assert (first, last) == pytest.approx((4.77, 5.72), abs=0.05)
    x_ee = by_name["x-limit, an end-effector"]
    assert x_ee.ours == f"{ev['x_limit']:.3f} s" and not x_ee.ok
    assert x_ee.note == f"+-0.5 s; any link end: {ev['x_limit_any_link_end']:.3f} s"
    together = by_name["x-limit and bar angle together"]
    t0, t1, near = (ev[f"x_limit_and_bar_angle{k}"] for k in ("", "_last", "_nearest_8.7"))
    assert together.ours == f"{t0:.2f}-{t1:.2f} s (first-last instant; nearest 8.7 s: {near:.2f} s)"
    assert near == t1 and not together.ok  # ours end by 5.72 s
    # 12 of 19 here; 10-12 over 16 round-off draws (the phi_R band check and the
    # count of active inequalities follow round-off, test_planar_level1_within_band).
    assert 10 <= sum(c.ok for c in by_name.values()) <= 12 and len(by_name) == 19


def test_frame_times_follow_the_paper(planar, puma):
    """Fig. 10's frames are at the paper's instants; Fig. 6's first seven too, and
    frames 8-12 at our instants of the events the paper's frames 8-12 show."""
    _, tr, m = puma
    times, titles = paper_frame_times(tr, m)
    assert times == pytest.approx(PAPER_FRAMES["puma"], abs=1e-12)
    assert titles[10] == "frame 11: t = 9.09 s"
    _, tr, m = planar
    times, titles = paper_frame_times(tr, m)
    ev = m["events"]
    assert times[:7] == pytest.approx(PAPER_FRAMES["planar"][:7], abs=1e-12)
    assert times[7] == ev["y_limit_both_end_effectors"]
    assert times[8] == ev["error_zero_after_y_limit"]
    assert times[9] == ev["x_limit"]
    assert times[10] == ev["x_limit_and_bar_angle_last"]  # the end of the x+angle phase
    assert ev["x_limit"] < times[10] < m["t_end"]
    assert times[11] == pytest.approx(m["t_end"], abs=tr.sample_time)
    assert np.all(np.diff(times) >= 0)
    assert titles[7] == f"frame 8: t = {times[7]:.2f} s (paper 5.45 s)" and titles[6] == "frame 7: t = 3.70 s"


def test_frame_times_without_an_event_repeat_the_frame_before(planar):
    """A missing event does not push the later frames off their own events, and an
    unfinished path puts frame 12 at the run's last tick, each saying so."""
    _, tr, m = planar
    m = {**m, "events": {**m["events"], "error_zero_after_y_limit": None}, "t_end": None}
    times, titles = paper_frame_times(tr, m)
    ev = m["events"]
    assert times[8] == times[7] == ev["y_limit_both_end_effectors"]
    assert times[9] == ev["x_limit"] and times[10] == ev["x_limit_and_bar_angle_last"]
    assert times[11] == tr.t[-1]
    assert titles[8] == f"frame 9: t = {times[7]:.2f} s (paper 6.3 s; no such event in this run)"
    assert titles[11] == f"frame 12: t = {tr.t[-1]:.2f} s (paper 9.7 s; path not finished)"


def test_reproduce_passes_titles_only_to_a_frames_callback_that_takes_them(tmp_path):
    from tpsm_envs.reproduce import reproduce

    seen = {}

    def plain(tr, sc, path, times):
        seen["plain"] = len(times)
        return path

    def titled(tr, sc, path, times, titles):
        seen["titled"] = titles[0]
        return path

    for fn in (plain, titled):
        reproduce("planar", tmp_path / fn.__name__, compare=False, progress=False, frames=fn)
    assert seen == {"plain": 12, "titled": "frame 1: t = 0.00 s"}


def test_planar_joint_speeds_bounded(planar):
    """The paper's planar run peaks at 7.5 rad/s on robot 1 and 8.3 rad/s on robot 2. Robot 2's
    peak is in the last phase, which follows round-off: over 400 starts moved by up to 1e-7 rad
    it was 7.50-12.94 rad/s (99 % within 7.50-12.74; a reviewer's 1,500 draws: 7.26-13.5), while
    robot 1's was 7.497 rad/s in every one. Over 2,000 draws the fastest joint peaked at up to
    15.11 rad/s (99 % below 13.94; benchmarks/results/roundoff.json): where the amplitude ceiling
    holds the rigid bar, the literal law would have stopped. The bounds hold across that spread."""
    _, _, m = planar
    qa, qb = m["max_abs_qdot"]
    assert 7.3 < qa < 7.7
    assert 7.0 < qb < 16.0


def test_planar_literal_appendix_breaks_at_full_stretch():
    """NOTES: the Appendix as written diverges at t ~ 0.6 s when both arms approach
    full stretch; our safe stop catches it (excursion) and brakes to rest."""
    sc = scenarios.make("planar", literal=True)
    tr = simulate(sc, duration=3.0)
    assert tr.reason == "excursion"
    t_abort = tr.t[np.argmax(tr.aborted)]
    assert 0.5 < t_abort < 0.8
    # The run ends once the brake has the joints at rest, long before the 3 s limit.
    assert tr.t[-1] < t_abort + 1.0
    assert np.max(np.abs(tr.qdot[-1])) < 2 * sc.supervisor.config.stop_speed
    # The paper's timeline is judged before the stop: the brake's tracking error (2 m at
    # 1.0 s) and f_AR = 0 are not the stretched-arm error and the auto-regulation.
    m = metrics(tr)
    assert m["t_safe_stop"] == pytest.approx(t_abort) and m["t_stall"] is None
    assert m["events"]["error_at_1.0"] is None and m["events"]["x_limit"] is None
    assert m["frac_f_ar_below_1"] == 0.0  # f_AR(0) = 1 in the literal variant, until the stop
    got = {c.quantity: c for c in checks(m, sc.band_limit)}
    assert not got["tracking error, arms stretched"].ok and not got["f_AR < 1"].ok


def test_a_stalled_path_is_judged_until_it_stalls():
    """The Appendix with damping (0.001, 0.3) stalls at s = 5.36 (docs/reproduction.md,
    deviation 2): f_AR falls from full speed at 6.3 s and stays near 0, and the x-limit and
    bar angle stay active together to the end of the run, through the paper's 8.7 s. That
    standstill is not the paper's event, so the check fails; the x-limit reached at 6.02 s,
    at full speed, still counts. The stall's start does not depend on the run's length, and
    a run long enough to finish the path (it crawls to the end at 37.3 s) has none."""
    sc = scenarios.make("planar", literal=True, damping=(1e-3, 0.3))
    starts = set()
    for duration in (8.0, 16.0, 30.0):
        tr = simulate(sc, duration=duration, progress=False)
        m = metrics(tr)
        assert tr.t_end is None and m["t_safe_stop"] is None
        starts.add(m["t_stall"])
    (t_stall,) = starts
    assert 6.2 < t_stall < 6.4
    assert np.all(tr.f_ar[tr.t >= t_stall] < 0.5) and tr.f_ar[tr.t < t_stall][-1] >= 0.5
    assert 5.9 < m["events"]["x_limit"] < 6.1
    assert m["events"]["x_limit_and_bar_angle_last"] < t_stall
    got = {c.quantity: c for c in checks(m, sc.band_limit)}
    assert not got["x-limit and bar angle together"].ok
    finished = metrics(simulate(sc, duration=40.0, progress=False))
    assert finished["t_end"] == pytest.approx(37.33, abs=0.05) and finished["t_stall"] is None
    # Not a stall either: a run whose duration ends while the path moves.
    assert metrics(simulate("planar", duration=3.0, progress=False))["t_stall"] is None


def test_a_run_without_a_tick_to_judge_fails_the_f_ar_check():
    """Found by a review: a run stopped (or stalled) from its first tick counted as
    "f_AR < 1 on 100 % of ticks" and passed the 3R check."""
    import dataclasses

    sc = scenarios.make("planar")
    tr = simulate(sc, duration=3.0, progress=False)
    for run in (
        dataclasses.replace(tr, f_ar=np.zeros_like(tr.f_ar)),  # never leaves f_AR = 0: stalled from t = 0
        dataclasses.replace(tr, aborted=np.ones_like(tr.aborted), reason="excursion"),  # stopped at tick 0
    ):
        m = metrics(run)
        assert m["frac_f_ar_below_1"] is None
        check = {c.quantity: c for c in checks(m, sc.band_limit)}["f_AR < 1"]
        assert not check.ok and check.ours == "no tick before a stop or stall"


def test_supervisor_figures_show_each_active_row_and_keep_legends_off_the_data(puma, planar, monkeypatch, tmp_path):
    """Found by a review: the bottom panel drew one line per constraint group, so the three
    inequalities active at once (P3, P4 and the bar tilt at 4.55 s) showed as two lines;
    and the legends of Fig. 9 sat on robot A's peak and on max |sigma_eq|."""
    from tpsm_envs import plots

    figures = []
    save = plots._save
    monkeypatch.setattr(plots, "_save", lambda fig, path: (figures.append(fig), save(fig, path))[1])  # keep them
    plots.figure_puma_supervisor(puma[1], tmp_path / "fig9.png", "PUMA")
    plots.figure_planar_supervisor(planar[1], tmp_path / "fig5.png", "3R")
    monkeypatch.undo()
    rows = [[label.get_text() for label in fig.axes[-1].get_yticklabels()] for fig in figures]
    assert rows[0] == ["collision[P2]", "collision[P3]", "collision[P4]", "bar_tilt"]
    assert rows[1] == ["x_max[5]", "x_max[6]", "y_min[3]", "y_min[6]", "bar_angle"]
    for fig in figures:
        fig.canvas.draw()
        legends = [(ax, ax.get_legend()) for ax in fig.axes if ax.get_legend() is not None]
        assert legends
        for ax, legend in legends:
            assert legend.get_window_extent().x0 >= ax.get_window_extent().x1


def test_error_figures_label_and_style_each_component_as_the_paper(puma, planar, monkeypatch, tmp_path):
    """Figs. 4 and 8: one line per component of e = v_ref - v, in the order of v, styled as the
    captions say (e_x / e_alpha solid blue, e_y / e_beta dashed magenta, e_z / e_theta /
    e_gamma dotted red), and each legend lists its lines in that order."""
    from matplotlib.colors import to_rgb

    from tpsm_envs import plots

    figures = []
    save = plots._save
    monkeypatch.setattr(plots, "_save", lambda fig, path: (figures.append(fig), save(fig, path))[1])
    plots.figure_errors(planar[1], tmp_path / "fig4.png", "3R")
    plots.figure_errors(puma[1], tmp_path / "fig8.png", "PUMA")
    monkeypatch.undo()
    panels = {
        "3R": (planar[1], [["$e_x$ [m]", "$e_y$ [m]", r"$e_\theta$ [rad]"]]),
        "PUMA": (puma[1], [["$e_x$", "$e_y$", "$e_z$"], [r"$e_\alpha$", r"$e_\beta$", r"$e_\gamma$"]]),
    }

    def hue(line):
        r, g, b = to_rgb(line.get_color())
        if b > max(r, g):
            return "blue"
        if r > g and b > g and b > 0.5 * r:
            return "magenta"
        return "red" if r > max(g, b) else "other"

    for fig, (tr, labels) in zip(figures, panels.values(), strict=True):
        assert len(fig.axes) == len(labels)
        for p, (ax, want) in enumerate(zip(fig.axes, labels, strict=True)):
            lines = ax.get_lines()
            assert [line.get_label() for line in lines] == want
            assert [t.get_text() for t in ax.get_legend().get_texts()] == want
            assert [line.get_linestyle() for line in lines] == ["-", "--", ":"]
            assert [hue(line) for line in lines] == ["blue", "magenta", "red"]
            for j, line in enumerate(lines):
                np.testing.assert_array_equal(line.get_xdata(), tr.t)
                np.testing.assert_array_equal(line.get_ydata(), tr.e[:, 3 * p + j])
    assert (tmp_path / "fig4.png").stat().st_size > 0 and (tmp_path / "fig8.png").stat().st_size > 0


def test_metrics_json_fields(planar):
    _, _, m = planar
    for key in (
        "t_end",
        "e0",
        "max_phi_ineq",
        "max_abs_phi_eq",
        "max_abs_sigma_eq",
        "max_sigma_ineq",
        "frac_f_ar_below_1",
        "max_abs_qdot",
        "max_active_level1",
        "active_intervals",
        "ticks",
        "wall_time_s",
        "us_per_tick",
    ):
        assert key in m
    assert m["peak_amplitude"] == 1.0  # the paper run never needs more than u1+ (deviation 6)
    json.dumps(m)


def test_cli_reproduce_writes_figures_metrics_report(tmp_path, capsys):
    from tpsm_envs.cli import main

    out = tmp_path / "planar"
    assert main(["reproduce", "planar", "--out", str(out), "--quiet", "--no-compare"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["scenario"] == "planar" and m["ticks"] > 10000
    summary = capsys.readouterr().out.splitlines()[0]
    assert f"path end t = {m['t_end']:.3f} s;" in summary and "headline results match the paper" in summary
    report = (out / "report.md").read_text()
    assert "| quantity | paper | ours |" in report
    for name in ("fig4_tracking_error.png", "fig5_supervisor.png"):
        data = (out / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000


def test_cli_reproduce_with_overrides(tmp_path, capsys):
    from tpsm_envs.cli import main

    out = tmp_path / "puma"
    args = ["reproduce", "puma", "--out", str(out), "--quiet", "--no-compare"]
    assert main([*args, "--override", "damping=[0.001, 0.2]"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["overrides"] == {"damping": [0.001, 0.2]}
    assert m["max_abs_qdot"][1] == pytest.approx(1.95, abs=0.02)  # the sweep's row for 0.2
    assert "Overrides of the default parameters" in (out / "report.md").read_text()
    capsys.readouterr()
    bad = tmp_path / "bad"
    assert main(["reproduce", "puma", "--out", str(bad), "--override", "dampin=0.1"]) == 2
    assert "dampin: unknown parameter" in capsys.readouterr().err
    assert main(["reproduce", "puma", "--out", str(bad), "--override", "damping=-1"]) == 2
    assert "damping" in capsys.readouterr().err
    assert main(["reproduce", "puma", "--out", str(bad), "--override", "damping"]) == 2
    assert "KEY=VALUE" in capsys.readouterr().err
    assert not bad.exists()  # nothing written for a bad parameter


def test_cli_unknown_scenario_is_a_clear_error(capsys):
    from tpsm_envs.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["reproduce", "mars", "--out", "x"])
    assert exc.value.code == 2
    assert "invalid choice" in capsys.readouterr().err


def test_e0_is_measured_before_the_first_tick_moves_s():
    """metrics.json's e0 is v_ref(0) - v(q0) (8.3 v, 7.3 viii), whatever f_AR(0) is:
    with the literal f_AR(0) = 1 the first tick already moves s by Ts, so e[0] is
    off by 2 mm and only Trajectory.e0 gives the paper's initial error."""

    tr = simulate(scenarios.make("planar", literal=True), duration=0.01)
    np.testing.assert_allclose(tr.e0, (-0.1, -0.2, 0.0), atol=1e-4)
    assert np.abs(tr.e[0] - tr.e0).max() > 1e-3
    assert metrics(tr)["e0"] == pytest.approx(list(tr.e0))


def test_a_run_that_ends_early_reports_what_it_never_reached_as_none():
    """Found by a review: the metrics read at an instant the run never reached took the last
    tick's value, and checks passed on it (the literal planar run, stopped at 1.31 s, "had"
    the stretched-arm error at 3.7 s). A duration below one tick now runs one tick."""
    from tpsm_envs.errors import ConfigurationError

    tr = simulate("planar", duration=1e-15, progress=False)
    assert len(tr) == 1
    m = metrics(tr)
    assert all(m["events"][f"error_at_{t}"] is None for t in ("0.35", "1.0", "2.5", "3.7"))
    assert m["min_f_ar_after_start"] is None
    got = {c.quantity: c for c in checks(m, tr.band * 1.05)}
    for quantity in ("initial error removed by", "tracking error, arms stretched", "error zero again"):
        assert not got[quantity].ok and "not reached" in got[quantity].ours
    puma = metrics(simulate("puma", duration=1.0, progress=False))
    assert puma["max_abs_e_after_obstacle"] is None  # from t = 9.09 s
    with pytest.raises(ConfigurationError, match=r"^min_gap: must be a finite number >= 0, got nan$"):
        tr.active_intervals("bar_angle", min_gap=float("nan"))
    with pytest.raises(ConfigurationError, match=r"^duration: 13 s is 13,000,000,000 ticks of Ts = 1e-09 s"):
        simulate(scenarios.make("planar", Ts=1e-9), duration=13.0)  # 6 TB of series: refused, not swapped
    with pytest.raises(ConfigurationError, match=r"^engine: must be one of"):
        simulate("planar", duration=0.01, engine="gpu")
    with pytest.raises(ConfigurationError, match=r"^Ts \* u1_plus: the chattering band"):
        scenarios.make("puma", u1_plus=1e-320)  # the band underflows before its tenfold did
