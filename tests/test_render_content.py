"""What the scene and figure functions draw, read back from the artists (not from pixels).

Pinned here:

* :class:`render.PlanarScene`: the highlight circles sit on the link ends of the
  active ``x_max[k]`` / ``y_min[k]`` rows (points 1..6 of eqs. 45-46: the three
  link ends of robot 1, then those of robot 2), the star on the bar midpoint,
  the reference path is eq. (54) over the whole of [0, s_end], the limit lines
  sit at ``x = x_max`` and ``y = y_min`` and turn solid when one of their rows is
  active, the followed path is drawn as given (x, y), and the text names the time
  and the active rows;
* :class:`render.PumaScene`: an active ``collision[Pk]`` marks characteristic
  point k, ``p_A + ((k - 1) / (N_cp - 1)) L_bar w_A`` (rows ``P1..PN`` for
  ``i = 0..N-1`` of eq. 67), the robots are drawn through all their joint
  origins, the sphere is drawn where the geometry puts it, and moves with it;
* :func:`render.draw_frame_sequence`: each frame shows the tick
  ``searchsorted(t, time)``, at that tick's time (and obstacle position), the
  trail of the tracking point up to and including that tick (equal to the bar
  midpoint of each tick's geometry), and as active every inequality row in the
  active set at some tick within +-window;
* :mod:`plots`: the PUMA joint-speed panels have one curve per joint (six per
  robot) and the active-constraint panel circles a row at a frame when the row
  is active at a tick near the frame, not only at the frame's own tick.

Expected values come from the scenario's geometry, from the paper's formulas
written here, or from the trajectory arrays, never from the drawing code.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from matplotlib.figure import Figure
from mpl_toolkits.mplot3d import proj3d

from tpsm_envs import plots, render, scenarios, simulate

X_OBS_SPEED = (0.0, -0.5, 0.0)  # a moving sphere [m/s]


# --------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def planar():
    sc = scenarios.make("planar")
    return sc, simulate(sc, duration=0.05, engine="reference")


@pytest.fixture(scope="module")
def puma():
    sc = scenarios.make("puma", obstacle_velocity=X_OBS_SPEED)
    return sc, simulate(sc, duration=0.02, engine="reference")


def planar_scene(sc, **kwargs):
    ax = render.new_figure(320, 240)[1]
    return render.PlanarScene(ax, sc.params, **kwargs)


def puma_scene(sc):
    ax = render.new_figure(320, 240, projection="3d")[1]
    return render.PumaScene(ax, sc.params)


def link_end(geometry, k):
    """Point k (1-based) of eqs. (45)-(46): link ends 1..3 of robot 1, then 1..3 of robot 2."""
    robot = np.asarray(geometry[f"robot_{(k - 1) // 3}"])
    return robot[1 + (k - 1) % 3]  # row 0 is the base


def characteristic_point(geometry, k, n):
    """Point P_k of eq. (67): ``p_A + ((k - 1) / (n - 1)) (p_B - p_A)`` along the bar."""
    a, b = np.asarray(geometry["bar"])
    return a + (k - 1) / (n - 1) * (b - a)


def xy(line):
    return np.asarray(line.get_xydata(), dtype=float).reshape(-1, 2)


def xyz(line):
    return np.column_stack([np.asarray(c, dtype=float) for c in line.get_data_3d()]).reshape(-1, 3)


def sphere_vertices(scene):
    """The drawn sphere's mesh points, shape (N, 3) [m], after checking that they are the
    ones the surface was drawn from (its 2D projection, read through public API only)."""
    x, y, z = scene.sphere_mesh
    points = np.column_stack([x.ravel(), y.ravel(), z.ravel()])
    scene.ax.figure.canvas.draw()
    xs, ys, _ = proj3d.proj_transform(*points.T, scene.ax.get_proj())
    projected = np.column_stack([xs, ys])
    drawn = np.concatenate([path.vertices for path in scene.sphere.get_paths()])
    gap = np.linalg.norm(drawn[:, None, :] - projected[None], axis=2)
    assert gap.min(axis=1).max() < 1e-12 and gap.min(axis=0).max() < 1e-12  # the same points, both ways
    return points


def record_updates(monkeypatch, cls):
    """Spy on ``cls.update``: each call (scene, geometry, keyword arguments) is recorded, then drawn."""
    calls = []
    original = cls.update

    def spy(self, geometry, **kwargs):
        calls.append((self, geometry, kwargs))
        original(self, geometry, **kwargs)

    monkeypatch.setattr(cls, "update", spy)
    return calls


def quiet_trajectory(tr, on: dict[str, list[int]]):
    """``tr`` with only the equality rows and the given rows (name -> ticks) active."""
    active = np.zeros_like(tr.active)
    active[:, tr.equality] = True
    for name, ticks in on.items():
        active[ticks, tr.row_names.index(name)] = True
    return dataclasses.replace(tr, active=active)


# ---------------------------------------------------------- planar scene
def test_planar_highlights_sit_on_the_link_ends_of_the_active_rows(planar):
    """x_max[1] and y_min[5] circle link end 1 of robot 1 and link end 2 of robot 2, not joints."""
    sc, _ = planar
    g = sc.geometry(sc.q0 + 0.1)
    scene = planar_scene(sc)
    scene.update(g, active=["y_min[5]", "x_max[1]", "bar_length"])
    expected = np.array([link_end(g, 1), link_end(g, 5)])
    np.testing.assert_allclose(xy(scene.hits), expected, atol=1e-12)


def test_planar_highlight_of_a_bar_end(planar):
    """x_max[3] and y_min[6] are the bar ends (the link ends the bar is held by)."""
    sc, _ = planar
    g = sc.geometry(sc.q0)
    scene = planar_scene(sc)
    scene.update(g, active=["x_max[3]", "y_min[6]"])
    np.testing.assert_allclose(xy(scene.hits), np.asarray(g["bar"]), atol=1e-12)
    scene.update(g, active=["bar_angle"])
    assert xy(scene.hits).size == 0


def test_planar_star_is_the_bar_midpoint(planar):
    """The tracking point of eq. (49) is the midpoint of the bar ends."""
    sc, _ = planar
    g = sc.geometry(sc.q0 - 0.05)
    scene = planar_scene(sc)
    scene.update(g)
    a, b = np.asarray(g["bar"])
    np.testing.assert_allclose(xy(scene.star), [(a + b) / 2], atol=1e-12)
    np.testing.assert_allclose(xy(scene.bar), [a, b], atol=1e-12)


def test_planar_reference_path_is_eq54_over_the_whole_range(planar):
    """The thick green line samples eq. (54) from s = 0 to s = s_end."""
    sc, _ = planar
    scene = planar_scene(sc)
    (line,) = [ln for ln in scene.ax.lines if ln.get_color() == render.COLORS["reference"]]
    pts = xy(line)
    s = np.linspace(0.0, sc.params.s_end, len(pts))
    a = s + np.pi / 4
    expected = np.column_stack([2.0 * np.cos(a) - 2.0 * np.sin(a) ** 2, 2.6 * np.sin(a)])
    assert len(pts) >= 100
    np.testing.assert_allclose(pts, expected, atol=1e-12)


def test_puma_reference_path_is_eq70_over_the_whole_range(puma):
    """The green line of the PUMA scene runs from v_ref(0) to v_ref(s_end) of eq. (70)."""
    sc, _ = puma
    scene = puma_scene(sc)
    (line,) = [ln for ln in scene.ax.lines if ln.get_color() == render.COLORS["reference"]]
    pts = xyz(line)
    s_end = sc.params.s_end
    np.testing.assert_allclose(pts[0], [0.51, 1.111, 0.35], atol=1e-12)
    np.testing.assert_allclose(pts[-1], [0.51 - s_end / 10.0, 1.111, 0.35], atol=1e-12)


def test_planar_limit_lines_sit_at_x_max_and_y_min(planar):
    """The x limit is the vertical line x = x_max across the view, the y limit the horizontal y = y_min."""
    sc, _ = planar
    scene = planar_scene(sc)
    p = sc.params
    (x0, x1), (y0, y1) = render.PLANAR_LIMITS
    np.testing.assert_allclose(xy(scene.x_limit), [[p.x_max, y0], [p.x_max, y1]])
    np.testing.assert_allclose(xy(scene.y_limit), [[x0, p.y_min], [x1, p.y_min]])


@pytest.mark.parametrize(
    ("active", "x_solid", "y_solid"),
    [([], False, False), (["x_max[2]"], True, False), (["y_min[4]", "bar_angle"], False, True)],
)
def test_planar_active_limit_is_solid(planar, active, x_solid, y_solid):
    """A limit with an active row is drawn solid (and thicker), the others dashed."""
    sc, _ = planar
    scene = planar_scene(sc)
    scene.update(sc.geometry(sc.q0), active=["x_max[1]", "y_min[1]"])  # both solid first
    scene.update(sc.geometry(sc.q0), active=active)
    for line, solid in ((scene.x_limit, x_solid), (scene.y_limit, y_solid)):
        assert line.get_linestyle() == ("-" if solid else "--")
        assert (line.get_linewidth() > 1.0) == solid


def test_planar_followed_path_drawn_as_given(planar):
    """The followed path is drawn through the given (x, y) positions, and cleared without one."""
    sc, _ = planar
    scene = planar_scene(sc)
    f = np.array([[0.1, -1.0], [0.4, -1.2], [0.9, -1.5]])
    scene.update(sc.geometry(sc.q0), followed=f)
    np.testing.assert_allclose(xy(scene.followed), f)
    scene.update(sc.geometry(sc.q0))
    assert xy(scene.followed).size == 0


def test_planar_text_names_time_and_active_rows(planar):
    """The text gives t with two decimals and the active inequality rows (bar_length left out)."""
    sc, _ = planar
    scene = planar_scene(sc)
    scene.update(sc.geometry(sc.q0), active=["bar_length", "x_max[3]", "bar_angle"], t=0.5)
    assert scene.text.get_text() == "t = 0.50 s\nactive: x_max[3], bar_angle"
    scene.update(sc.geometry(sc.q0), active=["bar_length"])
    assert scene.text.get_text() == "active: none"


# ------------------------------------------------------------ PUMA scene
@pytest.mark.parametrize("ks", [[1], [3], [2, 7]])
def test_puma_collision_highlight_marks_point_k(puma, ks):
    """collision[Pk] marks characteristic point k (P1 at robot A's tool, P_N at the far bar end)."""
    sc, _ = puma
    n = sc.params.N_cp
    g = sc.geometry(sc.q0, 0.0)
    assert [f"collision[P{i + 1}]" for i in range(n)] == [r for r in sc.supervisor.level1.row_names if "[P" in r]
    scene = puma_scene(sc)
    scene.update(g, active=["rigid.L", *(f"collision[P{k}]" for k in ks)])
    expected = np.array([characteristic_point(g, k, n) for k in ks])
    np.testing.assert_allclose(xyz(scene.hits), expected, atol=1e-12)
    np.testing.assert_allclose(xyz(scene.points)[[k - 1 for k in ks]], expected, atol=1e-12)


def red_pixels(frame) -> int:
    """Pixels of the highlight colour (tab:red, (214, 39, 40)), within a small tolerance."""
    return int(np.sum(np.all(np.abs(frame.astype(int) - (214, 39, 40)) <= 12, axis=-1)))


def test_puma_collision_highlight_is_visible_in_the_frame(puma):
    """The marks on the active points are drawn, not hidden inside the bar (the prism, a
    collection, was drawn over them: the rendered frame had no red pixel; a review)."""
    sc, _ = puma
    renderer = render.SceneRenderer("puma", sc.params, width=640, height=480)
    g = sc.geometry(sc.q0, 0.0)
    try:
        assert red_pixels(renderer.frame(g, active=["rigid.L"])) == 0
        assert red_pixels(renderer.frame(g, active=["collision[P3]", "collision[P4]"])) > 40
    finally:
        renderer.close()


def test_puma_robots_drawn_through_all_joint_origins(puma):
    """Each robot polyline passes through every row of its geometry (base, joint origins, tool)."""
    sc, _ = puma
    g = sc.geometry(sc.q0 + 0.05, 0.0)
    scene = puma_scene(sc)
    scene.update(g, followed=np.array([[0.5, 1.1, 0.3], [0.4, 1.0, 0.35]]))
    for line, key in zip(scene.robots, ("robot_0", "robot_1"), strict=True):
        np.testing.assert_allclose(xyz(line), np.asarray(g[key]), atol=1e-12)
    np.testing.assert_allclose(xyz(scene.followed), [[0.5, 1.1, 0.3], [0.4, 1.0, 0.35]])


def test_puma_sphere_follows_the_moving_obstacle(puma):
    """The sphere is drawn around the geometry's obstacle centre, and redrawn when it moves."""
    sc, _ = puma
    radius = sc.params.R_so
    scene = puma_scene(sc)
    for t in (0.0, 0.4):
        g = sc.geometry(sc.q0, t)
        centre = np.asarray(sc.params.obstacle_center) + t * np.asarray(X_OBS_SPEED)
        np.testing.assert_allclose(g["obstacle_center"], centre)
        scene.update(g)
        dist = np.linalg.norm(sphere_vertices(scene) - centre, axis=1)
        np.testing.assert_allclose(dist, radius, atol=1e-9)


def test_puma_text_leaves_out_rigid_rows(puma):
    """The PUMA text names the active inequality rows only."""
    sc, _ = puma
    scene = puma_scene(sc)
    scene.update(sc.geometry(sc.q0, 0.0), active=["rigid.L", "collision[P2]", "bar_tilt"], t=1.234)
    assert scene.text.get_text() == "t = 1.23 s\nactive: collision[P2], bar_tilt"


# ------------------------------------------------------- frame sequence
def test_frame_sequence_planar_frames_trails_and_times(planar, monkeypatch, tmp_path):
    """Frame f shows tick searchsorted(t, times[f]), its time, and the bar-midpoint trail up to that tick."""
    sc, tr = planar
    calls = record_updates(monkeypatch, render.PlanarScene)
    times = [float(tr.t[0]), float(tr.t[37]), float(tr.t[80]), 1.0]  # the last one beyond the run
    out = render.draw_frame_sequence(tr, sc, tmp_path / "seq.png", times, columns=2)
    assert out.exists()
    ticks = [0, 37, 80, len(tr) - 1]
    assert len(calls) == len(ticks)
    mids = np.array([np.asarray(sc.geometry(q)["bar"]).mean(axis=0) for q in tr.q])
    assert np.ptp(mids, axis=0).max() > 1e-3  # the bar moves: a wrong tick would show
    for (_, geom, kw), i in zip(calls, ticks, strict=True):
        assert kw["t"] == pytest.approx(tr.t[i], abs=0.0)
        np.testing.assert_allclose(geom["bar"], sc.geometry(tr.q[i])["bar"], atol=1e-12)
        followed = np.asarray(kw["followed"])
        assert followed.shape == (i + 1, 2)
        np.testing.assert_allclose(followed, mids[: i + 1], atol=1e-9)


def test_frame_sequence_active_window_is_plus_minus_window(planar, monkeypatch, tmp_path):
    """A row active at some tick within +-window of the frame is active there (and circled), one beyond is not."""
    sc, tr = planar
    half = 5  # window / Ts
    tr = quiet_trajectory(
        tr,
        {
            "x_max[2]": [50 + half],
            "y_min[4]": [50 - half],
            "bar_angle": [50],
            "x_max[5]": [51 + half],
            "y_min[1]": [49 - half],
        },
    )
    calls = record_updates(monkeypatch, render.PlanarScene)
    render.draw_frame_sequence(tr, sc, tmp_path / "seq.png", [float(tr.t[50])], window=half * tr.sample_time)
    ((scene, geom, kw),) = calls
    assert set(kw["active"]) == {"x_max[2]", "y_min[4]", "bar_angle"}
    np.testing.assert_allclose(xy(scene.hits), [link_end(geom, 2), link_end(geom, 4)], atol=1e-12)
    assert xy(scene.bar_outline).size > 0
    assert scene.x_limit.get_linestyle() == "-" and scene.y_limit.get_linestyle() == "-"


def test_frame_sequence_puma_obstacle_time_trail_and_hits(puma, monkeypatch, tmp_path):
    """PUMA frames: the sphere at the frame's time, the bar-midpoint trail, collision[P3] on point 3."""
    sc, tr = puma
    n = sc.params.N_cp
    tr = quiet_trajectory(tr, {"collision[P3]": [60]})
    calls = record_updates(monkeypatch, render.PumaScene)
    render.draw_frame_sequence(tr, sc, tmp_path / "seq.png", [float(tr.t[20]), float(tr.t[60])], columns=2, window=0)
    assert len(calls) == 2
    mids = np.array([np.asarray(sc.geometry(q, t)["bar"]).mean(axis=0) for q, t in zip(tr.q, tr.t, strict=True)])
    for (scene, geom, kw), i in zip(calls, (20, 60), strict=True):
        assert kw["t"] == pytest.approx(tr.t[i], abs=0.0)
        centre = np.asarray(sc.params.obstacle_center) + tr.t[i] * np.asarray(X_OBS_SPEED)
        np.testing.assert_allclose(geom["obstacle_center"], centre, atol=1e-12)
        dist = np.linalg.norm(sphere_vertices(scene) - centre, axis=1)
        np.testing.assert_allclose(dist, sc.params.R_so, atol=1e-9)
        followed = np.asarray(kw["followed"])
        assert followed.shape == (i + 1, 3)
        np.testing.assert_allclose(followed, mids[: i + 1], atol=1e-12)
    assert tr.t[60] * abs(X_OBS_SPEED[1]) > 1e-3  # the obstacle has moved by then
    assert calls[0][2]["active"] == []
    assert calls[1][2]["active"] == ["collision[P3]"]
    g = calls[1][1]
    np.testing.assert_allclose(xyz(calls[1][0].hits), [characteristic_point(g, 3, n)], atol=1e-12)


# ---------------------------------------------------------------- plots
def saved_figures(monkeypatch):
    """Record the figures that are saved (without writing them)."""
    figs = []
    monkeypatch.setattr(Figure, "savefig", lambda self, *a, **k: figs.append(self))
    return figs


def test_puma_joint_speed_panels_have_all_six_joints(puma, monkeypatch, tmp_path):
    """Fig. 9: the top two panels hold one curve per joint of robot A and of robot B (six each)."""
    tr = puma[1]
    figs = saved_figures(monkeypatch)
    plots.figure_puma_supervisor(tr, tmp_path / "f9.png", "Fig. 9", frames=[0.0, 0.01])
    (fig,) = figs
    for ax, sl in zip(fig.axes[:2], tr.joints, strict=True):
        curves = [ln for ln in ax.lines if ln.get_label().startswith("joint")]
        assert [ln.get_label() for ln in curves] == [f"joint {k}" for k in range(1, 7)]
        for ln, j in zip(curves, range(sl.start, sl.stop), strict=True):
            np.testing.assert_array_equal(ln.get_ydata(), tr.qdot[:, j])


def test_planar_joint_speed_panel_has_three_joints(planar, monkeypatch, tmp_path):
    """Fig. 5: the joint-speed panel holds the three joints of robot 1."""
    tr = planar[1]
    figs = saved_figures(monkeypatch)
    plots.figure_planar_supervisor(tr, tmp_path / "f5.png", "Fig. 5", frames=[0.0])
    curves = [ln for ln in figs[0].axes[2].lines if ln.get_label().startswith(r"$\dot q")]
    assert len(curves) == 3
    for j, ln in enumerate(curves):
        np.testing.assert_array_equal(ln.get_ydata(), tr.qdot[:, j])


def test_active_panel_circles_rows_active_near_a_frame(planar, monkeypatch, tmp_path):
    """A row active a few ticks before or after a frame (within 0.05 s) is circled at the frame; far ones are not."""
    tr = planar[1]
    ts = 0.01  # a coarser clock, so that 0.05 s is 5 ticks of the 100
    tr = dataclasses.replace(tr, t=np.arange(len(tr)) * ts, sample_time=ts)
    j = 50
    # both ends of +-5 ticks count (the window was [j - 5, j + 5) before a review)
    tr = quiet_trajectory(tr, {"x_max[1]": [j - 5], "x_max[4]": [j + 5], "y_min[2]": [j - 6], "y_min[6]": [j + 6]})
    figs = saved_figures(monkeypatch)
    plots.figure_planar_supervisor(tr, tmp_path / "f5.png", "Fig. 5", frames=[float(tr.t[j])])
    ax = figs[0].axes[4]
    rows = [t.get_text() for t in ax.get_yticklabels()]
    assert rows == ["x_max[1]", "x_max[4]", "y_min[2]", "y_min[6]"]
    circled = {
        rows[round(ln.get_ydata()[0]) - 1] for ln in ax.lines if ln.get_marker() == "o" and ln.get_mfc() == "none"
    }
    assert circled == {"x_max[1]", "x_max[4]"}
    for ln in ax.lines:
        if ln.get_marker() == "o":
            assert ln.get_xdata()[0] == pytest.approx(tr.t[j])


def test_puma_equality_panel_draws_the_band_and_the_worst_rows(puma, monkeypatch, tmp_path):
    """Fig. 9's third panel: max |phi_eq|, max |sigma_eq| over the six rigid-body rows and the
    band T_s u1+ (eq. 41) as a horizontal line."""
    tr = puma[1]
    figs = saved_figures(monkeypatch)
    plots.figure_puma_supervisor(tr, tmp_path / "f9.png", "Fig. 9", frames=[0.0])
    ax = figs[0].axes[2]
    lines = {ln.get_label(): ln for ln in ax.lines}
    band = lines[r"$T_s u_1^+$"]
    assert tr.band == pytest.approx(2e-3)  # Ts u1+ of Section 8.3
    np.testing.assert_allclose(band.get_ydata(), [tr.band, tr.band])
    eq = tr.equality
    np.testing.assert_array_equal(lines[r"max $|\phi_{1,eq,i}|$"].get_ydata(), np.abs(tr.phi[:, eq]).max(axis=1))
    np.testing.assert_array_equal(lines[r"max $|\sigma_{1,eq,i}|$"].get_ydata(), np.abs(tr.sigma[:, eq]).max(axis=1))


# ------------------------------------------------------------ the docs' images
def _redraw_module():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "docs" / "images" / "redraw.py"
    spec = importlib.util.spec_from_file_location("tpsm_docs_redraw", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module, path.parent


@pytest.mark.parametrize("name", ["planar_bar_carry_v0.png", "puma_bar_carry_v0.png"])
def test_the_docs_images_are_todays_frames(name):
    """The README's and docs/envs.md's frames are what the environment renders today (a review:
    the planar one had been drawn before the level-1 change 4237e27, the arms and the followed
    path elsewhere; 4,069 pixels differed). The joint positions the image shows (recorded in it by
    docs/images/redraw.py) are today's run; and where the matplotlib that drew it is this one, the
    frame is the same pixel by pixel (another version moves text, anti-aliasing and the 3D
    projection: 12 % of the PUMA frame's pixels with matplotlib 3.7). Redraw with
    ``python docs/images/redraw.py``."""
    from PIL import Image

    redraw, folder = _redraw_module()
    stored = Image.open(folder / name)
    assert "q" in stored.info, f"{name} does not record its q; redraw with python docs/images/redraw.py"
    env_id, t = redraw.IMAGES[name]
    fresh, q = redraw.frame(env_id, t)
    # 1e-6 rad: the round-off of other CPUs and versions, far below any change of the run
    np.testing.assert_allclose(q, [float(x) for x in stored.info["q"].split()], rtol=0, atol=1e-6)
    doc = np.asarray(stored.convert("RGB")).astype(int)
    assert fresh.shape == doc.shape == (480, 640, 3)
    if stored.info.get("Software") == redraw.software():
        differing = int((np.abs(fresh.astype(int) - doc).sum(axis=-1) > 30).sum())
        assert differing == 0, f"{name}: {differing} pixels differ; redraw with python docs/images/redraw.py"


def test_the_text_names_a_safe_stop_in_red(planar, puma):
    """A rendering review: a frame after a safe stop read "active: none" and nothing else. The
    status line follows the rows, in the highlight colour, and goes with the next update."""
    import matplotlib
    from matplotlib.colors import to_rgba

    for scene, geometry in (
        (planar_scene(planar[0]), planar[0].geometry(planar[0].q0)),
        (puma_scene(puma[0]), puma[0].geometry(puma[0].q0, 0.0)),
    ):
        scene.update(geometry, t=0.5, status="safe stop: excursion")
        assert scene.text.get_text() == "t = 0.50 s\nactive: none\nsafe stop: excursion"
        assert to_rgba(scene.text.get_color()) == to_rgba(render.COLORS["active"])
        scene.update(geometry, t=0.52)
        assert scene.text.get_text() == "t = 0.52 s\nactive: none"
        assert to_rgba(scene.text.get_color()) == to_rgba(matplotlib.rcParams["text.color"])


def test_an_environment_frame_after_a_safe_stop_says_so():
    """The environment passes its engine's stop reason to the frame (the review's planar excursion)."""
    import gymnasium as gym

    import tpsm_envs  # noqa: F401

    env = gym.make("tpsm_envs/PlanarBarCarry-v0", render_mode="rgb_array")  # 640 x 480: 8 pt text
    env.reset(seed=0, options={"disturbance_amplitude": 200.0})
    before = env.render()
    info = {}
    for _ in range(100):
        _, _, terminated, _, info = env.step(env.action_space.sample())
        if terminated:
            break
    assert info["shield"]["reason"] == "excursion"
    text = env.unwrapped._renderer.scene.text
    after = env.render()
    assert text.get_text().endswith("\nsafe stop: excursion")
    red = np.array([214, 39, 40])
    n_red = [int(np.sum(np.all(np.abs(f[:60, :300].astype(int) - red) < 60, axis=-1))) for f in (before, after)]
    assert n_red[0] == 0 and n_red[1] > 20  # the corner text is red
    env.close()


@pytest.mark.parametrize("kind", ["planar", "puma"])
def test_the_default_view_holds_the_whole_paper_run(kind):
    """A rendering review: robot B's links reached y = 2.13 m, past the PUMA view's 2.0 m, and were
    drawn outside the 3D box. Every drawn point of the paper's run lies inside the default view."""
    sc = scenarios.make(kind)
    tr = simulate(sc, duration=11.0)
    limits = np.array(render.PLANAR_LIMITS if kind == "planar" else render.PUMA_LIMITS)
    keys = ("robot_0", "robot_1", "bar") + (() if kind == "planar" else ("points",))
    for k in range(0, len(tr), 50):
        g = sc.geometry(tr.q[k]) if kind == "planar" else sc.geometry(tr.q[k], tr.t[k])
        pts = np.vstack([np.asarray(g[key]) for key in keys])
        assert np.all(pts >= limits[:, 0]) and np.all(pts <= limits[:, 1]), (kind, tr.t[k])
