"""Scene drawing for the paper's two scenarios: Fig. 6 (planar 3R) and Fig. 10 (PUMA).

Headless: figures are plain :class:`matplotlib.figure.Figure` objects on an Agg
canvas (no pyplot, no global state) unless a window is asked for.

The building blocks are reusable outside the environments:

* :class:`PlanarScene` / :class:`PumaScene` create the artists of one scene on
  an axes once, and :meth:`~PlanarScene.update` moves them to a new
  configuration (cheap: no artist is re-created between frames);
* :func:`draw_planar_scene` / :func:`draw_puma_scene` do both in one call;
* :class:`SceneRenderer` keeps one figure per environment and returns each
  frame as an RGB array (:func:`figure_to_rgb`);
* :func:`render_rgb` draws one frame from scratch;
* :func:`draw_frame_sequence` draws the paper's twelve-frame figure from a
  :class:`~tpsm_envs.sim.Trajectory`.

Inputs are the drawable geometry of the scenario
(``scenario.geometry(q)`` for the planar task, ``scenario.geometry(q, t)`` for
PUMA; see :func:`~tpsm_envs.scenarios.planar_bar.planar_geometry` and
:func:`~tpsm_envs.scenarios.puma_bar.puma_geometry`), the scenario parameters,
and optionally the path followed so far and the names of the active level-1
rows (``scenario.supervisor.level1.row_names``).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "PlanarScene",
    "PumaScene",
    "SceneRenderer",
    "draw_frame_sequence",
    "draw_planar_scene",
    "draw_puma_scene",
    "figure_to_rgb",
    "new_figure",
    "planar_reference_path",
    "puma_reference_path",
    "render_rgb",
]

#: Colours of the paper's figures (Fig. 6 and Fig. 10 captions).
COLORS = {
    "reference": "tab:green",
    "followed": "tab:blue",
    "limit": "tab:red",
    "link": "c",
    "joint": "k",
    "base": "0.35",
    "bar": "m",
    "bar3d": "0.55",
    "star": "tab:blue",
    "active": "tab:red",
    "obstacle": "tab:orange",
    "robot_a": "tab:blue",
    "robot_b": "tab:purple",
    "point": "0.3",
}

#: Default view of the planar scene [m].
PLANAR_LIMITS = ((-3.6, 3.2), (-3.1, 3.3))
#: Default view of the PUMA operation area [m] (Fig. 10 shows a detail of it); y up to 2.2 m
#: holds robot B, whose base is at y = 2 m and whose links reach 2.13 m behind it.
PUMA_LIMITS = ((-0.6, 1.0), (0.0, 2.2), (-0.3, 1.0))


# --------------------------------------------------------------------- figures
def new_figure(
    width: int = 640, height: int = 480, dpi: float = 100, projection: str | None = None, human: bool = False
):
    """A figure of ``width x height`` pixels with one axes.

    Args:
        width, height: Size [pixel].
        dpi: Dots per inch (only the ratio to the pixel size matters).
        projection: ``None`` (2D) or ``"3d"``.
        human: Create it through pyplot so that an interactive backend can show
            it in a window; by default an off-screen Agg canvas.

    Returns:
        ``(figure, axes)``.
    """
    size = (width / dpi, height / dpi)
    if human:
        import matplotlib.pyplot as plt

        fig = plt.figure(figsize=size, dpi=dpi)
    else:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        fig = Figure(figsize=size, dpi=dpi)
        FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1, projection=projection)
    return fig, ax


def figure_to_rgb(fig) -> NDArray[np.uint8]:
    """Draw the figure and return its pixels, uint8 of shape (H, W, 3)."""
    fig.canvas.draw()
    rgba = np.asarray(fig.canvas.buffer_rgba())
    return np.ascontiguousarray(rgba[..., :3])


def _interactive_backend() -> bool:
    """Whether pyplot's backend can show a window (Agg, the headless default, cannot)."""
    import matplotlib

    try:  # matplotlib >= 3.9
        from matplotlib.backends import BackendFilter, backend_registry

        interactive = backend_registry.list_builtin(BackendFilter.INTERACTIVE)
    except ImportError:  # pragma: no cover - older matplotlib
        from matplotlib import rcsetup

        interactive = rcsetup.interactive_bk  # type: ignore[attr-defined]  # removed in 3.11
    return matplotlib.get_backend().lower() in [b.lower() for b in interactive]


# ------------------------------------------------------------ reference paths
def planar_reference_path(params, samples: int = 400) -> NDArray[np.float64]:
    """Positions ``(x_V,ref, y_V,ref)`` of the reference path of eq. (54) [m], shape (samples, 2)."""
    from tpsm_envs.scenarios.planar_bar import PlanarPath

    path = PlanarPath(params.s_end)
    return np.array([path(s)[:2] for s in np.linspace(0.0, params.s_end, samples)])


def puma_reference_path(params, samples: int = 2) -> NDArray[np.float64]:
    """Positions of the reference path of eq. (70) [m], shape (samples, 3) (a straight line)."""
    from tpsm_envs.scenarios.puma_bar import PumaPath

    path = PumaPath(params.s_end)
    return np.array([path(s)[:3] for s in np.linspace(0.0, params.s_end, samples)])


def _active_text(active: Sequence[str]) -> str:
    return "active: " + (", ".join(active) if active else "none")


def _set_text(text, t: float | None, active: Sequence[str], status: str | None) -> None:
    """The corner text: time, active rows and, in red, a status such as a safe stop."""
    head = "" if t is None else f"t = {t:.2f} s\n"
    text.set_text(head + _active_text(active) + ("" if not status else f"\n{status}"))
    if status:
        text.set_color(COLORS["active"])
    else:
        import matplotlib

        text.set_color(matplotlib.rcParams["text.color"])


def _index(name: str) -> int:
    """The 1-based index in a row name such as ``x_max[3]`` or ``collision[P2]``."""
    inner = name[name.index("[") + 1 : -1]
    return int(inner.lstrip("P"))


# --------------------------------------------------------------- planar scene
class PlanarScene:
    """The Fig. 6 scene of the planar task on a 2D axes.

    Reference path (thick, green), path followed by the tracking point (thin,
    blue), workspace limits (dashed, red), moving links (thin, cyan), joints
    (black discs), bases (triangles), bar (thick, magenta) and tracking point
    (blue star). Active level-1 rows are highlighted in red: the link ends on
    an active workspace limit are circled and that limit is drawn solid; an
    active bar-angle limit outlines the bar.

    Args:
        ax: A 2D matplotlib axes.
        params: :class:`~tpsm_envs.scenarios.PlanarBarParams`.
        reference: Reference path positions (N, 2) [m]; default eq. (54).
        limits: ``((x_min, x_max), (y_min, y_max))`` of the view [m].
        show_text: Write the time and the active rows in the axes.
    """

    def __init__(self, ax, params, *, reference=None, limits=PLANAR_LIMITS, show_text: bool = True) -> None:
        self.ax = ax
        self.params = params
        ref = planar_reference_path(params) if reference is None else np.asarray(reference)
        (x0, x1), (y0, y1) = limits
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        c = COLORS
        (self.x_limit,) = ax.plot([params.x_max] * 2, [y0, y1], ls="--", color=c["limit"], lw=1.0)
        (self.y_limit,) = ax.plot([x0, x1], [params.y_min] * 2, ls="--", color=c["limit"], lw=1.0)
        # Below the other lines, above the axes' ticks and grid (zorder 1.5): a kept background
        # (SceneRenderer's blit) holds those, so an artist under them would be drawn whole.
        ax.plot(ref[:, 0], ref[:, 1], color=c["reference"], lw=3.0, alpha=0.8, zorder=1.6)
        (self.followed,) = ax.plot([], [], color=c["followed"], lw=1.0, zorder=2)
        self.links = [ax.plot([], [], color=c["link"], lw=2.0, zorder=3)[0] for _ in range(2)]
        (self.joints,) = ax.plot([], [], "o", color=c["joint"], ms=5, zorder=5)
        (self.bases,) = ax.plot([], [], "^", color=c["base"], ms=11, zorder=4)
        (self.bar_outline,) = ax.plot([], [], color=c["active"], lw=9.0, solid_capstyle="round", zorder=5)
        (self.bar,) = ax.plot([], [], color=c["bar"], lw=5.0, solid_capstyle="round", zorder=6)
        (self.star,) = ax.plot([], [], "*", color=c["star"], ms=13, zorder=7)
        (self.hits,) = ax.plot([], [], "o", mfc="none", mec=c["active"], mew=2.0, ms=11, zorder=8)
        self.text = ax.text(0.02, 0.98, "", transform=ax.transAxes, va="top", fontsize=8) if show_text else None

    def update(
        self,
        geometry: dict,
        *,
        followed: NDArray[np.float64] | None = None,
        active: Iterable[str] = (),
        t: float | None = None,
        status: str | None = None,
    ) -> None:
        """Move the scene to a configuration.

        Args:
            geometry: ``scenario.geometry(q)``: ``robot_0``, ``robot_1`` (4, 2)
                (base and link ends), ``bar`` (2, 2) [m].
            followed: Positions of the tracking point so far (N, 2) [m].
            active: Names of the active level-1 rows (e.g. ``"x_max[3]"``).
            t: Time to print [s].
            status: A line printed in red below them (e.g. ``"safe stop: excursion"``).
        """
        active = list(active)
        r0, r1 = np.asarray(geometry["robot_0"]), np.asarray(geometry["robot_1"])
        bar = np.asarray(geometry["bar"])
        for line, pts in zip(self.links, (r0, r1), strict=True):
            line.set_data(pts[:, 0], pts[:, 1])
        joints = np.vstack([r0[:-1], r1[:-1]])
        self.joints.set_data(joints[:, 0], joints[:, 1])
        self.bases.set_data([r0[0, 0], r1[0, 0]], [r0[0, 1], r1[0, 1]])
        self.bar.set_data(bar[:, 0], bar[:, 1])
        mid = bar.mean(axis=0)
        self.star.set_data([mid[0]], [mid[1]])
        if followed is not None and len(followed):
            f = np.asarray(followed)
            self.followed.set_data(f[:, 0], f[:, 1])
        else:
            self.followed.set_data([], [])
        ends = np.vstack([r0[1:], r1[1:]])  # points 1..6 of eqs. (45)-(46)
        hit = sorted({_index(a) - 1 for a in active if a.startswith(("x_max[", "y_min["))})
        self.hits.set_data(ends[hit, 0], ends[hit, 1])
        for line, prefix in ((self.x_limit, "x_max["), (self.y_limit, "y_min[")):
            on = any(a.startswith(prefix) for a in active)
            line.set_linestyle("-" if on else "--")
            line.set_linewidth(2.5 if on else 1.0)
        if "bar_angle" in active:
            self.bar_outline.set_data(bar[:, 0], bar[:, 1])
        else:
            self.bar_outline.set_data([], [])
        if self.text is not None:
            _set_text(self.text, t, [a for a in active if a != "bar_length"], status)


def draw_planar_scene(ax, params, geometry: dict, *, followed=None, active=(), t=None, **kwargs: Any) -> PlanarScene:
    """Draw the Fig. 6 scene on ``ax`` (see :class:`PlanarScene`); returns the scene for updates."""
    scene = PlanarScene(ax, params, **kwargs)
    scene.update(geometry, followed=followed, active=active, t=t)
    return scene


# ----------------------------------------------------------------- PUMA scene
def _sphere_mesh(center, radius: float, n: int = 14):
    u = np.linspace(0.0, 2 * np.pi, n)
    v = np.linspace(0.0, np.pi, n // 2 + 1)
    x = center[0] + radius * np.outer(np.cos(u), np.sin(v))
    y = center[1] + radius * np.outer(np.sin(u), np.sin(v))
    z = center[2] + radius * np.outer(np.ones_like(u), np.cos(v))
    return x, y, z


def _prism_faces(bar: NDArray[np.float64], rotation: NDArray[np.float64], width: float, height: float):
    """The six faces of the bar as a rectangular prism along the tool Z axis of robot A."""
    u, v = rotation[:, 0] * (width / 2), rotation[:, 1] * (height / 2)
    corners = [bar[0] + a * u + b * v for a, b in ((1, 1), (-1, 1), (-1, -1), (1, -1))]
    d = bar[1] - bar[0]
    near = np.array(corners)
    far = near + d
    faces = [near, far[::-1]]
    for i in range(4):
        j = (i + 1) % 4
        faces.append(np.array([near[i], near[j], far[j], far[i]]))
    return faces


class PumaScene:
    """The Fig. 10 scene of the PUMA task on a 3D axes.

    Both robots as polylines through their joint origins (bases as triangles), the bar as a grey
    rectangular prism, the sphere obstacle, its characteristic points, the
    reference path (thick, green) and the path followed by the bar midpoint
    (thin, blue). Active collision rows mark their characteristic point in red;
    an active bar-tilt limit colours the bar red.

    Args:
        ax: A 3D axes (``projection="3d"``).
        params: :class:`~tpsm_envs.scenarios.PumaBarParams`.
        reference: Reference path positions (N, 3) [m]; default eq. (70).
        limits: ``((x0, x1), (y0, y1), (z0, z1))`` of the view [m].
        view: ``(elevation, azimuth)`` of the camera [deg].
        show_text: Write the time and the active rows in the axes.

    Attributes:
        sphere: The surface of the sphere as last drawn (None before the first
            :meth:`update`).
        sphere_mesh: Its ``(x, y, z)`` grids [m], each of shape (14, 8), on the sphere
            of the last geometry's ``obstacle_center`` and ``obstacle_radius``.
    """

    def __init__(
        self, ax, params, *, reference=None, limits=PUMA_LIMITS, view=(28.0, -60.0), show_text: bool = True
    ) -> None:
        from mpl_toolkits.mplot3d.art3d import Poly3DCollection

        self.ax = ax
        self.params = params
        ref = puma_reference_path(params) if reference is None else np.asarray(reference)
        (x0, x1), (y0, y1), (z0, z1) = limits
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
        ax.set_zlim(z0, z1)
        ax.set_box_aspect((x1 - x0, y1 - y0, z1 - z0))
        ax.view_init(elev=view[0], azim=view[1])
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_zlabel("z [m]")
        c = COLORS
        ax.plot(ref[:, 0], ref[:, 1], ref[:, 2], color=c["reference"], lw=3.0, alpha=0.8)
        (self.followed,) = ax.plot([], [], [], color=c["followed"], lw=1.2)
        self.robots = [ax.plot([], [], [], "-o", color=col, lw=2.5, ms=3)[0] for col in (c["robot_a"], c["robot_b"])]
        (self.bases,) = ax.plot([], [], [], "^", color=c["base"], ms=9)
        (self.points,) = ax.plot([], [], [], "o", color=c["point"], ms=2.5)
        # Above the bar and the sphere: mplot3d orders only collections by depth, from zorder
        # 1.5 on, so at a line's default zorder 2 the bar drawn around the points hid them.
        (self.hits,) = ax.plot([], [], [], "o", color=c["active"], ms=6, zorder=10)
        self.bar = Poly3DCollection([], facecolor=c["bar3d"], edgecolor="0.2", linewidths=0.5, alpha=0.9)
        ax.add_collection3d(self.bar)
        self.sphere = None
        self.sphere_mesh: tuple[NDArray[np.float64], ...] | None = None
        self._sphere_at: tuple | None = None
        self.text = ax.text2D(0.02, 0.98, "", transform=ax.transAxes, va="top", fontsize=8) if show_text else None

    def _draw_sphere(self, center, radius: float) -> None:
        key = (*np.round(center, 9), round(radius, 9))
        if key == self._sphere_at:
            return
        if self.sphere is not None:
            self.sphere.remove()
        x, y, z = self.sphere_mesh = _sphere_mesh(center, radius)
        self.sphere = self.ax.plot_surface(x, y, z, color=COLORS["obstacle"], alpha=0.35, linewidth=0, shade=True)
        self._sphere_at = key

    def update(
        self,
        geometry: dict,
        *,
        followed: NDArray[np.float64] | None = None,
        active: Iterable[str] = (),
        t: float | None = None,
        status: str | None = None,
    ) -> None:
        """Move the scene to a configuration.

        Args:
            geometry: ``scenario.geometry(q, t)``: ``robot_0``, ``robot_1``
                (joint origins, (8, 3)), ``bar`` (2, 3), ``bar_rotation`` (3, 3),
                ``points`` (N_cp, 3), ``obstacle_center`` (3,) [m],
                ``obstacle_radius`` [m].
            followed: Positions of the bar midpoint so far (N, 3) [m].
            active: Names of the active level-1 rows (e.g. ``"collision[P3]"``).
            t: Time to print [s].
            status: A line printed in red below them (e.g. ``"safe stop: excursion"``).
        """
        active = list(active)
        p = self.params
        base_points = []
        for line, key in zip(self.robots, ("robot_0", "robot_1"), strict=True):
            pts = np.asarray(geometry[key])
            line.set_data_3d(pts[:, 0], pts[:, 1], pts[:, 2])
            base_points.append(pts[0])
        bases = np.array(base_points)
        self.bases.set_data_3d(bases[:, 0], bases[:, 1], bases[:, 2])
        bar = np.asarray(geometry["bar"])
        self.bar.set_verts(_prism_faces(bar, np.asarray(geometry["bar_rotation"]), p.bar_width, p.bar_height))
        self.bar.set_facecolor(COLORS["active"] if "bar_tilt" in active else COLORS["bar3d"])
        pts = np.asarray(geometry["points"])
        self.points.set_data_3d(pts[:, 0], pts[:, 1], pts[:, 2])
        hit = sorted({_index(a) - 1 for a in active if a.startswith("collision[")})
        self.hits.set_data_3d(pts[hit, 0], pts[hit, 1], pts[hit, 2])
        self._draw_sphere(np.asarray(geometry["obstacle_center"]), float(geometry["obstacle_radius"]))
        if followed is not None and len(followed):
            f = np.asarray(followed)
            self.followed.set_data_3d(f[:, 0], f[:, 1], f[:, 2])
        else:
            self.followed.set_data_3d([], [], [])
        if self.text is not None:
            _set_text(self.text, t, [a for a in active if not a.startswith("rigid.")], status)


def draw_puma_scene(ax3d, params, geometry: dict, *, followed=None, active=(), t=None, **kwargs: Any) -> PumaScene:
    """Draw the Fig. 10 scene on a 3D axes (see :class:`PumaScene`); returns the scene for updates."""
    scene = PumaScene(ax3d, params, **kwargs)
    scene.update(geometry, followed=followed, active=active, t=t)
    return scene


# ------------------------------------------------------------------ renderer
_SCENES = {"planar": (PlanarScene, None), "puma": (PumaScene, "3d")}


class _Blitter:
    """Draws an axes' decorations once and only its artists per frame (off-screen Agg canvas).

    The decorations (background patch, 3D panes, grid, ticks, tick labels, axis labels) cost
    most of a frame: in the PUMA scene, 90 % of a full draw is mplot3d's three axes. They do
    not change between frames, so they are drawn once with every artist of the axes hidden,
    kept as a pixel buffer, and each frame restores that buffer and draws the artists over it,
    in the order the axes' own draw would: on a 3D axes by that draw itself with the
    decorations switched off (mplot3d draws them before every artist, and still orders the
    collections by depth); on a 2D axes by zorder, the spines among the artists as
    :meth:`Axes.draw` has them, which holds while every artist lies above the ticks and grid
    (:meth:`can_blit`). The frame is then the full draw's, pixel for pixel
    (``tests/test_render.py`` compares them). The buffer is drawn again when the view, the
    limits, the figure size or its axes change.
    """

    def __init__(self, fig, ax) -> None:
        self.fig = fig
        self.ax = ax
        self.is3d = hasattr(ax, "zaxis")
        self._background = None
        self._key: tuple | None = None

    def _view_key(self) -> tuple:
        ax, fig = self.ax, self.fig
        key: tuple = (
            tuple(fig.get_size_inches()),
            fig.dpi,
            len(fig.axes),
            tuple(ax.get_position().bounds),
            ax.get_xlim(),
            ax.get_ylim(),
        )
        if self.is3d:
            key += (ax.get_zlim(), ax.elev, ax.azim, getattr(ax, "roll", 0.0))
        return key

    def _artists(self) -> list:
        """The axes' artists in drawing order: what a frame draws over the background."""
        ax = self.ax
        skip = {id(ax.patch), id(ax.xaxis), id(ax.yaxis), id(getattr(ax, "zaxis", None))}
        if self.is3d:  # mplot3d hides the 2D frame; its own draw orders the rest
            skip.update(id(spine) for spine in ax.spines.values())
        return [a for a in ax.get_children() if id(a) not in skip]

    def can_blit(self) -> bool:
        """Whether a frame can be drawn over the kept background (else a full draw)."""
        from matplotlib.image import AxesImage

        ax = self.ax
        if self.is3d:
            below = False
        else:  # Axes.draw draws an artist with a zorder at or under the axis' before it
            axis = max(ax.xaxis.get_zorder(), ax.yaxis.get_zorder())
            below = any(a.get_zorder() <= axis for a in self._artists() if a.get_visible())
        return (
            len(self.fig.axes) == 1
            and not below
            and ax.get_rasterization_zorder() is None
            and not any(isinstance(a, AxesImage) or a.get_rasterized() for a in ax.get_children())
        )

    def _draw_background(self) -> None:
        artists = self._artists()
        shown = [a.get_visible() for a in artists]
        for a in artists:
            a.set_visible(False)
        try:
            self.fig.canvas.draw()
        finally:
            for a, v in zip(artists, shown, strict=True):
                a.set_visible(v)
        self._background = self.fig.canvas.copy_from_bbox(self.fig.bbox)
        self._key = self._view_key()

    def draw(self) -> None:
        """Draw the current frame into the canvas' buffer."""
        if self._background is None or self._key != self._view_key():
            self._draw_background()
        canvas = self.fig.canvas
        canvas.restore_region(self._background)
        renderer = canvas.get_renderer()
        ax = self.ax
        if self.is3d:
            axis_on, patch_on = ax._axis3don, ax.patch.get_visible()
            ax.set_axis_off()
            ax.patch.set_visible(False)
            try:
                ax.draw(renderer)
            finally:
                ax.patch.set_visible(patch_on)
                if axis_on:
                    ax.set_axis_on()
        else:
            artists = sorted((a for a in self._artists() if not a.get_animated()), key=lambda a: a.zorder)
            for a in artists:
                a.draw(renderer)


class SceneRenderer:
    """One figure reused frame after frame; returns RGB frames or draws into a window.

    Off-screen, a frame draws only the scene's artists over a kept image of the axes'
    decorations (see ``blit``); it is the same image a full draw gives, several times faster
    (``benchmarks/bench_render.py``).

    Args:
        kind: ``"planar"`` or ``"puma"``.
        params: The scenario parameters.
        width, height: Frame size [pixel].
        human: Draw into a window (pyplot, an interactive backend) instead of
            off-screen; :meth:`frame` then returns None.
        fps: Frame rate of the window [1/s] (human mode).
        blit: Off-screen, draw the axes' ticks, labels, panes and grid once and keep them
            (redrawn when the view, limits or figure change); False draws the whole figure
            every frame. A figure with more axes, images or rasterized artists is drawn
            whole.
    """

    def __init__(
        self,
        kind: str,
        params,
        width: int = 640,
        height: int = 480,
        human: bool = False,
        fps=50,
        blit: bool = True,
    ) -> None:
        if kind not in _SCENES:
            raise ValueError(f"kind: must be one of {sorted(_SCENES)}, got {kind!r}")
        if not isinstance(blit, (bool, np.bool_)):
            raise TypeError(f"blit: must be a bool, got {blit!r}")
        scene_cls, projection = _SCENES[kind]
        self.human = human
        self.fps = float(fps)
        # Text and lines scale with the frame, so a small frame is the default one at a lower
        # resolution (at dpi 100, 320 x 240 clipped the axis labels; a review).
        dpi = 100.0 * max(0.25, min(width / 640, height / 480))
        self.fig, ax = new_figure(width, height, dpi=dpi, projection=projection, human=human)
        if projection is None:
            self.fig.subplots_adjust(left=0.1, right=0.98, bottom=0.1, top=0.98)
        else:
            self.fig.subplots_adjust(left=0.0, right=1.0, bottom=0.0, top=1.0)
        self.scene = scene_cls(ax, params)
        self._shown = False
        self._blitter = _Blitter(self.fig, ax) if bool(blit) and not human else None

    def frame(self, geometry: dict, *, followed=None, active=(), t=None, status=None) -> NDArray[np.uint8] | None:
        """Draw one frame: uint8 (height, width, 3), or None in human mode (``status``: see the scenes' ``update``).

        Raises:
            RuntimeError: The renderer was closed.
        """
        if self.fig is None:
            raise RuntimeError("SceneRenderer.frame: the renderer was closed; make a new one")
        self.scene.update(geometry, followed=followed, active=active, t=t, status=status)
        if not self.human:
            if self._blitter is None or not self._blitter.can_blit():
                return figure_to_rgb(self.fig)
            self._blitter.draw()
            rgba = np.asarray(self.fig.canvas.buffer_rgba())
            return np.ascontiguousarray(rgba[..., :3])
        self.fig.canvas.draw()
        if _interactive_backend():
            import matplotlib.pyplot as plt

            if not self._shown:
                plt.show(block=False)
                self._shown = True
            plt.pause(1.0 / self.fps)
        return None

    def close(self) -> None:
        """Release the figure."""
        if self.human:
            import matplotlib.pyplot as plt

            plt.close(self.fig)
        self.fig = None
        self._blitter = None


def render_rgb(
    kind: str, params, geometry: dict, *, followed=None, active=(), t=None, width: int = 640, height: int = 480
) -> NDArray[np.uint8]:
    """One frame from scratch, uint8 (height, width, 3); for many frames use :class:`SceneRenderer`."""
    renderer = SceneRenderer(kind, params, width, height)
    try:
        frame = renderer.frame(geometry, followed=followed, active=active, t=t)
        assert frame is not None  # not in human mode
        return frame
    finally:
        renderer.close()


# ------------------------------------------------------------ frame sequence
def draw_frame_sequence(
    trajectory,
    scenario,
    path: str | Path,
    times: Sequence[float],
    columns: int = 4,
    window: float = 0.05,
    titles: Sequence[str] | None = None,
) -> Path:
    """The paper's frame sequence (Fig. 6a-b, Fig. 10a-b) as one PNG.

    Args:
        trajectory: A :class:`~tpsm_envs.sim.Trajectory` of the scenario.
        scenario: The :class:`~tpsm_envs.scenarios.Scenario` it ran.
        path: Output PNG.
        times: Frame instants [s] (each drawn at the first recorded tick at or after it,
            or the last tick).
        columns: Frames per row.
        window: A constraint counts as active at a frame when it is in the
            active set at some tick within +-window [s]: in a sliding regime
            a row chatters in and out of the active set every few ticks.
        titles: One title per frame (default: ``"frame k"``).

    Returns:
        The path written.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    kind = scenario.name
    scene_cls, projection = _SCENES[kind]
    tr = trajectory
    if titles is not None and len(titles) != len(times):
        raise ValueError(f"titles: need one per frame ({len(times)}), got {len(titles)}")
    rows = int(np.ceil(len(times) / columns))
    fig = Figure(figsize=(3.4 * columns, 3.2 * rows), dpi=110)
    FigureCanvasAgg(fig)
    idx = np.clip(np.searchsorted(tr.t, np.asarray(times, dtype=float)), 0, len(tr) - 1)
    names = np.asarray(tr.row_names)
    followed = _followed_from_trajectory(tr, scenario)
    half = max(1, round(window / tr.sample_time))
    for f, i in enumerate(idx):
        ax = fig.add_subplot(rows, columns, f + 1, projection=projection)
        if kind == "planar":
            geom = scenario.geometry(tr.q[i])
        else:
            geom = scenario.geometry(tr.q[i], float(tr.t[i]))
        near = np.any(tr.active[max(0, i - half) : i + half + 1], axis=0)
        active = list(names[near & ~tr.equality])
        scene = scene_cls(ax, scenario.params)
        scene.update(geom, followed=followed[: i + 1], active=active, t=float(tr.t[i]))
        ax.set_title(f"frame {f + 1}" if titles is None else titles[f], fontsize=9)
    figure = {"planar": "Fig. 6a-b", "puma": "Fig. 10a-b"}.get(kind, "Frames")
    fig.suptitle(
        f"{figure}: {len(idx)} frames at t = {tr.t[idx[0]]:.2f}, ..., {tr.t[idx[-1]]:.2f} s; "
        f"'active': in the active set within +-{window:g} s of the frame (sliding rows chatter)",
        fontsize=10,
    )
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path)
    return path


def _followed_from_trajectory(tr, scenario) -> NDArray[np.float64]:
    """Tracking-point positions per tick, from ``v = v_ref(s) - e`` (eq. 29)."""
    path = scenario.supervisor.tracking.path
    dim = 2 if scenario.name == "planar" else 3
    ref = np.array([path(s)[:dim] for s in tr.s])
    return ref - tr.e[:, :dim]
