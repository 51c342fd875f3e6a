"""Closed-loop rollouts of a scenario: :func:`simulate` and the :class:`Trajectory` it returns.

The plant is the double integrator of eqs. (5), (21), integrated exactly under
the zero-order hold of the supervisor's command (:func:`tpsm_envs.engine.integrate`).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from tpsm_envs._checks import nonnegative, positive
from tpsm_envs.engine import Engine, Recorder, integrate
from tpsm_envs.errors import ConfigurationError
from tpsm_envs.scenarios import make
from tpsm_envs.scenarios.base import Scenario
from tpsm_envs.supervisor import Command

__all__ = ["Trajectory", "integrate", "simulate"]


@dataclass
class Trajectory:
    """Time series of a closed-loop run, one row per supervisor tick.

    Row k holds the state at the start of tick k (``t[k]``, ``q[k]``,
    ``qdot[k]``), what the tick computed from it (``phi[k]``, ``e[k]``,
    ``active[k]``, ``qddot[k]``) and the path state after its update (``s[k]``,
    ``f_ar[k]``).

    Attributes:
        scenario: Scenario name.
        t: Shape (T,), [s].
        q, qdot, qddot: Shape (T, n), [rad], [rad/s], [rad/s^2].
        s, sdot, f_ar, u_ar: Shape (T,).
        e, edot: Tracking error and rate, shape (T, k).
        phi, sigma: Level-1 rows, shape (T, m1).
        active: Level-1 active set, shape (T, m1).
        aborted: Safe-stop flag after each tick, shape (T,).
        amplitude: The tick's largest level-1 switching amplitude, in multiples
            of ``u_1+`` (:attr:`~tpsm_envs.supervisor.TickInfo.amplitude`; > 1
            where ``max_amplitude`` raised it), shape (T,).
        reason: Safe-stop reason ('' when none).
        row_names: Level-1 row labels, length m1.
        groups: Group name to row slice.
        equality: Equality mask of the level-1 rows, shape (m1,).
        band: Chattering band ``Ts u_1+`` (eq. 41).
        s_end: End of the path parameter.
        sample_time: Ts [s].
        joints: Slice of each robot's joints in q.
        backend: Engine that produced it ("reference" or "fast").
        wall_time_s: Wall-clock time of the run [s].
        meta: Free-form extra information about the run (empty by default).
        e0: The tracking error at the start, ``v_ref(0) - v(q0)``, before the
            first tick moves s, shape (k,) (``e[0]`` is after it); None when
            not known.
        stop_rows: Names of the level-1 rows behind the safe stop
            (:attr:`~tpsm_envs.engine.Engine.stop_rows`; empty when none).
    """

    scenario: str
    t: NDArray[np.float64]
    q: NDArray[np.float64]
    qdot: NDArray[np.float64]
    qddot: NDArray[np.float64]
    s: NDArray[np.float64]
    sdot: NDArray[np.float64]
    f_ar: NDArray[np.float64]
    u_ar: NDArray[np.float64]
    e: NDArray[np.float64]
    edot: NDArray[np.float64]
    phi: NDArray[np.float64]
    sigma: NDArray[np.float64]
    active: NDArray[np.bool_]
    aborted: NDArray[np.bool_]
    amplitude: NDArray[np.float64]
    reason: str
    row_names: list[str]
    groups: dict[str, slice]
    equality: NDArray[np.bool_]
    band: float
    s_end: float
    sample_time: float
    joints: tuple[slice, ...]
    backend: str = "reference"
    wall_time_s: float = 0.0
    meta: dict = field(default_factory=dict)
    e0: NDArray[np.float64] | None = None
    stop_rows: list[str] = field(default_factory=list)

    def __len__(self) -> int:
        return int(self.t.size)

    @property
    def ticks(self) -> int:
        """Number of supervisor ticks run."""
        return len(self)

    @property
    def t_end(self) -> float | None:
        """Time at which s reached its end (None if it never did) [s]."""
        done = np.flatnonzero(self.s >= self.s_end)
        return float(self.t[done[0]] + self.sample_time) if done.size else None

    @property
    def us_per_tick(self) -> float:
        """Wall-clock microseconds per tick, supervisor plus plant."""
        return 1e6 * self.wall_time_s / max(len(self), 1)

    def group_active(self, name: str) -> NDArray[np.bool_]:
        """Whether any row of a group is in the active set, shape (T,).

        Raises:
            KeyError: ``name`` is not one of :attr:`groups`.
        """
        if name not in self.groups:
            raise KeyError(f"unknown constraint group {name!r}; known: {sorted(self.groups)}")
        return np.any(self.active[:, self.groups[name]], axis=1)

    def active_intervals(self, name: str, min_gap: float = 0.05) -> list[list[float]]:
        """Intervals [t_start, t_end] [s] in which the group has an active row.

        Gaps shorter than ``min_gap`` (the chattering of the sliding regime)
        are bridged, so an interval is one contact, not one sample.

        Raises:
            KeyError: ``name`` is not one of :attr:`groups`.
            ConfigurationError: ``min_gap`` is not a finite number >= 0.
        """
        return self.intervals(self.group_active(name), min_gap)

    def row_intervals(self, row: str, min_gap: float = 0.05) -> list[list[float]]:
        """Intervals [t_start, t_end] [s] in which one level-1 row is active (as
        :meth:`active_intervals`, for the row named ``row`` of :attr:`row_names`).

        Raises:
            KeyError: ``row`` is not one of :attr:`row_names`.
            ConfigurationError: ``min_gap`` is not a finite number >= 0.
        """
        if row not in self.row_names:
            raise KeyError(f"unknown level-1 row {row!r}; known: {self.row_names}")
        return self.intervals(self.active[:, self.row_names.index(row)], min_gap)

    def intervals(self, mask: ArrayLike, min_gap: float = 0.05) -> list[list[float]]:
        """Intervals [t_start, t_end] [s] in which a per-tick condition holds, gaps
        shorter than ``min_gap`` bridged (as :meth:`active_intervals`).

        Args:
            mask: One bool per tick, shape (T,).
            min_gap: Longest gap bridged [s].

        Raises:
            ConfigurationError: ``mask`` is not of shape (T,), or ``min_gap`` is not a
                finite number >= 0.
        """
        min_gap = nonnegative("min_gap", min_gap)
        act = np.asarray(mask, dtype=bool)
        if act.shape != (len(self),):
            raise ConfigurationError("mask", f"must have one entry per tick, shape ({len(self)},), got {act.shape}")
        idx = np.flatnonzero(act)
        if idx.size == 0:
            return []
        gap = max(1, round(min_gap / self.sample_time))
        breaks = np.flatnonzero(np.diff(idx) > gap)
        starts = np.concatenate([[idx[0]], idx[breaks + 1]])
        ends = np.concatenate([idx[breaks], [idx[-1]]])
        return [[float(self.t[a]), float(self.t[b])] for a, b in zip(starts, ends, strict=False)]


def _physical_memory() -> float:
    """Bytes of RAM of this machine (inf where the OS does not say)."""
    try:
        return float(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (AttributeError, ValueError, OSError):
        return float("inf")


def simulate(
    scenario: Scenario | str,
    duration: float | None = None,
    *,
    command: Command | None = None,
    engine: Engine | str = "auto",
    progress: bool = False,
) -> Trajectory:
    """Run the scenario's supervisor in closed loop with the plant of eq. (5).

    Args:
        scenario: A built scenario (:func:`tpsm_envs.scenarios.make`), or the name
            of one (``"planar"``, ``"puma"``), built with the paper's parameters.
        duration: Simulated time limit [s]; default twice the time the path
            takes at full speed (``s_end / sdot_max``).
        command: A fixed :class:`~tpsm_envs.supervisor.Command` (default: full
            speed, no offset).
        engine: ``"auto"`` (the compiled engine when available), ``"fast"``,
            ``"reference"``, or an :class:`~tpsm_envs.engine.Engine` built on
            this scenario (it is reset first).
        progress: Show a progress bar.

    Returns:
        The :class:`Trajectory`. The run ends on the tick at which s reaches its
        end, or, after a safe stop, once the brake has brought the joints to rest.

    Raises:
        ConfigurationError: ``scenario`` is neither a scenario nor a known name;
            ``duration`` is not a finite number > 0, or its time series would not
            fit in memory; ``engine`` was built on another scenario; ``command``
            is not a Command.
    """
    import time

    from tpsm_envs.backends import BACKENDS, make_engine

    if isinstance(scenario, str):
        scenario = make(scenario)
    elif not isinstance(scenario, Scenario):
        raise ConfigurationError(
            "scenario", f"must be a Scenario (tpsm_envs.scenarios.make) or its name, got {type(scenario).__name__}"
        )
    ts = scenario.sample_time
    if duration is None:
        duration = 2.0 * scenario.s_end / scenario.supervisor.config.sdot_max
    duration = positive("duration", duration)
    n_max = max(1, int(np.ceil(duration / ts - 1e-9)))  # a duration below one tick runs one
    if isinstance(engine, str):
        if engine not in BACKENDS:
            raise ConfigurationError("engine", f"must be one of {BACKENDS} or an Engine, got {engine!r}")
        try:
            eng = make_engine(scenario, engine)
        except ConfigurationError as exc:
            if exc.parameter != "backend":  # make_engine's name for this function's `engine`
                raise
            raise ConfigurationError("engine", exc.message) from exc
    elif isinstance(engine, Engine):
        if engine.scenario is not scenario:
            raise ConfigurationError(
                "engine",
                f"was built on another scenario ({engine.scenario.name!r}); build it on this one, "
                "or pass 'auto', 'fast' or 'reference'",
            )
        eng = engine
    else:
        raise ConfigurationError(
            "engine", f"must be 'auto', 'fast', 'reference' or an Engine, got {type(engine).__name__}"
        )
    eng.run(0)  # the compiled kernel's first-use load (or compilation) is not part of the run's wall time
    eng.reset()
    try:
        rec = Recorder(n_max, eng.n, eng.k, eng.m)  # reserved, not yet touched
        if rec.nbytes > 0.5 * _physical_memory():
            raise MemoryError  # it would be filled into swap or the out-of-memory killer
    except (MemoryError, ValueError):  # ValueError: beyond NumPy's largest array
        raise ConfigurationError(
            "duration",
            f"{duration:g} s is {n_max:,} ticks of Ts = {ts:g} s: their time series do not fit in memory "
            "(a shorter duration or a longer Ts)",
        ) from None
    cmd = Command() if command is None else command  # the engine refuses anything but a Command
    chunk = n_max if not progress else max(1, n_max // 200)
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=n_max, desc=f"simulate {scenario.name} ({eng.backend})", unit="tick", mininterval=0.5)
    start = time.perf_counter()
    left = n_max
    while left > 0:
        summary = eng.run(min(chunk, left), cmd, recorder=rec, until_stopped=True)
        left -= summary.ticks
        if bar is not None:
            bar.update(summary.ticks)
        if summary.finished or summary.stopped or summary.ticks == 0:
            break
    wall = time.perf_counter() - start
    if bar is not None:
        if bar.n < n_max:  # the path ended (or the brake came to rest) before the time limit
            bar.total = bar.n
            bar.set_postfix_str(eng.reason or "path finished", refresh=False)
        bar.close()  # draws the final state once (a refresh before it wrote that line twice)
    sup = scenario.supervisor
    tracking = sup.tracking
    v0, _ = tracking.coordination(sup.context(scenario.q0, scenario.qdot0, 0.0))
    e0 = tracking.error(np.asarray(tracking.path(0.0), dtype=float), np.asarray(v0, dtype=float))
    series: dict[str, Any] = rec.arrays()  # the time series, one field each
    return Trajectory(
        scenario=scenario.name,
        e0=e0,
        reason=eng.reason,
        stop_rows=eng.stop_row_names(),
        row_names=list(sup.level1.row_names),
        groups=dict(sup.level1.groups),
        equality=sup.level1.equality.copy(),
        band=sup.band,
        s_end=scenario.s_end,
        sample_time=ts,
        joints=scenario.joints,
        backend=eng.backend,
        wall_time_s=wall,
        **series,
    )
