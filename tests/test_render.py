"""Scene drawing (Figs. 6 and 10) and the environments' render modes (issue 4)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

import tpsm_envs  # noqa: F401
from tpsm_envs import render, scenarios, simulate
from tpsm_envs.envs import ENV_IDS

PLANAR, PUMA = ENV_IDS
KIND = {PLANAR: "planar", PUMA: "puma"}
ACTIVE = {"planar": ["x_max[3]", "y_min[6]", "bar_angle"], "puma": ["collision[P2]", "collision[P3]", "bar_tilt"]}


def geometry(sc, q=None, t=0.0):
    q = sc.q0 if q is None else q
    return sc.geometry(q) if sc.name == "planar" else sc.geometry(q, t)


def assert_frame(frame, height, width):
    assert isinstance(frame, np.ndarray) and frame.dtype == np.uint8
    assert frame.shape == (height, width, 3)
    assert frame.std() > 5  # not a blank canvas


@pytest.mark.parametrize("kind", ["planar", "puma"])
def test_render_rgb_frames_and_active_highlight(kind):
    sc = scenarios.make(kind)
    g = geometry(sc)
    plain = render.render_rgb(kind, sc.params, g, width=320, height=240)
    assert_frame(plain, 240, 320)
    lit = render.render_rgb(kind, sc.params, g, active=ACTIVE[kind], width=320, height=240)
    red = np.array([214, 39, 40])  # tab:red, the highlight colour
    n_red = [int(np.sum(np.all(np.abs(f.astype(int) - red) < 30, axis=-1))) for f in (plain, lit)]
    assert n_red[1] > n_red[0] + 20


@pytest.mark.parametrize("kind", ["planar", "puma"])
def test_scene_renderer_reuses_its_figure(kind):
    sc = scenarios.make(kind)
    r = render.SceneRenderer(kind, sc.params, 200, 160)
    fig = r.fig
    first = r.frame(geometry(sc), followed=None, t=0.0)
    q = sc.q0 + 0.05
    followed = np.zeros((2, 2 if kind == "planar" else 3))
    second = r.frame(geometry(sc, q), followed=followed, t=0.5)
    assert r.fig is fig
    assert_frame(first, 160, 200)
    assert not np.array_equal(first, second)
    r.close()
    r.close()  # twice is fine
    with pytest.raises(RuntimeError, match="the renderer was closed"):  # was a bare AttributeError
        r.frame(geometry(sc), t=1.0)


def test_draw_functions_on_user_axes():
    fig = Figure(figsize=(6, 3))
    FigureCanvasAgg(fig)
    sc = scenarios.make("planar")
    ax = fig.add_subplot(1, 2, 1)
    scene = render.draw_planar_scene(ax, sc.params, geometry(sc), active=["bar_angle"], t=0.0)
    assert isinstance(scene, render.PlanarScene)
    assert scene.bar_outline.get_xydata().size > 0  # the active bar-angle limit outlines the bar
    pu = scenarios.make("puma")
    ax3 = fig.add_subplot(1, 2, 2, projection="3d")
    scene3 = render.draw_puma_scene(ax3, pu.params, geometry(pu), active=["collision[P4]"])
    assert isinstance(scene3, render.PumaScene)
    assert len(scene3.hits.get_data_3d()[0]) == 1
    assert_frame(render.figure_to_rgb(fig), 300, 600)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_env_rgb_array_frames(env_id):
    env = gym.make(env_id, render_mode="rgb_array", backend="reference", control_dt=0.002, width=240, height=180)
    env.reset(seed=0)
    assert_frame(env.render(), 180, 240)
    renderer = env.unwrapped._renderer
    for _ in range(2):
        env.step(env.action_space.sample())
    assert_frame(env.render(), 180, 240)
    assert env.unwrapped._renderer is renderer  # one figure for the whole episode
    assert env.unwrapped._trace.size == 3  # the followed path: start plus one point per step
    env.close()
    assert_frame(env.render(), 180, 240)  # usable after close


@pytest.mark.filterwarnings("error")
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_env_human_mode_headless(env_id):
    env = gym.make(env_id, render_mode="human", backend="reference", control_dt=0.002, width=160, height=120)
    env.reset()
    env.step(env.action_space.sample())
    assert env.render() is None
    env.close()


def test_render_without_mode_warns():
    env = gym.make(PLANAR, backend="reference", control_dt=0.002)
    env.reset()
    with pytest.warns(UserWarning, match="render_mode"):
        assert env.render() is None


def test_record_video_writes_a_file(tmp_path):
    env = gym.make(PLANAR, render_mode="rgb_array", backend="reference", control_dt=0.01, width=160, height=128)
    env = gym.wrappers.RecordVideo(
        env, str(tmp_path / "videos"), episode_trigger=lambda episode: True, disable_logger=True
    )
    env.reset(seed=0)
    for _ in range(6):
        env.step(env.action_space.sample())
    env.close()
    videos = list((tmp_path / "videos").glob("*.mp4"))
    assert len(videos) == 1 and videos[0].stat().st_size > 1000


def test_draw_frame_sequence_for_the_reproduction(tmp_path):
    sc = scenarios.make("planar")
    tr = simulate(sc, duration=0.05, engine="reference")
    out = render.draw_frame_sequence(tr, sc, tmp_path / "fig6_frames.png", np.linspace(0, 0.05, 4), columns=2)
    assert out.exists() and out.stat().st_size > 10_000


def test_draw_frame_sequence_titles(tmp_path, monkeypatch):
    sc = scenarios.make("planar")
    tr = simulate(sc, duration=0.05, engine="reference")
    seen = []
    monkeypatch.setattr("matplotlib.axes.Axes.set_title", lambda self, text, **kw: seen.append(text))
    times = np.linspace(0, 0.05, 2)
    render.draw_frame_sequence(tr, sc, tmp_path / "a.png", times, columns=2, titles=["first", "second"])
    assert seen == ["first", "second"]
    with pytest.raises(ValueError, match="titles: need one per frame"):
        render.draw_frame_sequence(tr, sc, tmp_path / "b.png", times, titles=["only one"])
    assert not (tmp_path / "b.png").exists()


def test_the_figures_leave_the_process_backend_and_pyplot_alone(tmp_path):
    """A rendering review: plots and tpsm-eval's results.png switched matplotlib to Agg for the
    whole process (``matplotlib.use``), after which a human-mode environment stops showing its
    window (render._interactive_backend() turns False). They now draw on their own Agg canvases,
    and leave no pyplot figure behind."""
    import subprocess
    import sys

    code = """
import matplotlib
matplotlib.use("svg")  # a stand-in for the user's backend: neither Agg nor the default
import matplotlib.pyplot as plt
import sys
from pathlib import Path
from tpsm_envs import plots, simulate
from baselines.evaluate import evaluate, write_results

tr = simulate("planar", duration=0.2)
out = Path(sys.argv[1])
plots.figure_errors(tr, out / "e.png", "e")
plots.figure_planar_supervisor(tr, out / "s.png", "s")
plots.figure_compare({"a": tr}, out / "c.png", "c")
write_results(evaluate("analytic", "planar", episodes=1, max_episode_steps=3, progress=False), out / "eval")
print(matplotlib.get_backend(), len(plt.get_fignums()))
"""
    proc = subprocess.run([sys.executable, "-c", code, str(tmp_path)], capture_output=True, text=True, check=False)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.split() == ["svg", "0"]
    for name in ("e.png", "s.png", "c.png", "eval/results.png"):
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("kind", ["planar", "puma"])
def test_a_smaller_frame_is_the_default_frame_at_a_lower_resolution(kind):
    """A rendering review: at 320 x 240 (a common video size) text kept its 640 x 480 size in
    pixels and the axis labels were cut off. Text and lines now scale with the frame: the small
    frame is the default one averaged 2 x 2, up to anti-aliasing (mean difference 1.6-1.9 levels
    of 255; 9-11 before)."""
    sc = scenarios.make(kind)
    g = geometry(sc)
    frames = {}
    for w, h in ((640, 480), (320, 240)):
        r = render.SceneRenderer(kind, sc.params, w, h)
        frames[w] = r.frame(g, t=1.0).astype(float)
        r.close()
    halved = frames[640].reshape(240, 2, 320, 2, 3).mean(axis=(1, 3))
    assert np.abs(halved - frames[320]).mean() < 4.0


# ------------------------------------------------- kept decorations (blitting)
def _frame_calls(kind, sc, n=6, seed=0):
    """Renderer calls along a made-up motion: joints moved, time on, rows active, a safe stop."""
    rng = np.random.default_rng(seed)
    dim = 2 if kind == "planar" else 3
    calls = []
    for k in range(n):
        q = sc.q0 + 0.08 * k * rng.standard_normal(sc.q0.shape)
        active = ACTIVE[kind][: k % 4]
        calls.append(
            {
                "geometry": geometry(sc, q, t=0.5 * k),
                "followed": np.cumsum(0.02 * rng.standard_normal((k + 1, dim)), axis=0) + 0.5,
                "active": active,
                "t": 0.5 * k,
                "status": "safe stop: excursion" if k == n - 1 else None,
            }
        )
    return calls


def _scenario(kind):
    # PUMA with a moving sphere (Section 6.4), so that its surface is drawn anew between frames.
    return scenarios.make("puma", obstacle_velocity=(0.05, -0.05, 0.02)) if kind == "puma" else scenarios.make(kind)


@pytest.mark.parametrize("kind", ["planar", "puma"])
def test_kept_decorations_give_the_pixels_of_whole_draws(kind):
    """SceneRenderer's default draws the axes' ticks, labels, panes and grid once and only the
    scene's artists per frame; every frame must be the whole draw's, byte for byte, also after
    the view changes (the kept background is drawn again) and on a PUMA scene whose sphere
    moves (mplot3d orders it against the bar by depth each frame)."""
    sc = _scenario(kind)
    kept = render.SceneRenderer(kind, sc.params, 320, 240)
    whole = render.SceneRenderer(kind, sc.params, 320, 240, blit=False)
    calls = _frame_calls(kind, sc)
    for k, call in enumerate(calls):
        if k == 3:  # a new view: stale ticks or panes would differ from here on
            for r in (kept, whole):
                ax = r.scene.ax
                ax.set_xlim(*(np.array(ax.get_xlim()) + 0.3))
                if kind == "puma":
                    ax.view_init(elev=40.0, azim=-35.0)
        a, b = kept.frame(**call), whole.frame(**call)
        assert_frame(a, 240, 320)
        assert np.array_equal(a, b), f"frame {k}: {np.count_nonzero(np.any(a != b, axis=-1))} pixels differ"
    kept.close()
    whole.close()


@pytest.mark.parametrize("kind", ["planar", "puma"])
def test_kept_decorations_are_drawn_once_per_view(kind):
    """The fast path is taken: the whole figure is drawn for the first frame and after a change
    of view only, not per frame; with blit=False, every frame."""
    sc = _scenario(kind)
    counts = {}
    for blit in (True, False):
        r = render.SceneRenderer(kind, sc.params, 200, 160, blit=blit)
        draws = []
        canvas_draw = r.fig.canvas.draw
        r.fig.canvas.draw = lambda *a, _d=canvas_draw, **k: (draws.append(1), _d(*a, **k))[1]
        calls = _frame_calls(kind, sc, n=5)
        for call in calls[:3]:
            r.frame(**call)
        r.scene.ax.set_ylim(*(np.array(r.scene.ax.get_ylim()) - 0.2))
        for call in calls[3:]:
            r.frame(**call)
        counts[blit] = len(draws)
        r.close()
    assert counts == {True: 2, False: 5}


def test_a_figure_changed_beyond_the_scene_is_drawn_whole():
    """An axes a user adds to the renderer's figure is not in the kept background: the
    renderer falls back to whole draws and the frame still shows it."""
    sc = scenarios.make("planar")
    kept = render.SceneRenderer("planar", sc.params, 320, 240)
    whole = render.SceneRenderer("planar", sc.params, 320, 240, blit=False)
    calls = _frame_calls("planar", sc, n=3)
    assert np.array_equal(kept.frame(**calls[0]), whole.frame(**calls[0]))
    for r in (kept, whole):
        inset = r.fig.add_axes((0.6, 0.6, 0.3, 0.3))
        inset.plot([0, 1], [1, 0], color="k")
    assert not kept._blitter.can_blit()
    for call in calls[1:]:
        assert np.array_equal(kept.frame(**call), whole.frame(**call))
    with pytest.raises(TypeError, match="blit: must be a bool"):
        render.SceneRenderer("planar", sc.params, blit="yes")


def test_a_2d_artist_under_the_ticks_or_a_grid_is_drawn_whole():
    """A 2D axes draws an artist whose zorder is at or below the axis' (1.5: ticks and grid)
    before them; over a kept background it would cover the grid. Such a scene, or one with
    the axis above the lines, falls back to whole draws, with the grid the same pixels."""
    sc = scenarios.make("planar")
    calls = _frame_calls("planar", sc, n=2)
    for change in ("grid", "low artist", "axis above"):
        kept = render.SceneRenderer("planar", sc.params, 320, 240)
        whole = render.SceneRenderer("planar", sc.params, 320, 240, blit=False)
        for r in (kept, whole):
            ax = r.scene.ax
            if change == "grid":
                ax.grid(True, lw=3.0)
            elif change == "low artist":
                ax.plot([-3.0, 3.0], [0.0, 0.5], color="k", lw=4.0, zorder=1.0)
            else:
                ax.set_axisbelow(False)  # ticks and grid at zorder 2.5, above the links
        expected_kept = change == "grid"  # the grid sits under every scene artist
        assert kept._blitter.can_blit() is expected_kept, change
        for call in calls:
            assert np.array_equal(kept.frame(**call), whole.frame(**call)), change
