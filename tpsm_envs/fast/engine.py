"""The compiled engines: :class:`BatchEngine` (B independent copies) and :class:`FastEngine`.

Both drive the one kernel :func:`tpsm_envs.fast.tick.run_batch`; Numba is
imported, and the kernel compiled or loaded from the on-disk cache, on first
use (``import tpsm_envs`` stays cheap).
"""

from __future__ import annotations

import hashlib
import logging
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from tpsm_envs.engine import Engine, Recorder, StepSummary
from tpsm_envs.errors import ConfigurationError
from tpsm_envs.fast import layout as L
from tpsm_envs.fast.pack import disturbance_arrays, pack_params
from tpsm_envs.scenarios.base import Scenario
from tpsm_envs.scenarios.disturbance import SinusoidalDisturbance
from tpsm_envs.supervisor import AbortReason, Command, SupervisorState

__all__ = ["REASONS", "BatchEngine", "BatchSummary", "FastEngine"]

log = logging.getLogger("tpsm_envs.fast")

#: Reason code -> :class:`~tpsm_envs.supervisor.AbortReason` string.
REASONS = (AbortReason.NONE, *AbortReason.ALL)
assert REASONS[L.REASON_LEVEL1] == AbortReason.LEVEL1_INFEASIBLE
assert REASONS[L.REASON_EXCURSION] == AbortReason.EXCURSION
assert REASONS[L.REASON_NONFINITE] == AbortReason.NONFINITE

#: The message of the first, compiling call.
COMPILE_MESSAGE = "compiling the tpsm fast path (first use only, cached afterwards)..."
#: A first call still running after this long [s] is compiling, not loading the cache.
_NOTICE_AFTER_S = 1.0

_kernel = None
_kernel_lock = threading.Lock()

#: Modules whose compiled code ends up in the kernel.
_KERNEL_MODULES = ("_jit", "layout", "linalg", "kinematics", "scenarios", "tick")


def _drop_stale_cache(dispatcher) -> None:
    """Delete Numba's cached kernels if any kernel source changed since they were cached.

    Numba keys a cached function on its own file only: a change in a module
    it calls (``linalg`` under ``tick.run_batch``) would otherwise keep
    running the old code. A digest of every kernel module is kept beside the
    cache; when it differs, the cached files of those modules are removed
    (before the first call loads them) and the kernels are compiled again.
    """
    cache_dir = Path(dispatcher.stats.cache_path)
    sources = [Path(__file__).with_name(f"{name}.py") for name in _KERNEL_MODULES]
    digest = hashlib.sha256(b"".join(p.read_bytes() for p in sources)).hexdigest()
    stamp = cache_dir / "tpsm_kernels.sha256"
    try:
        if stamp.is_file() and stamp.read_text().strip() == digest:
            return
        for name in _KERNEL_MODULES:
            for f in cache_dir.glob(f"{name}.*.nb[ic]"):
                f.unlink()
        cache_dir.mkdir(parents=True, exist_ok=True)
        stamp.write_text(digest + "\n")
    except OSError as err:  # a read-only cache only costs a compilation
        log.debug("tpsm fast path: cannot refresh the kernel cache in %s: %s", cache_dir, err)


def _run_kernel(*args) -> None:
    """Call :func:`~tpsm_envs.fast.tick.run_batch`; the first call in the process
    first runs it for zero ticks and logs :data:`COMPILE_MESSAGE` if that takes
    long (a compilation, not a cache load)."""
    global _kernel
    if _kernel is not None:
        _kernel(*args)
        return
    with _kernel_lock:
        if _kernel is None:
            start = time.perf_counter()
            timer = threading.Timer(_NOTICE_AFTER_S, log.warning, (COMPILE_MESSAGE,))
            timer.daemon = True
            timer.start()
            try:
                from tpsm_envs.fast.tick import run_batch

                _drop_stale_cache(run_batch)
                # Zero ticks: compiles or loads the kernel and changes no state.
                run_batch(args[0], args[1], 0, *args[3:])
            finally:
                timer.cancel()
            elapsed = time.perf_counter() - start
            if elapsed > _NOTICE_AFTER_S:
                log.warning("tpsm fast path ready after %.1f s", elapsed)
            _kernel = run_batch
    _kernel(*args)


def _empty_record(n: int, k: int, m: int) -> L.Record:
    z = np.zeros
    return L.Record(
        t=z(0),
        q=z((0, n)),
        qdot=z((0, n)),
        qddot=z((0, n)),
        s=z(0),
        sdot=z(0),
        f_ar=z(0),
        u_ar=z(0),
        e=z((0, k)),
        edot=z((0, k)),
        phi=z((0, m)),
        sigma=z((0, m)),
        active=z((0, m), dtype=bool),
        aborted=z(0, dtype=bool),
    )


@dataclass(frozen=True)
class BatchSummary:
    """The :class:`~tpsm_envs.engine.StepSummary` of every copy, as arrays.

    Every field of :class:`~tpsm_envs.engine.StepSummary` with a leading copy
    axis (B,): scalars become shape (B,), ``phi`` (B, m1), ``e`` (B, k), ...;
    ``reason`` is a tuple of B strings and ``reason_code`` their codes
    (index into :data:`REASONS`).
    """

    ticks: NDArray[np.int64]
    t: NDArray[np.float64]
    s: NDArray[np.float64]
    ds: NDArray[np.float64]
    f_ar: NDArray[np.float64]
    f_ar_min: NDArray[np.float64]
    regulated: NDArray[np.bool_]
    phi: NDArray[np.float64]
    sigma: NDArray[np.float64]
    active: NDArray[np.bool_]
    active_last: NDArray[np.bool_]
    intervention: NDArray[np.float64]
    max_excess: NDArray[np.float64]
    max_sigma_ineq: NDArray[np.float64]
    max_abs_sigma_eq: NDArray[np.float64]
    e: NDArray[np.float64]
    edot: NDArray[np.float64]
    e_sq_sum: NDArray[np.float64]
    max_abs_qdot: NDArray[np.float64]
    aborted: NDArray[np.bool_]
    reason: tuple[str, ...]
    reason_code: NDArray[np.int64]
    finished: NDArray[np.bool_]
    stopped: NDArray[np.bool_]

    def __len__(self) -> int:
        return int(self.ticks.size)

    def copy_summary(self, i: int) -> StepSummary:
        """The :class:`~tpsm_envs.engine.StepSummary` of copy i."""
        values = {}
        for name in StepSummary.__dataclass_fields__:
            v = getattr(self, name)[i]
            values[name] = v.copy() if isinstance(v, np.ndarray) else (v if isinstance(v, str) else v.item())
        return StepSummary(**values)


class BatchEngine:
    """B independent copies of supervisor plus plant, advanced together by one compiled call.

    Each copy has its own state, command (path speed and set-point offset)
    and disturbance ``d_c``; the copies may also come from different
    scenarios of one kind and structure (e.g. other obstacles or gains), for
    domain randomisation. This is the engine of a native Gymnasium vector
    environment: ``run`` is one vectorised ``step`` of the supervisor.

    Args:
        scenario: A built scenario (every copy), or one per copy.
        copies: Number of copies B (default: 1, or the number of scenarios).
        disturbances: ``d_c`` per copy (None entries: none); default each
            copy's scenario's own.

    Raises:
        ConfigurationError: The fast path does not support the scenario, or
            the copies differ in structure.
    """

    backend = "fast"

    def __init__(
        self,
        scenario: Scenario | Sequence[Scenario],
        copies: int | None = None,
        disturbances: Sequence[SinusoidalDisturbance | None] | None = None,
    ) -> None:
        scenarios = [scenario] if isinstance(scenario, Scenario) else list(scenario)
        if not scenarios:
            raise ConfigurationError("scenario", "needs at least one scenario")
        if copies is None:
            copies = len(scenarios)
        if not isinstance(copies, (int, np.integer)) or copies < 1:
            raise ConfigurationError("copies", f"must be an integer >= 1, got {copies!r}")
        if len(scenarios) == 1:
            scenarios = scenarios * int(copies)
        if len(scenarios) != copies:
            raise ConfigurationError("copies", f"{copies} copies but {len(scenarios)} scenarios")
        self.scenarios = scenarios
        self.params = pack_params(scenarios, disturbances)
        first = scenarios[0]
        self.copies = int(copies)
        self.n = first.n
        self.k = first.supervisor.tracking.size
        self.m = first.supervisor.level1.size
        b, n, k, m = self.copies, self.n, self.k, self.m
        self._state = L.State(
            q=np.zeros((b, n)),
            qdot=np.zeros((b, n)),
            t=np.zeros(b),
            s=np.zeros(b),
            f_ar=np.zeros(b),
            phi_prev=np.zeros((b, m)),
            v_ref_prev=np.zeros((b, k)),
            vdot_ref_prev=np.zeros((b, k)),
            jac_prev=np.zeros((b, k, n)),
            qddot_prev=np.zeros((b, n)),
            lgx_prev=np.zeros((b, m)),
            aborted=np.zeros(b, dtype=bool),
            reason=np.zeros(b, dtype=np.int64),
            ticks=np.zeros(b, dtype=np.int64),
            phi_last=np.zeros((b, m)),
        )
        self._no_record = _empty_record(n, k, m)
        self.reset()

    # ------------------------------------------------------------- state
    def _indices(self, index) -> NDArray[np.int64]:
        idx = np.arange(self.copies) if index is None else np.atleast_1d(np.asarray(index, dtype=np.int64))
        if idx.ndim != 1 or np.any((idx < 0) | (idx >= self.copies)):
            raise ConfigurationError("index", f"copy indices must lie in [0, {self.copies}), got {index!r}")
        return idx

    def reset(self, index: ArrayLike | None = None, q0: ArrayLike | None = None, qdot0: ArrayLike | None = None):
        """Put copies back to a start state (their scenario's, unless given); t = 0, s = 0.

        Args:
            index: Copies to reset (int or sequence); default all.
            q0, qdot0: Start state, shape (n,) for every reset copy or
                (len(index), n), [rad], [rad/s].

        Raises:
            InfeasibleStartError: A start violates level 1 (checked by the
                reference supervisor, which also sets the start memories).
        """
        idx = self._indices(index)
        q0s = None if q0 is None else np.broadcast_to(np.asarray(q0, dtype=float), (idx.size, self.n))
        qd0s = None if qdot0 is None else np.broadcast_to(np.asarray(qdot0, dtype=float), (idx.size, self.n))
        for j, c in enumerate(idx):
            sc = self.scenarios[c]
            q = sc.q0.copy() if q0s is None else q0s[j].copy()
            qdot = sc.qdot0.copy() if qd0s is None else qd0s[j].copy()
            f_ar0 = float(getattr(sc.params, "f_ar0", 1.0))
            self._put(c, q, qdot, sc.supervisor.initial_state(q, qdot, f_ar=f_ar0), None)

    def _put(self, c: int, q, qdot, sup: SupervisorState, phi) -> None:
        st = self._state
        st.q[c] = q
        st.qdot[c] = qdot
        st.t[c] = sup.t
        st.s[c] = sup.s
        st.f_ar[c] = sup.f_ar
        st.phi_prev[c] = sup.phi_prev
        st.v_ref_prev[c] = sup.v_ref_prev
        st.vdot_ref_prev[c] = sup.vdot_ref_prev
        st.jac_prev[c] = sup.jac_prev
        st.qddot_prev[c] = sup.qddot_prev
        st.lgx_prev[c] = sup.lgx_prev
        st.aborted[c] = sup.aborted
        st.reason[c] = REASONS.index(sup.reason)
        st.ticks[c] = sup.ticks
        st.phi_last[c] = sup.phi_prev if phi is None else phi

    def supervisor_state(self, c: int) -> SupervisorState:
        """Copy c's supervisor memory as a :class:`~tpsm_envs.supervisor.SupervisorState`."""
        st = self._state
        return SupervisorState(
            t=float(st.t[c]),
            s=float(st.s[c]),
            f_ar=float(st.f_ar[c]),
            phi_prev=st.phi_prev[c].copy(),
            v_ref_prev=st.v_ref_prev[c].copy(),
            vdot_ref_prev=st.vdot_ref_prev[c].copy(),
            jac_prev=st.jac_prev[c].copy(),
            qddot_prev=st.qddot_prev[c].copy(),
            lgx_prev=st.lgx_prev[c].copy(),
            aborted=bool(st.aborted[c]),
            reason=REASONS[int(st.reason[c])],
            ticks=int(st.ticks[c]),
        )

    def load_state(self, c: int, state: dict) -> None:
        """Set copy c from an engine state dict (``q``, ``qdot``, ``phi``, ``supervisor``),
        as :meth:`ReferenceEngine.get_state <tpsm_envs.engine.ReferenceEngine.get_state>` returns."""
        self._put(int(c), state["q"], state["qdot"], state["supervisor"], state["phi"])

    def get_state(self) -> dict:
        """A deep copy of every copy's state (arrays with a leading copy axis)."""
        return {name: np.array(v, copy=True) for name, v in self._state._asdict().items()}

    def set_state(self, state: dict) -> None:
        """Restore a state returned by :meth:`get_state`."""
        for name, v in self._state._asdict().items():
            v[...] = state[name]

    def set_disturbance(self, index: ArrayLike | None, disturbance: SinusoidalDisturbance | None) -> None:
        """Give copies a new ``d_c`` (e.g. a freshly seeded one at an episode reset)."""
        for c in self._indices(index):
            self.params.dist[c] = disturbance_arrays(disturbance, self.n)
            self.params.has_dist[c] = disturbance is not None

    @property
    def q(self) -> NDArray[np.float64]:
        """Joint positions, shape (B, n), [rad]."""
        return self._state.q.copy()

    @property
    def qdot(self) -> NDArray[np.float64]:
        """Joint speeds, shape (B, n), [rad/s]."""
        return self._state.qdot.copy()

    @property
    def t(self) -> NDArray[np.float64]:
        """Time per copy, shape (B,), [s]."""
        return self._state.t.copy()

    @property
    def s(self) -> NDArray[np.float64]:
        """Path parameter per copy, shape (B,)."""
        return self._state.s.copy()

    @property
    def f_ar(self) -> NDArray[np.float64]:
        """Speed factor of eq. (43) per copy, shape (B,)."""
        return self._state.f_ar.copy()

    @property
    def aborted(self) -> NDArray[np.bool_]:
        """Safe stop latched, per copy, shape (B,)."""
        return self._state.aborted.copy()

    @property
    def reason(self) -> tuple[str, ...]:
        """Why each copy stopped ('' if it did not)."""
        return tuple(REASONS[int(r)] for r in self._state.reason)

    # --------------------------------------------------------------- run
    def run(
        self,
        ticks: int,
        speed: ArrayLike = 1.0,
        offset: ArrayLike | None = None,
        until_stopped: bool = False,
        recorder: Recorder | None = None,
    ) -> BatchSummary:
        """Advance every copy up to ``ticks`` supervisor periods (``Engine.run`` per copy).

        Args:
            ticks: Most ticks per copy.
            speed: Commanded path speed per copy (fraction of ``sdot_max``),
                scalar or shape (B,).
            offset: Level-2 set-point offset, shape (k,) or (B, k); default none.
            until_stopped: After a safe stop latches, keep braking until the
                joints rest (within ``ticks``).
            recorder: Optional per-tick :class:`~tpsm_envs.engine.Recorder`
                of copy 0 (single-copy engines only); needs room for ``ticks``.

        Returns:
            The :class:`BatchSummary`.
        """
        if not isinstance(ticks, (int, np.integer)) or isinstance(ticks, bool) or ticks < 0:
            raise ConfigurationError("ticks", f"must be an integer >= 0, got {ticks!r}")
        b, k, m = self.copies, self.k, self.m
        try:
            # Writable copies: a read-only array would be another kernel signature.
            spd = np.array(np.broadcast_to(np.asarray(speed, dtype=float), (b,)))
            off = np.zeros((b, k)) if offset is None else np.asarray(offset, dtype=float)
            off = np.array(np.broadcast_to(off, (b, k)))
        except ValueError:
            raise ConfigurationError(
                "command", f"speed must be a scalar or ({b},), offset ({k},) or ({b}, {k})"
            ) from None
        if recorder is None:
            rec, start = self._no_record, 0
        else:
            if b != 1:
                raise ConfigurationError("recorder", "records one copy: use it with a single-copy engine")
            if recorder.capacity - recorder.size < ticks:
                raise ConfigurationError(
                    "recorder", f"has room for {recorder.capacity - recorder.size} ticks, run asked for {ticks}"
                )
            rec = L.Record(*(getattr(recorder, name) for name in L.Record._fields))
            start = recorder.size
        out = L.Summary(
            ticks=np.zeros(b, dtype=np.int64),
            t=np.zeros(b),
            s=np.zeros(b),
            ds=np.zeros(b),
            f_ar=np.zeros(b),
            f_ar_min=np.zeros(b),
            regulated=np.zeros(b, dtype=bool),
            phi=np.zeros((b, m)),
            sigma=np.zeros((b, m)),
            active=np.zeros((b, m), dtype=bool),
            active_last=np.zeros((b, m), dtype=bool),
            intervention=np.zeros(b),
            max_excess=np.zeros(b),
            max_sigma_ineq=np.zeros(b),
            max_abs_sigma_eq=np.zeros(b),
            e=np.zeros((b, k)),
            edot=np.zeros((b, k)),
            e_sq_sum=np.zeros(b),
            max_abs_qdot=np.zeros(b),
            aborted=np.zeros(b, dtype=bool),
            reason=np.zeros(b, dtype=np.int64),
            finished=np.zeros(b, dtype=bool),
            stopped=np.zeros(b, dtype=bool),
        )
        _run_kernel(self.params, self._state, int(ticks), spd, off, bool(until_stopped), out, rec, int(start))
        if recorder is not None:
            recorder.size = start + int(out.ticks[0])
        fields = out._asdict()
        codes = fields.pop("reason")
        return BatchSummary(reason=tuple(REASONS[int(r)] for r in codes), reason_code=codes, **fields)


class FastEngine(Engine):
    """The compiled engine of one system: :class:`~tpsm_envs.engine.Engine` on a one-copy :class:`BatchEngine`.

    Same interface and semantics as :class:`~tpsm_envs.engine.ReferenceEngine`;
    ``get_state`` returns, and ``set_state`` takes, the reference engine's
    format, so states move freely between the two.

    Args:
        scenario: A built scenario that :func:`~tpsm_envs.fast.supports`.
    """

    backend = "fast"

    def __init__(self, scenario: Scenario) -> None:
        super().__init__(scenario)
        self._batch = BatchEngine(scenario, 1)

    def reset(self, q0=None, qdot0=None) -> None:
        self._batch.reset(None, q0, qdot0)

    def run(
        self, ticks: int, command: Command = Command(), recorder: Recorder | None = None, until_stopped: bool = False
    ) -> StepSummary:
        summary = self._batch.run(ticks, command.speed, command.offset, until_stopped, recorder)
        return summary.copy_summary(0)

    @property
    def q(self):
        return self._batch._state.q[0].copy()

    @property
    def qdot(self):
        return self._batch._state.qdot[0].copy()

    @property
    def t(self) -> float:
        return float(self._batch._state.t[0])

    @property
    def s(self) -> float:
        return float(self._batch._state.s[0])

    @property
    def f_ar(self) -> float:
        return float(self._batch._state.f_ar[0])

    @property
    def aborted(self) -> bool:
        return bool(self._batch._state.aborted[0])

    @property
    def reason(self) -> str:
        return REASONS[int(self._batch._state.reason[0])]

    def get_state(self) -> dict:
        st = self._batch._state
        return {
            "q": st.q[0].copy(),
            "qdot": st.qdot[0].copy(),
            "phi": st.phi_last[0].copy(),
            "supervisor": self._batch.supervisor_state(0),
        }

    def set_state(self, state: dict) -> None:
        self._batch.load_state(0, state)
