"""The closed-loop engine: supervisor plus plant, advanced many ticks per call.

Everything that runs the paper's loop (``simulate``, ``tpsm reproduce``, the
Gymnasium and PettingZoo environments) drives an :class:`Engine`; none of them
re-implements the loop (DESIGN, contracts). Two engines exist:

* :class:`ReferenceEngine`: the readable NumPy supervisor of
  :mod:`tpsm_envs.supervisor`, one Python call per tick (the specification);
* ``FastEngine`` (:mod:`tpsm_envs.fast`): the same tick compiled.

One call of :meth:`Engine.run` advances up to ``ticks`` supervisor periods with
a fixed :class:`~tpsm_envs.supervisor.Command` and returns a
:class:`StepSummary` of what the shield did during them.
"""

from __future__ import annotations

import copy
from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from tpsm_envs._checks import real_array, shown
from tpsm_envs.errors import ConfigurationError
from tpsm_envs.scenarios.base import Scenario
from tpsm_envs.supervisor import Command, SupervisorState
from tpsm_envs.supervisor.core import require_command

__all__ = ["Engine", "Recorder", "ReferenceEngine", "StepSummary", "integrate"]


def check_start(name: str, value: object, shapes: tuple[tuple[int, ...], ...]) -> NDArray[np.float64]:
    """A start argument of ``Engine.reset`` (``q0`` or ``qdot0``) as a new float array.

    Args:
        name: The argument's name, for the error.
        value: What was passed: numbers in nested sequences or an array.
        shapes: The shapes allowed, e.g. ``((n,),)``.

    Raises:
        ConfigurationError: Not real numbers, another shape, NaN or inf.
    """
    arr = real_array(value)
    if arr is None:
        raise ConfigurationError(name, f"must be numbers, got {shown(value)}")
    if arr.shape not in shapes:
        raise ConfigurationError(name, f"must have shape {' or '.join(map(str, shapes))}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ConfigurationError(name, f"must be finite, got {arr.tolist()}")
    return np.array(arr, dtype=float)


def integrate(q: NDArray[np.float64], qdot: NDArray[np.float64], qddot: NDArray[np.float64], ts: float):
    """Exact zero-order-hold step of the double integrator of eqs. (5), (21).

    ``q <- q + Ts qdot + Ts^2/2 qddot``, ``qdot <- qdot + Ts qddot`` with
    ``qddot = qddot_c + d_c`` held over the step.

    Args:
        q, qdot: State, shape (n,), [rad], [rad/s].
        qddot: Acceleration held over the step, shape (n,), [rad/s^2].
        ts: Step [s].

    Returns:
        ``(q_next, qdot_next)``.
    """
    return q + ts * qdot + (0.5 * ts * ts) * qddot, qdot + ts * qddot


@dataclass(frozen=True)
class StepSummary:
    """What happened during one :meth:`Engine.run` call.

    Attributes:
        ticks: Supervisor ticks run (fewer than asked when the path ended, when
            a safe stop latched (unless ``until_stopped``), or when the system
            came to rest after a safe stop).
        t: Time after the call [s].
        s: Path parameter after the call; ``ds`` its increase in this call.
        f_ar: Speed factor after the call; ``f_ar_min`` its minimum over the ticks.
        regulated: Eq. (42) asked to slow down (``u_AR = -1``) at some tick.
        phi, sigma: Level-1 rows at the last tick, shape (m1,).
        active: Rows in the active set at any tick, shape (m1,).
        active_last: Rows in the active set at the last tick, shape (m1,).
        intervention: Fraction of ticks with an active level-1 inequality row.
        max_excess: Worst level-1 excursion beyond the (toleranced) band over
            the ticks: ``max(phi - band, |phi_eq| - band, 0)``; zero when the
            shield holds.
        max_sigma_ineq: Worst inequality sigma over the ticks (> 0: the
            original constraint itself was violated).
        max_abs_sigma_eq: Worst ``|sigma|`` of the equality rows over the ticks.
        e, edot: Tracking error and rate at the last tick, shape (k,).
        e_sq_sum: Sum over the ticks of the weighted squared error ``sum W2 e^2``.
        max_abs_qdot: Largest joint speed over the ticks [rad/s].
        aborted: A safe stop is latched; ``reason`` says why.
        finished: The path parameter reached its end.
        stopped: After a safe stop, the joints have come to rest.
        peak_amplitude: Largest level-1 switching amplitude over the ticks, in
            multiples of ``u_1+`` (:attr:`~tpsm_envs.supervisor.TickInfo.amplitude`):
            1 where eq. (27) as written was enough, up to
            ``SupervisorConfig.max_amplitude`` where the ceiling raised it
            (1 when no tick ran).
    """

    ticks: int
    t: float
    s: float
    ds: float
    f_ar: float
    f_ar_min: float
    regulated: bool
    phi: NDArray[np.float64]
    sigma: NDArray[np.float64]
    active: NDArray[np.bool_]
    active_last: NDArray[np.bool_]
    intervention: float
    max_excess: float
    max_sigma_ineq: float
    max_abs_sigma_eq: float
    e: NDArray[np.float64]
    edot: NDArray[np.float64]
    e_sq_sum: float
    max_abs_qdot: float
    aborted: bool
    reason: str
    finished: bool
    stopped: bool
    peak_amplitude: float


class Recorder:
    """Per-tick time series, filled by :meth:`Engine.run` (see :class:`~tpsm_envs.sim.Trajectory`).

    Args:
        capacity: Most ticks it can hold.
        n, k, m: Joints, coordination-vector size and level-1 rows.
    """

    FIELDS = (
        "t",
        "q",
        "qdot",
        "qddot",
        "s",
        "sdot",
        "f_ar",
        "u_ar",
        "e",
        "edot",
        "phi",
        "sigma",
        "active",
        "aborted",
        "amplitude",
    )

    def __init__(self, capacity: int, n: int, k: int, m: int) -> None:
        self.capacity = int(capacity)
        c = self.capacity
        self.t = np.empty(c)
        self.q = np.empty((c, n))
        self.qdot = np.empty((c, n))
        self.qddot = np.empty((c, n))
        self.s = np.empty(c)
        self.sdot = np.empty(c)
        self.f_ar = np.empty(c)
        self.u_ar = np.empty(c)
        self.e = np.empty((c, k))
        self.edot = np.empty((c, k))
        self.phi = np.empty((c, m))
        self.sigma = np.empty((c, m))
        self.active = np.empty((c, m), dtype=bool)
        self.aborted = np.empty(c, dtype=bool)
        self.amplitude = np.empty(c)
        self.size = 0

    def put(self, i: int, t: float, q: NDArray[np.float64], qdot: NDArray[np.float64], info) -> None:
        """Write row ``i``: the state a tick read and what it computed (a :class:`TickInfo`)."""
        self.t[i], self.q[i], self.qdot[i] = t, q, qdot
        for name in self.FIELDS[3:]:  # qddot ... amplitude: TickInfo's fields of the same names
            getattr(self, name)[i] = getattr(info, name)

    @property
    def nbytes(self) -> int:
        """Bytes of the series at full capacity."""
        return int(sum(getattr(self, name).nbytes for name in self.FIELDS))

    def arrays(self) -> dict[str, NDArray]:
        """The recorded rows, trimmed to the ticks run."""
        return {name: getattr(self, name)[: self.size] for name in self.FIELDS}


class Engine(ABC):
    """Supervisor plus plant for one scenario.

    Args:
        scenario: The built scenario (parameters, start state, disturbance).
    """

    #: Name of the implementation ("reference" or "fast").
    backend: str = ""

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self.sample_time = scenario.sample_time
        self.band = scenario.band
        self.band_limit = scenario.band_limit
        sup = scenario.supervisor
        self.n = scenario.n
        self.k = sup.tracking.size
        self.m = sup.level1.size
        self.equality = sup.level1.equality.copy()
        self.weights = sup.tracking.weights.copy()
        self.s_end = scenario.s_end
        self.stop_speed = sup.config.stop_speed

    @abstractmethod
    def reset(self, q0: NDArray[np.float64] | None = None, qdot0: NDArray[np.float64] | None = None) -> None:
        """Back to the start state (the scenario's, unless given); t = 0, s = 0.

        Args:
            q0: Start configuration, shape (n,), [rad]; default the scenario's.
            qdot0: Start joint speed, shape (n,), [rad/s]; default the scenario's.

        Raises:
            ConfigurationError: ``q0`` or ``qdot0`` is not n finite numbers (named).
            InfeasibleStartError: The start violates level 1.
        """

    @abstractmethod
    def run(
        self, ticks: int, command: Command = Command(), recorder: Recorder | None = None, until_stopped: bool = False
    ) -> StepSummary:
        """Advance up to ``ticks`` supervisor periods with a fixed command.

        Args:
            ticks: Most supervisor ticks to run.
            command: Path speed and set-point offset, held for every tick.
            recorder: Optional per-tick recorder (must have room for ``ticks``).
            until_stopped: After a safe stop latches, keep braking (within
                ``ticks``) until the joints are at rest; by default the call
                ends on the tick the stop latched.

        The call also ends on the tick at which s reaches its end.

        Returns:
            The :class:`StepSummary` of the ticks run.
        """

    def advance(
        self, ticks: int, speed: float, offset: NDArray[np.float64] | None, until_stopped: bool = False
    ) -> StepSummary:
        """:meth:`run` with the command's values already validated, and no recorder.

        For callers that validate their input themselves (the environments'
        ``step``): ``speed`` a float in [0, 1], ``offset`` None or a finite
        float64 array of shape (k,), as a :class:`~tpsm_envs.supervisor.Command`
        holds them. The result is that of ``run(ticks, Command(speed, offset),
        until_stopped=until_stopped)``; an engine may skip building the command.
        """
        return self.run(ticks, Command(speed=speed, offset=offset), until_stopped=until_stopped)

    # State access, common to both engines ---------------------------------
    @property
    @abstractmethod
    def q(self) -> NDArray[np.float64]:
        """Joint positions, shape (n,), [rad]."""

    @property
    @abstractmethod
    def qdot(self) -> NDArray[np.float64]:
        """Joint speeds, shape (n,), [rad/s]."""

    @property
    @abstractmethod
    def t(self) -> float:
        """Time [s]."""

    @property
    @abstractmethod
    def s(self) -> float:
        """Path parameter."""

    @property
    @abstractmethod
    def f_ar(self) -> float:
        """Speed factor of eq. (43)."""

    @property
    @abstractmethod
    def aborted(self) -> bool:
        """A safe stop is latched."""

    @property
    @abstractmethod
    def reason(self) -> str:
        """Why the safe stop happened ('' if none)."""

    @property
    @abstractmethod
    def stop_rows(self) -> NDArray[np.bool_]:
        """The level-1 rows behind the latched safe stop, shape (m1,) bool (all False while
        none is latched; names: ``scenario.supervisor.level1.row_names``).

        For ``level1_infeasible`` the active set of the solve that missed level 1, for
        ``excursion`` the rows beyond the excursion limit, for ``nonfinite`` the rows whose
        phi or L_g phi is not finite (none when the state or a lower level was): see
        :attr:`~tpsm_envs.supervisor.TickInfo.stop_rows`.
        """

    def stop_row_names(self) -> list[str]:
        """The names of :attr:`stop_rows` (empty while no stop is latched)."""
        names = self.scenario.supervisor.level1.row_names
        return [name for name, hit in zip(names, self.stop_rows, strict=True) if hit]

    @abstractmethod
    def get_state(self) -> dict:
        """A deep copy of the full engine state (for snapshots and tests)."""

    @abstractmethod
    def set_state(self, state: dict) -> None:
        """Restore a state returned by :meth:`get_state`."""

    def excess(self, phi: NDArray[np.float64]) -> float:
        """Worst excursion of level-1 rows beyond the toleranced band (>= 0)."""
        mag = np.where(self.equality, np.abs(phi), phi)
        return float(max(0.0, np.max(mag) - self.band_limit))


class ReferenceEngine(Engine):
    """The NumPy reference: :meth:`Supervisor.tick` plus :func:`integrate` per tick."""

    backend = "reference"

    def __init__(self, scenario: Scenario) -> None:
        super().__init__(scenario)
        self.reset()

    def reset(self, q0=None, qdot0=None) -> None:
        sc = self.scenario
        q = sc.q0.copy() if q0 is None else check_start("q0", q0, ((self.n,),))
        qdot = sc.qdot0.copy() if qdot0 is None else check_start("qdot0", qdot0, ((self.n,),))
        self._state: SupervisorState = sc.supervisor.initial_state(q, qdot, f_ar=sc.f_ar0)
        self._q, self._qdot = q, qdot
        self._phi = self._state.phi_prev.copy()

    @property
    def q(self):
        return self._q.copy()

    @property
    def qdot(self):
        return self._qdot.copy()

    @property
    def t(self) -> float:
        return float(self._state.t)

    @property
    def s(self) -> float:
        return float(self._state.s)

    @property
    def f_ar(self) -> float:
        return float(self._state.f_ar)

    @property
    def aborted(self) -> bool:
        return bool(self._state.aborted)

    @property
    def reason(self) -> str:
        return self._state.reason

    @property
    def stop_rows(self) -> NDArray[np.bool_]:
        rows = self._state.stop_rows
        return np.zeros(self.m, dtype=bool) if rows is None else np.array(rows, dtype=bool)

    def get_state(self) -> dict:
        return {
            "q": self._q.copy(),
            "qdot": self._qdot.copy(),
            "phi": self._phi.copy(),
            "supervisor": self._state.copy(),
        }

    def set_state(self, state: dict) -> None:
        self._q = np.asarray(state["q"], dtype=float).copy()
        self._qdot = np.asarray(state["qdot"], dtype=float).copy()
        self._phi = np.asarray(state["phi"], dtype=float).copy()
        self._state = copy.deepcopy(state["supervisor"])

    def run(
        self, ticks: int, command: Command = Command(), recorder: Recorder | None = None, until_stopped: bool = False
    ) -> StepSummary:
        if not isinstance(ticks, (int, np.integer)) or isinstance(ticks, (bool, np.bool_)) or ticks < 0:
            raise ConfigurationError("ticks", f"must be an integer >= 0, got {ticks!r}")
        require_command(command)
        if recorder is not None and recorder.size + ticks > recorder.capacity:
            raise ConfigurationError(
                "recorder", f"has room for {recorder.capacity - recorder.size} more ticks, not {ticks}"
            )
        sup = self.scenario.supervisor
        dist = self.scenario.disturbance
        ts = self.sample_time
        st = self._state.copy()  # ticked in place; committed below
        q, qdot = self._q, self._qdot
        s0 = st.s
        eq = self.equality
        f_min = st.f_ar
        regulated = False
        active_any = np.zeros(self.m, dtype=bool)
        active_last = np.zeros(self.m, dtype=bool)
        n_int = 0
        max_excess = 0.0
        max_sig_in = -np.inf
        max_sig_eq = 0.0
        e = np.zeros(self.k)
        edot = np.zeros(self.k)
        e_sq = 0.0
        max_qd = 0.0
        peak_amp = 1.0
        phi = self._phi
        sigma = np.zeros(self.m)
        done = 0
        finished = st.s >= self.s_end
        stopped = st.aborted and float(np.max(np.abs(qdot))) < self.stop_speed
        # The run changes the state only when it has ended: a run that raises midway (a user's
        # constraint, path or disturbance failing) leaves the engine and the recorder as they were.
        row0 = 0 if recorder is None else recorder.size
        for _ in range(int(ticks)):
            if finished or stopped:
                break
            t = st.t
            was_aborted = st.aborted
            info = sup.tick(st, q, qdot, command)
            if recorder is not None:
                recorder.put(row0 + done, t, q, qdot, info)
            acc = info.qddot if dist is None else info.qddot + dist(t, q, qdot)
            q, qdot = integrate(q, qdot, acc, ts)
            done += 1
            phi, sigma, e, edot = info.phi, info.sigma, info.e, info.edot
            f_min = min(f_min, info.f_ar)
            regulated |= info.u_ar < 0
            active_any |= info.active
            active_last = info.active
            n_int += bool(np.any(info.active & ~eq))
            max_excess = max(max_excess, self.excess(phi))
            if np.any(~eq):
                max_sig_in = max(max_sig_in, float(np.max(sigma[~eq])))
            if np.any(eq):
                max_sig_eq = max(max_sig_eq, float(np.max(np.abs(sigma[eq]))))
            e_sq += float(self.weights @ (e * e))
            max_qd = max(max_qd, float(np.max(np.abs(qdot))) if np.all(np.isfinite(qdot)) else np.inf)
            peak_amp = max(peak_amp, info.amplitude)
            finished = info.s >= self.s_end
            if info.aborted:
                finite = bool(np.all(np.isfinite(qdot)))
                stopped = (not finite) or float(np.max(np.abs(qdot))) < self.stop_speed
                if not until_stopped and not was_aborted:
                    break
        self._state, self._q, self._qdot, self._phi = st, q, qdot, phi
        if recorder is not None:
            recorder.size = row0 + done
        return StepSummary(
            ticks=done,
            t=float(st.t),
            s=float(st.s),
            ds=float(st.s - s0),
            f_ar=float(st.f_ar),
            f_ar_min=float(f_min),
            regulated=bool(regulated),
            phi=np.array(phi, dtype=float),
            sigma=np.array(sigma, dtype=float),
            active=active_any,
            active_last=np.array(active_last, dtype=bool),
            intervention=n_int / done if done else 0.0,
            max_excess=float(max_excess),
            max_sigma_ineq=float(max_sig_in) if done else float("nan"),
            max_abs_sigma_eq=float(max_sig_eq),
            e=np.array(e, dtype=float),
            edot=np.array(edot, dtype=float),
            e_sq_sum=float(e_sq),
            max_abs_qdot=float(max_qd),
            aborted=bool(st.aborted),
            reason=st.reason,
            finished=bool(finished),
            stopped=bool(stopped),
            peak_amplitude=float(peak_amp),
        )
