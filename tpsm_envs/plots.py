"""The paper's time-series figures (Figs. 4, 5, 8, 9) from a :class:`~tpsm_envs.sim.Trajectory`.

Headless: each figure is drawn on its own Agg canvas, without pyplot, so the
process's matplotlib backend is left as it is. Each function writes one PNG and
returns its path.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from tpsm_envs.sim import Trajectory

__all__ = ["figure_compare", "figure_errors", "figure_planar_supervisor", "figure_puma_supervisor", "frame_times"]

_ERR_STYLE = (("solid", "tab:blue"), ("dashed", "tab:pink"), ("dotted", "tab:red"))


def _subplots(nrows: int, ncols: int, *, figsize: tuple[float, float], **kwargs: Any):
    """``(figure, axes)`` on an off-screen Agg canvas: no pyplot, so no figure registry to
    leak into and no process-wide backend switch (a human-mode environment in the same
    process keeps its window; ``matplotlib.use("Agg")`` here had turned it off)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize)
    FigureCanvasAgg(fig)
    return fig, fig.subplots(nrows, ncols, **kwargs)


def _save(fig, path: Path) -> Path:
    """Lay out and write the figure (120 dpi PNG)."""
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    return path


def frame_times(tr: Trajectory, count: int = 12) -> np.ndarray:
    """``count`` frame instants spread evenly over the run [s].

    The default marks of the supervisor figures; ``tpsm reproduce`` passes the
    paper's instants instead (:func:`tpsm_envs.reproduce.paper_frame_times`).
    """
    end = tr.t[-1] + tr.sample_time
    return np.linspace(0.0, end, count)


def _frame_lines(ax, times) -> None:
    for t in times:
        ax.axvline(t, color="0.6", lw=0.6, ls="--", zorder=0)


def figure_errors(tr: Trajectory, path: Path, title: str) -> Path:
    """Tracking error e = v_ref - v (Fig. 4 for 3R; Fig. 8 for PUMA, two panels)."""
    k = tr.e.shape[1]
    labels: tuple[str, ...]
    if k == 3:
        labels = (r"$e_x$ [m]", r"$e_y$ [m]", r"$e_\theta$ [rad]")
        fig, axes = _subplots(1, 1, figsize=(8, 3.2))
        groups = [(axes, range(3))]
    else:
        labels = (r"$e_x$", r"$e_y$", r"$e_z$", r"$e_\alpha$", r"$e_\beta$", r"$e_\gamma$")
        fig, axes = _subplots(2, 1, figsize=(8, 5.2), sharex=True)
        groups = [(axes[0], range(3)), (axes[1], range(3, 6))]
        axes[0].set_ylabel("position [m]")
        axes[1].set_ylabel("angle [rad]")
    for ax, idx in groups:
        for j, (ls, color) in zip(idx, _ERR_STYLE, strict=False):
            ax.plot(tr.t, tr.e[:, j], ls=ls, color=color, lw=1.2, label=labels[j])
        ax.legend(loc="best", fontsize=8, ncol=3)
        ax.grid(alpha=0.3)
    (axes if k == 3 else axes[-1]).set_xlabel("t [s]")
    fig.suptitle(title, fontsize=10)
    return _save(fig, path)


def _active_panel(ax, tr: Trajectory, rows: list[str], frames) -> None:
    """Horizontal lines where each level-1 inequality row is active (bottom plot of Figs. 5, 9).

    One line per row that is active at some time (rows never active are left out), so
    that rows of one group active together show as separate lines. Chattering gaps
    shorter than 0.05 s are bridged (:meth:`Trajectory.row_intervals`); circles mark
    the rows active at the frame instants.
    """
    colors = plt_colors()
    window = max(1, round(0.05 / tr.sample_time))
    for i, name in enumerate(rows):
        color = colors[i % len(colors)]
        for a, b in tr.row_intervals(name):
            ax.hlines(i + 1, a, max(b, a + tr.sample_time), lw=5, color=color)
        act = tr.active[:, tr.row_names.index(name)]
        for t in frames:
            j = min(np.searchsorted(tr.t, t), len(tr) - 1)
            if act[max(0, j - window) : j + window + 1].any():  # +-window, both ends included
                ax.plot(tr.t[j], i + 1, "o", mfc="none", mec="k", ms=7)
    ax.text(
        0.995,
        1.01,
        "o: active within +-0.05 s of a frame (dashed lines)",
        transform=ax.transAxes,
        ha="right",
        va="bottom",
        fontsize=7,
    )
    ax.set_yticks(range(1, len(rows) + 1), rows, fontsize=7)
    ax.set_ylim(0.4, len(rows) + 0.6)
    _frame_lines(ax, frames)
    ax.set_xlabel("t [s]")


def _legend_outside(ax) -> None:
    """The panel's legend right of its axes, where it cannot hide a curve."""
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)


def plt_colors() -> list[str]:
    """The default matplotlib colour cycle."""
    return [f"C{i}" for i in range(10)]


def _inequality_and_active_panels(ax_phi, ax_active, tr: Trajectory, frames, label: str) -> None:
    """Max inequality phi (4th plot of Figs. 5, 9) and the active inequality rows (5th)."""
    ineq = ~tr.equality
    ax_phi.plot(tr.t, tr.phi[:, ineq].max(axis=1), color="tab:red", lw=1)
    ax_phi.axhline(0.0, color="k", lw=0.6)
    ax_phi.set_ylabel(label)
    ever = tr.active.any(axis=0) & ineq
    _active_panel(ax_active, tr, [name for name, on in zip(tr.row_names, ever, strict=True) if on], frames)


def _finish(fig, ax, frames, path: Path, title: str) -> Path:
    """Grids and frame lines on the time panels, title, save."""
    for a in ax[:-1]:
        a.grid(alpha=0.3)
        _frame_lines(a, frames)
    fig.suptitle(title, fontsize=10)
    return _save(fig, path)


def figure_planar_supervisor(tr: Trajectory, path: Path, title: str, frames=None) -> Path:
    """Fig. 5: f_AR, s, joint speeds of robot 1, max inequality phi, active constraints.

    ``frames``: the frame instants [s] marked on the plots (default: evenly spaced,
    :func:`frame_times`).
    """
    frames = frame_times(tr) if frames is None else np.asarray(frames, dtype=float)
    fig, ax = _subplots(5, 1, figsize=(8, 10), sharex=True, gridspec_kw={"height_ratios": [1, 1, 1.3, 1.3, 1.4]})
    ax[0].plot(tr.t, tr.f_ar, color="tab:blue")
    ax[0].set_ylabel(r"$f_{AR}$")
    ax[0].set_ylim(-0.05, 1.05)
    ax[1].plot(tr.t, tr.s, color="tab:blue")
    idx = np.minimum(np.searchsorted(tr.t, frames), len(tr) - 1)
    ax[1].plot(tr.t[idx], tr.s[idx], "o", mfc="none", mec="k")
    ax[1].set_ylabel("s")
    for j in range(3):
        ax[2].plot(tr.t, tr.qdot[:, j], lw=1, label=rf"$\dot q_{j + 1}$")
    ax[2].set_ylabel("[rad/s]")
    _legend_outside(ax[2])
    _inequality_and_active_panels(ax[3], ax[4], tr, frames, r"max $\phi_{1,i}$ (ineq.)")
    return _finish(fig, ax, frames, path, title)


def figure_puma_supervisor(tr: Trajectory, path: Path, title: str, frames=None) -> Path:
    """Fig. 9: joint speeds of A and B, max |phi_eq| and |sigma_eq|, max inequality phi, active constraints.

    ``frames``: the frame instants [s] marked on the plots (default: evenly spaced,
    :func:`frame_times`).
    """
    frames = frame_times(tr) if frames is None else np.asarray(frames, dtype=float)
    fig, ax = _subplots(5, 1, figsize=(8, 10.5), sharex=True, gridspec_kw={"height_ratios": [1.2, 1.2, 1.2, 1.2, 1.0]})
    for r, (sl, name) in enumerate(zip(tr.joints, ("A", "B"), strict=False)):
        for j in range(sl.start, sl.stop):
            ax[r].plot(tr.t, tr.qdot[:, j], lw=0.9, label=f"joint {j - sl.start + 1}")
        ax[r].set_ylabel(rf"$\dot q_{name}$ [rad/s]")
        _legend_outside(ax[r])
    eq = tr.equality
    ax[2].plot(tr.t, np.abs(tr.phi[:, eq]).max(axis=1), color="c", lw=0.6, label=r"max $|\phi_{1,eq,i}|$")
    ax[2].plot(tr.t, np.abs(tr.sigma[:, eq]).max(axis=1), color="navy", lw=1.0, label=r"max $|\sigma_{1,eq,i}|$")
    ax[2].axhline(tr.band, color="k", lw=0.6, ls="--", label=r"$T_s u_1^+$")
    _legend_outside(ax[2])
    ax[2].set_ylabel("[m], [rad]")
    _inequality_and_active_panels(ax[3], ax[4], tr, frames, r"max $\phi_{1,in,i}$")
    return _finish(fig, ax, frames, path, title)


def figure_compare(trajs: dict[str, Trajectory], path: Path, title: str) -> Path:
    """Variants side by side: path parameter s, f_AR, worst level-1 excursion and tracking error."""
    fig, ax = _subplots(4, 1, figsize=(8, 8), sharex=True)
    for label, tr in trajs.items():
        ax[0].plot(tr.t, tr.s, label=label)
        ax[1].plot(tr.t, tr.f_ar, label=label)
        mag = np.where(tr.equality, np.abs(tr.phi), tr.phi).max(axis=1)
        ax[2].semilogy(tr.t, np.maximum(mag, 1e-6) / tr.band, lw=0.8, label=label)
        ax[3].plot(tr.t, np.linalg.norm(tr.e[:, :3] if tr.e.shape[1] > 3 else tr.e[:, :2], axis=1), label=label)
    ax[0].set_ylabel("s")
    ax[1].set_ylabel(r"$f_{AR}$")
    ax[2].set_ylabel(r"worst $\phi$ / band")
    ax[2].axhline(1.0, color="k", lw=0.6, ls="--")
    ax[3].set_ylabel("|position error| [m]")
    ax[3].set_xlabel("t [s]")
    for a in ax:
        a.grid(alpha=0.3)
    ax[0].legend(fontsize=8)
    fig.suptitle(title, fontsize=10)
    return _save(fig, path)
