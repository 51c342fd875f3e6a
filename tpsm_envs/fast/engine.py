"""The compiled engines: :class:`BatchEngine` (B independent copies) and :class:`FastEngine`.

Both drive the one kernel :func:`tpsm_envs.fast.tick.run` on buffers allocated
once per engine (:mod:`tpsm_envs.fast.layout`): a call writes the command into
its row, runs the kernel and reads the summary row back, with no allocation
in the kernel and few in Python. Numba is imported, and the kernel compiled
or loaded from the on-disk cache, on first use (``import tpsm_envs`` stays
cheap).
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import logging
import operator
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from tpsm_envs.engine import Engine, Recorder, StepSummary, check_start
from tpsm_envs.errors import ConfigurationError
from tpsm_envs.fast import layout as L
from tpsm_envs.fast.pack import disturbance_arrays, pack
from tpsm_envs.scenarios.base import Scenario
from tpsm_envs.scenarios.disturbance import SinusoidalDisturbance
from tpsm_envs.supervisor import AbortReason, Command, SupervisorState
from tpsm_envs.supervisor.core import require_command

__all__ = ["COMPILE_MESSAGE", "REASONS", "BatchEngine", "BatchSummary", "FastEngine", "cache_info", "clear_cache"]

log = logging.getLogger("tpsm_envs.fast")

#: Reason code -> :class:`~tpsm_envs.supervisor.AbortReason` string.
REASONS = (AbortReason.NONE, *AbortReason.ALL)
assert REASONS[L.REASON_LEVEL1] == AbortReason.LEVEL1_INFEASIBLE
assert REASONS[L.REASON_EXCURSION] == AbortReason.EXCURSION
assert REASONS[L.REASON_NONFINITE] == AbortReason.NONFINITE

#: The message of a slow first call: a compilation (about 2 min, once), or a cache
#: load slowed by other processes on the same cores.
COMPILE_MESSAGE = "loading the tpsm fast path (it is compiled on first use, about 2 min, then cached)..."
#: The same where Numba has no writable cache folder (:data:`tpsm_envs.fast._jit.CACHE_WARNING`).
UNCACHED_MESSAGE = "compiling the tpsm fast path (about 2 min; no writable cache folder, see NUMBA_CACHE_DIR)..."
#: A first call still running after this long [s] is most likely compiling: a cache load
#: takes ~0.3 s alone, and up to ~1-2 s when several processes load at once.
_NOTICE_AFTER_S = 3.0
#: Ticks per kernel call while recording (the record buffer's rows).
_RECORD_CHUNK = 2048

#: The kernel per variant (:data:`~tpsm_envs.fast.layout.LEAN`, ``SPEED_ROWS``), once ready.
_kernels: dict[tuple, object] = {}
_kernel_lock = threading.Lock()

#: Modules whose compiled code ends up in the kernel.
_KERNEL_MODULES = ("_jit", "layout", "linalg", "kinematics", "scenarios", "views", "tick")
#: The file beside the cache holding the digest of :func:`_drop_stale_cache`.
_STAMP = "tpsm_kernels.sha256"


def _cache_files(cache_dir: Path) -> list[Path]:
    """The kernels' files in Numba's cache folder: their index and object files and the digest."""
    files = [f for name in _KERNEL_MODULES for f in sorted(cache_dir.glob(f"{name}.*.nb[ic]"))]
    stamp = cache_dir / _STAMP
    return [*files, stamp] if stamp.is_file() else files


def _drop_stale_cache(dispatcher) -> None:
    """Delete Numba's cached kernels if any kernel source changed since they were cached.

    Numba keys a cached function on its own file only: a change in a module
    it calls (``linalg`` under ``tick.run``) would otherwise keep running the
    old code. A digest of every kernel module and of the compiler options of
    :func:`_compile_inlined` is kept beside the cache; when it differs, the
    cached files of those modules are removed (before the first call loads
    them) and the kernels are compiled again.
    """
    if dispatcher.stats.cache_path is None:  # compiled without a cache (tpsm_envs.fast._jit.kernel)
        return
    cache_dir = Path(dispatcher.stats.cache_path)
    sources = [Path(__file__).with_name(f"{name}.py") for name in _KERNEL_MODULES]
    options = f"inline-threshold={_INLINE_THRESHOLD} loop-unrolling={_LOOP_UNROLLING}".encode()
    digest = hashlib.sha256(b"".join(p.read_bytes() for p in sources) + options).hexdigest()
    stamp = cache_dir / _STAMP
    try:
        if stamp.is_file() and stamp.read_text().strip() == digest:
            return
        for f in _cache_files(cache_dir):
            f.unlink()
        cache_dir.mkdir(parents=True, exist_ok=True)
        stamp.write_text(digest + "\n")
    except OSError as err:  # a read-only cache only costs a compilation
        log.debug("tpsm fast path: cannot refresh the kernel cache in %s: %s", cache_dir, err)


def _cache_listing() -> tuple[dict, list[Path]]:
    """:func:`cache_info` and the files it counts (none where there is no cache folder)."""
    from tpsm_envs.fast.tick import run

    if run.stats.cache_path is None:
        return {"folder": None, "files": 0, "bytes": 0}, []
    files = _cache_files(Path(run.stats.cache_path))
    info = {"folder": str(run.stats.cache_path), "files": len(files), "bytes": sum(f.stat().st_size for f in files)}
    return info, files


def cache_info() -> dict:
    """Where the compiled kernels are cached and how much is there, without compiling anything.

    Returns:
        ``{"folder": str | None, "files": int, "bytes": int}``; ``folder`` is None where
        Numba has no writable cache folder (the kernels are then compiled in every process).
    """
    return _cache_listing()[0]


def clear_cache() -> dict:
    """Delete the compiled kernels from Numba's cache folder (``pip uninstall`` leaves them).

    Only the kernels' own files go (:data:`_KERNEL_MODULES`, and the digest): other
    code cached in the same folder stays. A process that already loaded the kernels
    keeps them; the next one compiles them again.

    Returns:
        :func:`cache_info` of what was deleted.
    """
    info, files = _cache_listing()
    for f in files:
        f.unlink(missing_ok=True)
    return info


#: The signature of :func:`~tpsm_envs.fast.tick.run` (see :mod:`tpsm_envs.fast.layout`)
#: but its last argument, the variant (whose type is the variant's own).
_RUN_SIGNATURE = "(f8[:, ::1], i8[::1], f8[:, ::1], f8[:, ::1], f8[:, ::1], f8[::1], f8[:, ::1], i8, b1, b1)"
#: LLVM's inlining threshold while the kernel compiles, and its -O3 default (restored after).
_INLINE_THRESHOLD, _DEFAULT_INLINE_THRESHOLD = 100_000, 250
#: Whether LLVM may unroll the kernel's loops (see :func:`_compile_inlined`).
_LOOP_UNROLLING = False


def _no_unrolling(options) -> None:
    """Turn off loop unrolling in a new-pass-manager ``PipelineTuningOptions`` or a legacy
    ``PassManagerBuilder``."""
    if hasattr(options, "loop_unrolling"):
        options.loop_unrolling = False
    else:
        options.disable_unroll_loops = True


#: llvmlite's factories of pass-pipeline options: the new pass manager's
#: and the legacy one's; Numba sets neither's unrolling switch.
_PIPELINE_FACTORIES = ("create_pipeline_tuning_options", "create_pass_manager_builder")


@contextlib.contextmanager
def _loop_unrolling(enabled: bool):
    """LLVM's loop unrolling on or off for the compilations inside (call under Numba's lock).

    Numba builds the pass pipeline of every module it compiles from llvmlite's
    factories in :data:`_PIPELINE_FACTORIES`. With ``enabled`` False each
    factory this llvmlite has is wrapped so the options it makes have
    unrolling off, and put back afterwards; an llvmlite with neither changes
    nothing (LLVM unrolls as usual).
    """
    import llvmlite.binding as llvm

    factories = {} if enabled else {n: getattr(llvm, n) for n in _PIPELINE_FACTORIES if hasattr(llvm, n)}

    def without_unrolling(factory):
        @functools.wraps(factory)
        def make(*args, **kwargs):
            options = factory(*args, **kwargs)
            _no_unrolling(options)
            return options

        return make

    for name, factory in factories.items():
        setattr(llvm, name, without_unrolling(factory))
    try:
        yield
    finally:
        for name, factory in factories.items():
            setattr(llvm, name, factory)


def _compile_inlined(dispatcher, signature) -> None:
    """Compile (or load from the cache) with every kernel function inlined into the caller
    and no loop unrolled.

    Numba compiles each ``@kernel`` function separately and LLVM inlines only
    small ones; a call that is not inlined passes every array of its
    arguments (a ``Work`` tuple holds dozens) field by field, which costs more
    than the small matrix work of the tick. With LLVM's threshold raised for
    this compilation the whole tick becomes one function. The threshold is a
    process-wide LLVM option: it is set under Numba's compiler lock and put
    back to LLVM's -O3 default afterwards.

    The kernel's loops run a few to a dozen times (rows of a level, joints), and
    LLVM's runtime and partial unrolling, tuned for long loops, only adds
    remainder loops and code around them: without it (:data:`_LOOP_UNROLLING`,
    :func:`_loop_unrolling`) the whole paper runs took 35 % (3R) and 16 %
    (PUMA) less time per tick on the AMD EPYC host of docs/performance.md,
    with bit-identical trajectories (unrolling does not reorder floating-point
    operations), and the kernel compiles in ~75 s instead of ~115 s. Also set
    under the lock, so only this compilation sees it.
    """
    import llvmlite.binding as llvm
    from numba.core.compiler_lock import global_compiler_lock

    with global_compiler_lock, _loop_unrolling(_LOOP_UNROLLING):
        llvm.set_option("tpsm_envs", f"-inline-threshold={_INLINE_THRESHOLD}")
        try:
            dispatcher.compile(signature)
        finally:
            llvm.set_option("tpsm_envs", f"-inline-threshold={_DEFAULT_INLINE_THRESHOLD}")


def _notice() -> None:
    """Log :data:`COMPILE_MESSAGE` (or :data:`UNCACHED_MESSAGE` where nothing can be cached)."""
    from tpsm_envs.fast._jit import caching

    log.warning(COMPILE_MESSAGE if caching() else UNCACHED_MESSAGE)


def _load_kernel(variant: tuple):
    """:func:`~tpsm_envs.fast.tick.run` for one variant, compiled or loaded from the cache
    (only the variants a process uses); logs :func:`_notice` if that takes long
    (a compilation, not a cache load)."""
    with _kernel_lock:
        if variant not in _kernels:
            start = time.perf_counter()
            timer = threading.Timer(_NOTICE_AFTER_S, _notice)
            timer.daemon = True
            timer.start()
            try:
                from numba import typeof
                from numba.core.sigutils import normalize_signature

                from tpsm_envs.fast.tick import run

                _drop_stale_cache(run)
                args, _ = normalize_signature(_RUN_SIGNATURE)
                _compile_inlined(run, (*args, typeof(variant)))
            finally:
                timer.cancel()
            elapsed = time.perf_counter() - start
            if elapsed > _NOTICE_AFTER_S:
                log.warning("tpsm fast path ready after %.1f s", elapsed)
            _kernels[variant] = run
    return _kernels[variant]


def _check_ticks(ticks) -> int:
    if not isinstance(ticks, (int, np.integer)) or isinstance(ticks, (bool, np.bool_)) or ticks < 0:
        raise ConfigurationError("ticks", f"must be an integer >= 0, got {ticks!r}")
    return int(ticks)


@dataclass(frozen=True)
class BatchSummary:
    """:class:`~tpsm_envs.engine.StepSummary` of every copy of a :meth:`BatchEngine.run` call.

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
    peak_amplitude: NDArray[np.float64]

    def __len__(self) -> int:
        return int(self.ticks.size)

    def copy_summary(self, i: int) -> StepSummary:
        """The :class:`~tpsm_envs.engine.StepSummary` of copy i."""
        values: dict[str, Any] = {}
        for name in StepSummary.__dataclass_fields__:
            v = getattr(self, name)[i]
            values[name] = v.copy() if isinstance(v, np.ndarray) else (v if isinstance(v, str) else v.item())
        return StepSummary(**values)


#: Summary fields that are scalars, in out-row order (StepSummary names), and their types.
_SUMMARY_SCALARS = (
    (L.O_TICKS, "ticks", int),
    (L.O_T, "t", float),
    (L.O_S, "s", float),
    (L.O_DS, "ds", float),
    (L.O_FAR, "f_ar", float),
    (L.O_FAR_MIN, "f_ar_min", float),
    (L.O_REGULATED, "regulated", bool),
    (L.O_INTERVENTION, "intervention", float),
    (L.O_MAX_EXCESS, "max_excess", float),
    (L.O_MAX_SIG_IN, "max_sigma_ineq", float),
    (L.O_MAX_SIG_EQ, "max_abs_sigma_eq", float),
    (L.O_E_SQ, "e_sq_sum", float),
    (L.O_MAX_QD, "max_abs_qdot", float),
    (L.O_ABORTED, "aborted", bool),
    (L.O_FINISHED, "finished", bool),
    (L.O_STOPPED, "stopped", bool),
    (L.O_AMP, "peak_amplitude", float),
)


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
        self.layout, self._par = pack(scenarios, disturbances)
        self.copies = int(copies)
        lay = self.layout
        b, n, k, m = self.copies, lay.n, lay.k, lay.m
        self.n, self.k, self.m = n, k, m
        size = lay.sizes
        self._ix = lay.ix
        self._st = np.zeros((b, size["st"]))
        self._cmd = np.zeros((b, 1 + k))
        self._out = np.zeros((b, size["out"]))
        self._work = np.zeros(size["work"])
        self._no_record = np.zeros((0, size["rec"]))
        self._record: NDArray[np.float64] | None = None  # allocated by the first recording call
        blk = lay.block
        st = self._st
        #: Named views of the state rows, shape (B, ...).
        self._fields = {
            "q": st[:, blk(L.S_Q, n)],
            "qdot": st[:, blk(L.S_QDOT, n)],
            "t": st[:, int(lay.ix[L.S_T])],
            "s": st[:, int(lay.ix[L.S_S])],
            "f_ar": st[:, int(lay.ix[L.S_FAR])],
            "phi_prev": st[:, blk(L.S_PHI_PREV, m)],
            "v_ref_prev": st[:, blk(L.S_VREF_PREV, k)],
            "vdot_ref_prev": st[:, blk(L.S_VDOT_PREV, k)],
            "jac_prev": st[:, blk(L.S_JAC_PREV, k * n)].reshape(b, k, n),
            "qddot_prev": st[:, blk(L.S_QDDOT_PREV, n)],
            "lgx_prev": st[:, blk(L.S_LGX_PREV, m)],
            "aborted": st[:, int(lay.ix[L.S_ABORTED])],
            "reason": st[:, int(lay.ix[L.S_REASON])],
            "ticks": st[:, int(lay.ix[L.S_TICKS])],
            "phi_last": st[:, blk(L.S_PHI_LAST, m)],
            "stop_rows": st[:, blk(L.S_STOP_ROWS, m)],
        }
        self._scalar_at = [(name, int(lay.ix[pos]), kind) for pos, name, kind in _SUMMARY_SCALARS]
        floats = [(name, pos) for name, pos, kind in self._scalar_at if kind is float]
        self._float_names = tuple(name for name, _ in floats)
        self._float_values = operator.itemgetter(*(pos for _, pos in floats))  # a tuple from the row's list
        self._typed_at = [(name, pos, kind) for name, pos, kind in self._scalar_at if kind is not float]
        self._reason_at = int(lay.ix[L.O_REASON])
        self._arrays_at = int(lay.ix[L.O_PHI])  # phi, sigma, active, active_last, e, edot follow
        assert max(pos for _, pos, _ in self._scalar_at) < self._arrays_at > self._reason_at  # step_summary's cut
        # What step_summary cuts, once: each copy's summary row, the slices of its arrays.
        a = self._arrays_at
        self._out_rows = tuple(self._out[c] for c in range(b))
        self._sl_scalars, self._sl_arrays = slice(0, a), slice(a, a + 4 * m + 2 * k)
        self._sl_flags = slice(2 * m, 4 * m)
        self._sl_parts = (slice(0, m), slice(m, 2 * m), slice(4 * m, 4 * m + k), slice(4 * m + k, 4 * m + 2 * k))
        self._sl_m, self._sl_mm = slice(0, m), slice(m, 2 * m)
        self._kernel_args = (self._par, self._ix, self._st, self._cmd, self._out, self._work)
        self._variant = lay.variant
        self._kernel = None
        self.reset()

    # ------------------------------------------------------------- copies
    # The kernel's buffers are referenced by views (the named fields, the summary rows, the
    # kernel's argument tuple); a field-by-field copy would give the copy views of buffers the
    # kernel no longer writes. So copies (copy.deepcopy, pickle) are built anew from the
    # scenarios (which pickle: their context and coordination are classes) and given the buffers'
    # contents: parameters (with any set_disturbance), state, command, last output.
    _COPIED = ("_par", "_st", "_cmd", "_out")

    def __getstate__(self) -> dict:
        return {"scenarios": self.scenarios, "copies": self.copies, **{a: getattr(self, a) for a in self._COPIED}}

    def __setstate__(self, state: dict) -> None:
        BatchEngine.__init__(self, state["scenarios"], state["copies"])
        for name in self._COPIED:
            getattr(self, name)[...] = state[name]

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
            ConfigurationError: ``q0`` or ``qdot0`` is not numbers of one of
                those shapes, or not finite (named).
            InfeasibleStartError: A start violates level 1 (checked by the
                reference supervisor, which also sets the start memories).
        """
        idx = self._indices(index)
        q0s, qd0s = (self._start_rows(name, v, idx.size) for name, v in (("q0", q0), ("qdot0", qdot0)))
        starts = []  # every start checked before any copy changes
        for j, c in enumerate(idx):
            sc = self.scenarios[c]
            q = sc.q0.copy() if q0s is None else q0s[j].copy()
            qdot = sc.qdot0.copy() if qd0s is None else qd0s[j].copy()
            starts.append((c, q, qdot, sc.supervisor.initial_state(q, qdot, f_ar=sc.f_ar0)))
        for c, q, qdot, sup in starts:
            self._put(c, q, qdot, sup, None)

    def _start_rows(self, name: str, value: ArrayLike | None, copies: int) -> NDArray[np.float64] | None:
        """A start argument of :meth:`reset` as ``copies`` rows of n numbers (None: the scenario's)."""
        if value is None:
            return None
        return np.broadcast_to(check_start(name, value, ((self.n,), (copies, self.n))), (copies, self.n))

    def _put(self, c: int, q, qdot, sup: SupervisorState, phi) -> None:
        f = self._fields
        f["q"][c] = q
        f["qdot"][c] = qdot
        for name in ("t", "s", "f_ar", "phi_prev", "v_ref_prev", "vdot_ref_prev", "jac_prev", "qddot_prev"):
            f[name][c] = getattr(sup, name)
        f["lgx_prev"][c] = sup.lgx_prev
        f["aborted"][c] = float(sup.aborted)
        f["reason"][c] = REASONS.index(sup.reason)
        f["ticks"][c] = sup.ticks
        f["phi_last"][c] = sup.phi_prev if phi is None else phi
        f["stop_rows"][c] = 0.0 if sup.stop_rows is None else np.asarray(sup.stop_rows, dtype=bool)

    def supervisor_state(self, c: int) -> SupervisorState:
        """Copy c's supervisor memory as a :class:`~tpsm_envs.supervisor.SupervisorState`."""
        f = self._fields
        return SupervisorState(
            t=float(f["t"][c]),
            s=float(f["s"][c]),
            f_ar=float(f["f_ar"][c]),
            phi_prev=f["phi_prev"][c].copy(),
            v_ref_prev=f["v_ref_prev"][c].copy(),
            vdot_ref_prev=f["vdot_ref_prev"][c].copy(),
            jac_prev=f["jac_prev"][c].copy(),
            qddot_prev=f["qddot_prev"][c].copy(),
            lgx_prev=f["lgx_prev"][c].copy(),
            aborted=bool(f["aborted"][c]),
            reason=REASONS[int(f["reason"][c])],
            ticks=int(f["ticks"][c]),
            stop_rows=f["stop_rows"][c] != 0.0 if f["aborted"][c] != 0.0 else None,
        )

    def load_state(self, c: int, state: dict) -> None:
        """Set copy c from an engine state dict (``q``, ``qdot``, ``phi``, ``supervisor``),
        as :meth:`ReferenceEngine.get_state <tpsm_envs.engine.ReferenceEngine.get_state>` returns."""
        self._put(int(c), state["q"], state["qdot"], state["supervisor"], state["phi"])

    def get_state(self) -> dict:
        """A deep copy of every copy's state (arrays with a leading copy axis)."""
        return {name: v.copy() for name, v in self._fields.items()}

    def set_state(self, state: dict) -> None:
        """Restore a state returned by :meth:`get_state`."""
        for name, v in self._fields.items():
            v[...] = state[name]

    def set_disturbance(self, index: ArrayLike | None, disturbance: SinusoidalDisturbance | None) -> None:
        """Give copies a new ``d_c`` (e.g. a freshly seeded one at an episode reset)."""
        dist = self.layout.block(L.P_DIST, 3 * self.n)
        for c in self._indices(index):
            self._par[c, dist] = disturbance_arrays(disturbance, self.n).ravel()
            self._par[c, L.HAS_DIST] = float(disturbance is not None)

    @property
    def q(self) -> NDArray[np.float64]:
        """Joint positions, shape (B, n), [rad]."""
        return self._fields["q"].copy()

    @property
    def qdot(self) -> NDArray[np.float64]:
        """Joint speeds, shape (B, n), [rad/s]."""
        return self._fields["qdot"].copy()

    @property
    def t(self) -> NDArray[np.float64]:
        """Time per copy, shape (B,), [s]."""
        return self._fields["t"].copy()

    @property
    def s(self) -> NDArray[np.float64]:
        """Path parameter per copy, shape (B,)."""
        return self._fields["s"].copy()

    @property
    def f_ar(self) -> NDArray[np.float64]:
        """Speed factor of eq. (43) per copy, shape (B,)."""
        return self._fields["f_ar"].copy()

    @property
    def aborted(self) -> NDArray[np.bool_]:
        """Safe stop latched, per copy, shape (B,)."""
        return self._fields["aborted"] != 0.0

    @property
    def reason(self) -> tuple[str, ...]:
        """Why each copy stopped ('' if it did not)."""
        return tuple(REASONS[int(r)] for r in self._fields["reason"])

    @property
    def stop_rows(self) -> NDArray[np.bool_]:
        """The level-1 rows behind each copy's latched stop, shape (B, m) bool
        (:attr:`Engine.stop_rows <tpsm_envs.engine.Engine.stop_rows>`)."""
        return self._fields["stop_rows"] != 0.0

    # --------------------------------------------------------------- run
    def _advance(self, ticks: int, until_stopped: bool, recorder: Recorder | None) -> None:
        """Run the kernel on the command rows already set; the summaries land in ``self._out``."""
        kernel = self._kernel or self._load_kernel()
        args, variant = self._kernel_args, self._variant
        if recorder is None:
            kernel(*args, self._no_record, ticks, until_stopped, True, variant)
            return
        if self.copies != 1:
            raise ConfigurationError("recorder", "records one copy: use it with a single-copy engine")
        if recorder.capacity - recorder.size < ticks:
            raise ConfigurationError(
                "recorder", f"has room for {recorder.capacity - recorder.size} more ticks, not {ticks}"
            )
        if self._record is None:
            self._record = np.zeros((_RECORD_CHUNK, self.layout.sizes["rec"]))
        record = self._record
        left, fresh = ticks, True
        while True:
            chunk = min(left, _RECORD_CHUNK)
            before = int(self._out[0, self._scalar_at[0][1]]) if not fresh else 0
            kernel(*args, record[:chunk], chunk, until_stopped, fresh, variant)
            done = int(self._out[0, self._scalar_at[0][1]]) - before
            self._copy_record(recorder, record[:done])
            left -= done
            if done < chunk or left == 0:
                return
            fresh = False

    def _copy_record(self, recorder: Recorder, rows: NDArray[np.float64]) -> None:
        done = len(rows)
        i0, i1 = recorder.size, recorder.size + done
        n, k, m, blk = self.n, self.k, self.m, self.layout.block
        ix = self._ix
        for name, size, pos in (
            ("t", 0, L.R_T),
            ("q", n, L.R_Q),
            ("qdot", n, L.R_QDOT),
            ("qddot", n, L.R_QDDOT),
            ("s", 0, L.R_S),
            ("sdot", 0, L.R_SDOT),
            ("f_ar", 0, L.R_FAR),
            ("u_ar", 0, L.R_UAR),
            ("e", k, L.R_E),
            ("edot", k, L.R_EDOT),
            ("phi", m, L.R_PHI),
            ("sigma", m, L.R_SIGMA),
            ("active", m, L.R_ACTIVE),
            ("aborted", 0, L.R_ABORTED),
            ("amplitude", 0, L.R_AMP),
        ):
            src = rows[:, int(ix[pos])] if size == 0 else rows[:, blk(pos, size)]
            dest = getattr(recorder, name)
            dest[i0:i1] = (src != 0.0) if dest.dtype == bool else src
        recorder.size = i1

    def _load_kernel(self):
        self._kernel = _load_kernel(self._variant)
        return self._kernel

    def _set_commands(self, speed: ArrayLike, offset: ArrayLike | None) -> None:
        b, k = self.copies, self.k
        try:
            spd = np.broadcast_to(np.asarray(speed, dtype=float), (b,))
            off = np.zeros(k) if offset is None else np.asarray(offset, dtype=float)
            off = np.broadcast_to(off, (b, k))
        except (TypeError, ValueError):
            raise ConfigurationError(
                "command", f"speed must be a scalar or ({b},), offset ({k},) or ({b}, {k})"
            ) from None
        if not np.all((spd >= 0.0) & (spd <= 1.0)):  # also rejects NaN
            raise ConfigurationError("speed", f"must be in [0, 1] (a fraction of sdot_max), got {speed!r}")
        if not np.all(np.isfinite(off)):
            raise ConfigurationError("offset", f"must be finite, got {offset!r}")
        self._cmd[:, 0] = spd
        self._cmd[:, 1:] = off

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
            speed: Commanded path speed per copy (fraction of ``sdot_max``, the
                ceiling of f_AR), scalar or shape (B,).
            offset: Level-2 set-point offset, shape (k,) or (B, k); default none.
            until_stopped: After a safe stop latches, keep braking until the
                joints rest (within ``ticks``).
            recorder: Optional per-tick :class:`~tpsm_envs.engine.Recorder`
                of copy 0 (single-copy engines only); needs room for ``ticks``.

        Returns:
            The :class:`BatchSummary`.
        """
        ticks = _check_ticks(ticks)
        self._set_commands(speed, offset)
        self._advance(ticks, bool(until_stopped), recorder)
        out = self._out
        fields = {name: out[:, pos].astype(kind) for name, pos, kind in self._scalar_at}
        m, k, a = self.m, self.k, self._arrays_at
        arrays = out[:, a : a + 4 * m + 2 * k].copy()
        flags = arrays[:, 2 * m : 4 * m] != 0.0
        codes = out[:, self._reason_at].astype(np.int64)
        return BatchSummary(
            phi=arrays[:, :m],
            sigma=arrays[:, m : 2 * m],
            active=flags[:, :m],
            active_last=flags[:, m:],
            e=arrays[:, 4 * m : 4 * m + k],
            edot=arrays[:, 4 * m + k :],
            reason=tuple(REASONS[c] for c in codes),
            reason_code=codes,
            **fields,
        )

    def step_summary(self, c: int = 0) -> StepSummary:
        """The :class:`~tpsm_envs.engine.StepSummary` of copy c's last :meth:`run`."""
        row = self._out_rows[c]
        values = row[self._sl_scalars].tolist()  # the scalars come first
        fields = dict(zip(self._float_names, self._float_values(values), strict=True))
        for name, pos, kind in self._typed_at:
            fields[name] = kind(values[pos])
        arrays = row[self._sl_arrays].copy()
        flags = arrays[self._sl_flags] != 0.0
        phi, sigma, e, edot = self._sl_parts
        fields["phi"] = arrays[phi]
        fields["sigma"] = arrays[sigma]
        fields["active"] = flags[self._sl_m]
        fields["active_last"] = flags[self._sl_mm]
        fields["e"] = arrays[e]
        fields["edot"] = arrays[edot]
        fields["reason"] = REASONS[int(values[self._reason_at])]
        return _step_summary(fields)


def _step_summary(fields: dict) -> StepSummary:
    """``StepSummary(**fields)`` without the frozen dataclass's per-field ``object.__setattr__``
    (~3 us of an environment step): the same object, its fields set in one dict update.
    ``fields`` holds every field, already of its type."""
    summary = object.__new__(StepSummary)
    summary.__dict__.update(fields)
    return summary


class SummaryRow:
    """Where copy 0's summary lands in a :class:`BatchEngine`'s buffers: views that every run
    rewrites in place (the environments read a step from them without a
    :class:`~tpsm_envs.engine.StepSummary`).

    Attributes:
        scalars: The row's scalars (``scalars.tolist()[at[name]]`` is the StepSummary field
            ``name`` before its type conversion; ``at["reason"]`` the reason code).
        phi, e, edot: The arrays of the summary (m,), (k,), (k,).
        masks: ``active`` then ``active_last`` as 0.0 / 1.0, shape (2 m,).
        q, qdot: The joint state (n,).
        reasons: Reason code -> reason (:data:`REASONS`).
    """

    reasons = REASONS

    def __init__(self, batch: BatchEngine) -> None:
        row = batch._out_rows[0]
        m, k = batch.m, batch.k
        arrays = row[batch._sl_arrays]
        self.at = {name: pos for name, pos, _ in batch._scalar_at}
        self.at["reason"] = batch._reason_at
        self.scalars = row[batch._sl_scalars]
        self.phi = arrays[:m]
        self.masks = arrays[2 * m : 4 * m]
        self.e = arrays[4 * m : 4 * m + k]
        self.edot = arrays[4 * m + k :]
        self.q = batch._fields["q"][0]
        self.qdot = batch._fields["qdot"][0]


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
        self._bind(BatchEngine(scenario, 1))

    def _bind(self, batch: BatchEngine) -> None:
        """Use ``batch`` (its views: command row, state fields)."""
        self._batch = batch
        self._cmd = batch._cmd[0]
        self._cmd_offset = self._cmd[1:]
        self._fields = batch._fields

    def __getstate__(self) -> dict:  # copy.deepcopy: the batch copies itself (BatchEngine.__getstate__)
        return {"scenario": self.scenario, "batch": self._batch}

    def __setstate__(self, state: dict) -> None:
        Engine.__init__(self, state["scenario"])
        self._bind(state["batch"])

    def reset(self, q0=None, qdot0=None) -> None:
        self._batch.reset(None, q0, qdot0)

    def run(
        self, ticks: int, command: Command = Command(), recorder: Recorder | None = None, until_stopped: bool = False
    ) -> StepSummary:
        require_command(command)
        return self._run(ticks, command.speed, command.offset, recorder, until_stopped)

    def advance(self, ticks: int, speed: float, offset=None, until_stopped: bool = False) -> StepSummary:
        return self._run(ticks, speed, offset, None, until_stopped)

    def _run(self, ticks, speed: float, offset, recorder: Recorder | None, until_stopped: bool) -> StepSummary:
        self._advance_only(ticks, speed, offset, recorder, until_stopped)
        return self._batch.step_summary(0)

    def _advance_only(self, ticks, speed: float, offset, recorder: Recorder | None, until_stopped: bool) -> None:
        """:meth:`advance` without building the :class:`~tpsm_envs.engine.StepSummary`: the
        summary stays in the out row that :meth:`_summary_row` reads (for the environments)."""
        ticks = _check_ticks(ticks)
        if not 0.0 <= speed <= 1.0:  # also rejects NaN (a Command cannot hold one)
            raise ConfigurationError("speed", f"must be in [0, 1] (a fraction of sdot_max), got {speed!r}")
        self._cmd[0] = speed
        if offset is None:
            self._cmd_offset[...] = 0.0
        elif offset.shape != (self.k,):
            raise ConfigurationError("offset", f"must have shape ({self.k},), got {offset.shape}")
        else:
            self._cmd_offset[...] = offset
        self._batch._advance(ticks, bool(until_stopped), recorder)

    def _summary_row(self) -> SummaryRow:
        """Views of the summary row and the state that every :meth:`advance` rewrites in place."""
        return SummaryRow(self._batch)

    @property
    def q(self):
        return self._fields["q"][0].copy()

    @property
    def qdot(self):
        return self._fields["qdot"][0].copy()

    @property
    def t(self) -> float:
        return float(self._fields["t"][0])

    @property
    def s(self) -> float:
        return float(self._fields["s"][0])

    @property
    def f_ar(self) -> float:
        return float(self._fields["f_ar"][0])

    @property
    def aborted(self) -> bool:
        return bool(self._fields["aborted"][0])

    @property
    def reason(self) -> str:
        return REASONS[int(self._fields["reason"][0])]

    @property
    def stop_rows(self) -> NDArray[np.bool_]:
        return self._fields["stop_rows"][0] != 0.0

    def get_state(self) -> dict:
        f = self._fields
        return {
            "q": f["q"][0].copy(),
            "qdot": f["qdot"][0].copy(),
            "phi": f["phi_last"][0].copy(),
            "supervisor": self._batch.supervisor_state(0),
        }

    def set_state(self, state: dict) -> None:
        self._batch.load_state(0, state)
