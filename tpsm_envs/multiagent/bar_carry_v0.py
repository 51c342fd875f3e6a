r"""``bar_carry_v0``: two robots carry a bar, one agent each, one shield for both (PettingZoo).

::

    from tpsm_envs.multiagent import bar_carry_v0

    env = bar_carry_v0.parallel_env(scenario="planar")   # or "puma"
    observations, infos = env.reset(seed=0)
    while env.agents:
        actions = {agent: env.action_space(agent).sample() for agent in env.agents}
        observations, rewards, terminations, truncations, infos = env.step(actions)

## Description

The paper's two bar-carrying tasks (Gracia, Sala and Garelli, "Robot
Coordination Using Task-Priority and Sliding-Mode Techniques": two planar 3R
robots, Section 7, ``scenario="planar"``; two PUMA-762 robots and a sphere,
Section 8, ``scenario="puma"``) as a cooperative multi-agent benchmark: each
robot is an agent that decides its own share of the carrying task, and the
coordination supervisor keeps the pair safe whatever they decide.

The environment composes the single-agent Gymnasium environment of the same
scenario (:class:`~tpsm_envs.envs.planar_bar_carry_v0.PlanarBarCarryEnv`,
:class:`~tpsm_envs.envs.puma_bar_carry_v0.PumaBarCarryEnv`, action mode
``"speed+reference"``) and maps the joint action to its action: one step is
one step of that environment (``control_dt``, default 0.02 s, of supervisor
ticks). Level 1 (the rigid bar, the workspace limits and the bar angle in the
planar task; the rigid body, the sphere and the bar tilt with PUMA) stays one
**centralised shield** for both robots, enforced by sliding mode at every
tick; no agent commands joints. The agents only move the set point of level 2
(the coordination vector ``v``: bar midpoint and bar angle / orientation,
eqs. 49, 57) and the path speed.

The all-neutral joint action (both speed votes ``+1``, both offsets zero) is
the paper's controller: the episode is then, bit for bit, the single-agent
environment's with its neutral action, i.e. the run of
:func:`tpsm_envs.simulate`.

## Agents

``possible_agents = ["robot_0", "robot_1"]``. ``robot_0`` is the left planar
robot (joints ``q1-q3``, holding the bar end ``p3``) or PUMA robot A (joints
``q1-q6``, holding the bar end at its tool); ``robot_1`` is the right planar
robot (``q4-q6``, end ``p6``) or PUMA robot B (``q7-q12``, the other end,
``L_bar`` along robot A's tool axis ``w``). Both act at every step; ``agents``
is copied from ``possible_agents`` at :meth:`~BarCarryParallelEnv.reset` and
emptied when the episode ends (both agents end together).

## Action Spaces

Per agent ``Box(-1, 1, (1 + d,), float32)`` with ``d = 2`` (planar) or ``3``
(PUMA), the same for both agents. Out-of-range values are clipped to
[-1, 1]; NaN, inf, a wrong shape, a non-numeric dtype, a missing or unknown
agent raise :class:`~tpsm_envs.errors.ActionError` (a ``ValueError``) naming
the agent, and leave the state untouched.

| Num | Action                               | Min | Max | Maps to                                  | Unit |
|-----|--------------------------------------|-----|-----|------------------------------------------|------|
| 0   | vote on the path speed               | -1  | 1   | ``speed_i = (a + 1) / 2`` of ``sdot_max`` | -    |
| 1   | offset of its own end reference, x   | -1  | 1   | ``delta_i,x = a * max_offset_position``  | m    |
| 2   | offset of its own end reference, y   | -1  | 1   | ``delta_i,y = a * max_offset_position``  | m    |
| 3   | (PUMA) offset of its end, z          | -1  | 1   | ``delta_i,z = a * max_offset_position``  | m    |

**The joint action's command.** The path speed is ``speed = min(speed_0,
speed_1)`` (``speed_rule="min"``, the default: the bar goes no faster than
the more cautious robot wants) or their mean (``speed_rule="mean"``); as in
the single-agent environments it is the ceiling of ``f_AR``, approached at
the integrator's rate, and ``sdot = f_AR sdot_max`` (eqs. 42-44). The
reference of each end is the end of the reference bar, ``p_0,ref
= m_ref - (L/2) u_ref`` and ``p_1,ref = m_ref + (L/2) u_ref``, with ``m_ref``
the midpoint entries of ``v_ref(s)``, ``u_ref`` the bar direction it implies
(planar: ``(cos theta_ref, sin theta_ref)``; PUMA: the tool axis ``w`` of the
rotation ``R_ref`` of its RPY angles) and ``L = L_bar``. Agent ``i`` moves its
end reference by ``delta_i``; the offset of the coordination vector is that
of the bar through the two moved ends (:func:`coordination_offset`), with
``Delta = delta_1 - delta_0`` and ``s`` the path parameter at the start of the
step (held over the step):

* midpoint: ``(delta_0 + delta_1) / 2`` (exact);
* planar bar angle: ``atan2(n . Delta, L + u . Delta)`` with ``u = u_ref``,
  ``n = (-sin theta_ref, cos theta_ref)`` the bar normal; linearised
  ``n . Delta / L`` (the difference projected on the bar normal over the bar
  length);
* PUMA orientation: the RPY change ``wrap(rpy(R_D R_ref) - rpy(R_ref))`` of
  the smallest rotation ``R_D`` that turns ``w`` to ``L w + Delta``: angle
  ``atan2(|w x Delta|, L + w . Delta)`` about ``w x Delta``; linearised
  ``E(rpy_ref)^-1 (w x Delta) / L`` (``E`` of
  :func:`~tpsm_envs.kinematics.rotations.rpy_rate_matrix`). The roll of the
  bar about its own axis is not commanded (it stays at the reference).

The component of ``Delta`` along the bar would stretch it: the rigid bar
(level 1) does not allow that, so it only enters the angle's denominator.
With offsets of at most ``max_offset_position = 0.1`` m the bar turns by at
most 0.29 rad (planar, ``L = 1`` m) or 0.62 rad (PUMA, ``L = 0.6`` m); level
1 keeps the bar angle / tilt within its limit whatever the set point.

## Observation Spaces

Per agent ``Box(low, high, (N,), float32)``, ``N = 34`` (planar) or ``54``
(PUMA), the same space for both agents; every entry bounded (values are
clipped to the bounds). Its own joints, the error of its own end to its end
of the path, and the shared bar, path, tracking, level-1 and obstacle
entries of the single-agent observation. ``env.observation_names(agent)``
names them.

Planar (``q_own = q1-q3`` for ``robot_0``, ``q4-q6`` for ``robot_1``):

| Num   | Observation                                                     | Min  | Max | Unit  |
|-------|-----------------------------------------------------------------|------|-----|-------|
| 0-2   | ``sin(q_j)`` of its own joints                                  | -1   | 1   | -     |
| 3-5   | ``cos(q_j)`` of its own joints                                  | -1   | 1   | -     |
| 6-8   | its joint speeds ``qdot_j`` (clipped)                           | -20  | 20  | rad/s |
| 9-10  | its end error ``p_i,ref(s) - p_i``, x, y (clipped)              | -1   | 1   | m     |
| 11    | path progress ``s / s_end``                                     | 0    | 1   | -     |
| 12    | path speed over the step ``sdot / sdot_max``                    | 0    | 1   | -     |
| 13    | auto-regulation factor ``f_AR`` (eq. 43)                        | 0    | 1   | -     |
| 14-15 | tracking error ``e = v_ref(s) - v`` of the bar midpoint x, y    | -1   | 1   | m     |
| 16    | tracking error of the bar angle theta                           | -0.5 | 0.5 | rad   |
| 17-18 | error rate ``edot`` of x, y                                     | -5   | 5   | m/s   |
| 19    | error rate of theta                                             | -5   | 5   | rad/s |
| 20    | level-1 margin ``phi`` of the bar length (equality, eq. 50)     | -1   | 1   | m^2   |
| 21-26 | ``phi`` of the x limit of link ends 1-6 (eq. 51)                | -1   | 1   | m     |
| 27-32 | ``phi`` of the y limit of link ends 1-6 (eq. 52)                | -1   | 1   | m     |
| 33    | ``phi`` of the bar-angle limit (eq. 53)                         | -1   | 1   | rad   |

PUMA (``q_own = q1-q6`` for ``robot_0`` = robot A, ``q7-q12`` for ``robot_1``):

| Num   | Observation                                                 | Min | Max | Unit  |
|-------|-------------------------------------------------------------|-----|-----|-------|
| 0-5   | ``sin(q_j)`` of its own joints                              | -1  | 1   | -     |
| 6-11  | ``cos(q_j)`` of its own joints                              | -1  | 1   | -     |
| 12-17 | its joint speeds ``qdot_j`` (clipped)                       | -10 | 10  | rad/s |
| 18-20 | its end error ``p_i,ref(s) - p_i``, x, y, z (clipped)       | -1  | 1   | m     |
| 21    | path progress ``s / s_end``                                 | 0   | 1   | -     |
| 22    | path speed over the step ``sdot / sdot_max``                | 0   | 1   | -     |
| 23    | auto-regulation factor ``f_AR`` (eq. 43)                    | 0   | 1   | -     |
| 24-26 | tracking error ``e = v_ref(s) - v``, bar midpoint x, y, z   | -1  | 1   | m     |
| 27-29 | tracking error of the bar RPY angles alpha, beta, gamma     | -pi | pi  | rad   |
| 30-32 | error rate ``edot`` of x, y, z                              | -5  | 5   | m/s   |
| 33-35 | error rate of alpha, beta, gamma                            | -5  | 5   | rad/s |
| 36    | level-1 margin ``phi`` of the bar length (equality, eq. 58) | -1  | 1   | m^2   |
| 37-38 | ``phi`` of the bar-axis rows u, v (equalities, eqs. 59-60)  | -1  | 1   | m     |
| 39-41 | ``phi`` of the orientation rows (equalities, eqs. 61-63)    | -1  | 1   | rad   |
| 42-48 | ``phi`` of the collision rows of points P1-P7 (eq. 67)      | -1  | 1   | m     |
| 49    | ``phi`` of the bar-tilt limit (eq. 68)                      | -1  | 1   | rad   |
| 50-52 | obstacle centre x, y, z (clipped)                           | -3  | 3   | m     |
| 53    | obstacle radius ``R_so`` (clipped)                          | 0   | 2   | m     |

The end error is the agent's share of the tracking error: ``p_i,ref(s)`` is
its end of the path's bar (above, without the offsets) and ``p_i`` its end of
the bar that the coordination vector ``v = v_ref(s) - e`` describes at the
end of the step (``m -+ (L/2) u`` of ``v``), so that ``e_end,i = e_m -+ (L/2)
(u_ref - u)``. That is the tool (planar ``p3`` / ``p6``; PUMA robot A's)
exactly, or within half the rigid bar's length error (PUMA robot B's tool
within the rigid-body band). The tracking errors are to the path, not to the
offset set point. ``phi = sigma + K_1 dsigma/dt`` (eq. 24): an
inequality row is safe while ``phi <= 0``.

**Global state.** :meth:`~BarCarryParallelEnv.state` (space ``state_space``,
``Box``, float32, finite bounds, names ``env.state_names``) is the
single-agent observation of the scenario (41 entries planar, 69 PUMA, as in
its manual: both robots' joints first) followed by the end errors of
``robot_0`` and then ``robot_1`` (``2 d`` entries, [m], clipped to [-1, 1]):
45 (planar) or 75 (PUMA) entries. Every agent observation is a selection of
its entries.

## Rewards

Each agent's reward is the team reward plus its own share:

``reward_i = team + own_i``

* ``team`` is the single-agent reward of the step, the same for both agents:
  ``progress + tracking + intervention + time`` with ``progress =
  progress_weight * ds / s_end``, ``tracking = -tracking_weight * (e^T W_2 e)
  * dt``, ``intervention = -intervention_weight * f_int * dt`` and ``time =
  -time_weight * dt`` (see the single-agent manuals);
* ``own_i = -own_tracking_weight * |p_i,ref(s) - p_i|^2 * dt``: the squared
  error of its own end to its end of the path (with the default 5, the two
  ends' terms together weigh a pure midpoint error as the team's tracking
  term does).

``info[agent]["reward_terms"]`` holds ``{"team", "own"}`` (they add up to the
agent's reward) and ``info[agent]["team_reward_terms"]`` the four team terms
(they add up to ``team``). ``reset``'s infos have the same keys as a step's (terms
and cost 0, the neutral command, no end offset).

## Cost

One shield for both robots, so one cost: ``info[agent]["cost"]`` is the
single-agent cost of the step, the same for both agents (not split):
``intervention + violation`` in [0, 2], terms in ``info[agent]["cost_terms"]``
(``intervention``: fraction of the step's ticks with an active level-1
inequality; ``violation``: 1 when a level-1 row went beyond the chattering
band, ``info[agent]["shield"]["max_excess"] > 0``, or a safe stop latched).
``info[agent]["shield"]`` is the single-agent shield report (``active``,
``margins``, ``active_last``, ``phi``, ``max_excess``, ``intervention``,
``regulated``, ``f_ar``, ``f_ar_min``, ``max_sigma_ineq``,
``max_abs_sigma_eq``, ``abort``, ``reason``, ``stop_rows``, ``amplitude``). ``info[agent]`` also has ``t``,
``s``, ``progress``, ``tracking_error``, ``ticks``, ``is_success``,
``end_error`` (its own, unclipped, (d,) [m]), ``end_offset`` (its own
``delta_i`` [m]) and ``command`` (``speed`` and the coordination ``offset``,
(k,) [m]/[rad], applied in the step). The bar-angle limit of eq. (53) is the
single-agent environments' smooth pair (:class:`~tpsm_envs.supervisor.AbsoluteLimit`),
so a bar angle crossing zero fast does not make phi jump.

## Starting State

The single-agent environment's (the paper's start, or ``initial_error``; a
random disturbance with ``disturbance_amplitude > 0``, seeded by
``reset(seed=...)``).

## Episode End

All agents end together; ``agents`` is then empty until the next reset.

### Termination
1. Success: the path parameter reaches ``s_end`` (``info[agent]["is_success"]``).
2. Safe stop: the supervisor could not meet level 1 and braked
   (``info[agent]["shield"]["abort"]``, with ``reason``).

### Truncation
After ``max_cycles`` steps (default 1000: 20 s at the default ``control_dt``).

## Arguments

``parallel_env(**kwargs)``, ``env(**kwargs)`` (AEC), ``raw_env(**kwargs)``.
The single-agent variation arguments marked * may also be given per episode
as ``reset(options={...})``; option keys the scenario does not know are
ignored with a warning (PettingZoo's API tests pass ``{"options": 1}``).

| Parameter                 | Default    | Description                                                  |
|---------------------------|------------|--------------------------------------------------------------|
| `scenario`                | `"planar"` | `"planar"` (Section 7) or `"puma"` (Section 8)               |
| `max_cycles`              | `1000`     | steps before truncation                                      |
| `speed_rule`              | `"min"`    | how the speed votes combine: `"min"` or `"mean"`             |
| `max_offset_position`     | `0.1`      | end offset at action 1 [m], at most 10                       |
| `own_tracking_weight`     | `5.0`      | weight of an agent's own end error [1/(m^2 s)]               |
| `control_dt`              | `0.02`     | agent period [s], a multiple of Ts                           |
| `autoregulation`          | `True`     | the speed auto-regulation of Section 5.7                     |
| `initial_error` *         | `None`     | ``e(0)`` (k,); None: the paper's start                       |
| `disturbance_amplitude` * | `0.0`      | random ``d_c`` amplitude [rad/s^2]                           |
| `obstacle_center` *       | paper's    | PUMA only: sphere centre [m]                                 |
| `obstacle_radius` *       | `0.25`     | PUMA only: sphere radius [m]                                 |
| `progress_weight`, `tracking_weight`, `intervention_weight`, `time_weight` | as single-agent | team reward weights |
| `backend`                 | `"auto"`   | engine: `"auto"`, `"fast"` or `"reference"`                  |
| `render_mode`             | `None`     | `"rgb_array"` or `"human"`                                   |
| `width`, `height`         | 640, 480   | frame size [pixel]                                           |
| `scenario_overrides`      | `None`     | other fields of the scenario's parameters                    |

## Version History

* v0: Initial version.
"""

from __future__ import annotations

import inspect
import warnings
from collections.abc import Mapping, Sequence
from typing import Any, cast

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray
from pettingzoo import ParallelEnv
from pettingzoo.utils.conversions import parallel_to_aec
from pettingzoo.utils.wrappers import BaseWrapper

from tpsm_envs._checks import integer_at_least
from tpsm_envs.envs.base import BarCarryEnv, validate_action
from tpsm_envs.errors import ActionError, ConfigurationError
from tpsm_envs.kinematics.rotations import matrix_from_rpy, rpy_from_matrix, skew, wrap_angle
from tpsm_envs.scenarios.base import check_nonnegative, check_positive

__all__ = [
    "AGENTS",
    "SCENARIOS",
    "SPEED_RULES",
    "BarCarryParallelEnv",
    "bar_direction",
    "coordination_offset",
    "end_references",
    "env",
    "parallel_env",
    "raw_env",
]

#: The agents, one per robot.
AGENTS = ("robot_0", "robot_1")
#: The scenarios (the paper's Sections 7 and 8).
SCENARIOS = ("planar", "puma")
#: How the agents' speed votes combine into the path speed.
SPEED_RULES = ("min", "mean")
#: Position entries of a bar end (and of the coordination vector) per scenario.
POSITION_DIM = {"planar": 2, "puma": 3}
#: Bound of the end-error observations [m].
END_ERROR_LIMIT = 1.0
#: Single-agent arguments the multi-agent environment sets itself.
_FIXED = ("action_mode", "max_offset_angle")


def _env_class(scenario: str) -> type[BarCarryEnv]:
    if scenario == "planar":
        from tpsm_envs.envs.planar_bar_carry_v0 import PlanarBarCarryEnv

        return PlanarBarCarryEnv
    from tpsm_envs.envs.puma_bar_carry_v0 import PumaBarCarryEnv

    return PumaBarCarryEnv


# ------------------------------------------------------------------ the map
def bar_direction(scenario: str, v: NDArray[np.float64]) -> NDArray[np.float64]:
    """Unit vector along the bar, from ``robot_0``'s end to ``robot_1``'s, for a coordination vector.

    Args:
        scenario: ``"planar"`` or ``"puma"``.
        v: Coordination vector, shape (3,) planar ``(x, y, theta)`` or (6,)
            PUMA ``(x, y, z, alpha, beta, gamma)``, [m] / [rad].

    Returns:
        Shape (2,) planar ``(cos theta, sin theta)``; (3,) PUMA: the Z column
        (tool axis ``w``) of ``Rz(alpha) Ry(beta) Rx(gamma)``.
    """
    if scenario == "planar":
        return np.array([np.cos(v[2]), np.sin(v[2])])
    return matrix_from_rpy(v[3:6])[:, 2]


def end_references(scenario: str, v: NDArray[np.float64], length: float) -> NDArray[np.float64]:
    """The two bar ends of a coordination vector: ``m -+ (L/2) u``.

    Args:
        scenario: ``"planar"`` or ``"puma"``.
        v: Coordination vector (k,), [m] / [rad].
        length: Bar length ``L`` [m].

    Returns:
        Shape (2, d): row 0 the end of ``robot_0``, row 1 that of ``robot_1`` [m].
    """
    d = POSITION_DIM[scenario]
    mid = np.asarray(v[:d], dtype=float)
    half = 0.5 * length * bar_direction(scenario, v)
    return np.vstack([mid - half, mid + half])


def coordination_offset(
    scenario: str, v_ref: NDArray[np.float64], delta_0: NDArray[np.float64], delta_1: NDArray[np.float64], length: float
) -> NDArray[np.float64]:
    """Offset of the coordination vector that moves the reference bar's ends by ``delta_0``, ``delta_1``.

    The midpoint moves by ``(delta_0 + delta_1) / 2``; the bar direction
    turns from ``u`` (of ``v_ref``) to that of ``L u + Delta``, ``Delta =
    delta_1 - delta_0``, by the smallest rotation (planar: the angle
    ``atan2(n . Delta, L + u . Delta)``; PUMA: the RPY change of the rotation
    by ``atan2(|u x Delta|, L + u . Delta)`` about ``u x Delta``). See the
    module docstring for the linearisation.

    Args:
        scenario: ``"planar"`` or ``"puma"``.
        v_ref: The reference coordination vector (k,), [m] / [rad].
        delta_0, delta_1: End offsets of ``robot_0`` and ``robot_1``, shape (d,), [m].
        length: Bar length ``L`` [m].

    Returns:
        Shape (k,): midpoint offset [m], then the angle offsets [rad]
        (zero, exactly, when ``delta_0 == delta_1``).
    """
    d0 = np.asarray(delta_0, dtype=float)
    d1 = np.asarray(delta_1, dtype=float)
    diff = d1 - d0
    mid = 0.5 * (d0 + d1)
    u = bar_direction(scenario, v_ref)
    along = length + float(u @ diff)
    if scenario == "planar":
        normal = float(u[0] * diff[1] - u[1] * diff[0])  # n . Delta with n = (-sin, cos)
        angles = np.array([np.arctan2(normal, along)])
    else:
        axis = np.cross(u, diff)
        sin_norm = float(np.linalg.norm(axis))
        if sin_norm == 0.0:
            angles = np.zeros(3)
        else:
            angle = np.arctan2(sin_norm, along)
            kx = skew(axis / sin_norm)
            turn = np.eye(3) + np.sin(angle) * kx + (1.0 - np.cos(angle)) * (kx @ kx)  # Rodrigues
            rot = matrix_from_rpy(v_ref[3:6])
            angles = wrap_angle(rpy_from_matrix(turn @ rot) - rpy_from_matrix(rot))
    return np.concatenate([mid, angles]) + 0.0  # + 0.0: no signed zeros


# -------------------------------------------------------------- environment
class BarCarryParallelEnv(ParallelEnv):
    """Two robots carrying a bar, one agent each, one shield (see the module docstring for the manual).

    Args:
        scenario: ``"planar"`` or ``"puma"``.
        max_cycles: Steps before truncation.
        speed_rule: ``"min"`` or ``"mean"`` of the two speed votes.
        max_offset_position: End offset at action 1 [m].
        own_tracking_weight: Weight of an agent's own end error [1/(m^2 s)].
        render_mode: ``None``, ``"rgb_array"`` or ``"human"``.
        **kwargs: Arguments of the single-agent environment of the scenario
            (``control_dt``, ``backend``, ``initial_error``, reward weights...;
            not ``action_mode`` or ``max_offset_angle``, which are fixed).

    Raises:
        ConfigurationError: An invalid argument (a ``ValueError``).
    """

    metadata = {
        "name": "bar_carry_v0",
        "render_modes": ["human", "rgb_array"],
        "render_fps": 50,
        "is_parallelizable": True,
    }

    def __init__(
        self,
        scenario: str = "planar",
        *,
        max_cycles: int = 1000,
        speed_rule: str = "min",
        max_offset_position: float = 0.1,
        own_tracking_weight: float = 5.0,
        render_mode: str | None = None,
        **kwargs: Any,
    ) -> None:
        if scenario not in SCENARIOS:
            raise ConfigurationError("scenario", f"must be one of {SCENARIOS}, got {scenario!r}")
        if speed_rule not in SPEED_RULES:
            raise ConfigurationError("speed_rule", f"must be one of {SPEED_RULES}, got {speed_rule!r}")
        integer_at_least("max_cycles", max_cycles, 1, "steps")
        fixed = [name for name in _FIXED if name in kwargs]
        if fixed:
            raise ConfigurationError(
                fixed[0], "is set by the multi-agent environment (each agent offsets its own end instead)"
            )
        inner_class = _env_class(scenario)
        passed_on = set(inspect.signature(inner_class.__init__).parameters) | set(inner_class.variation_defaults)
        passed_on -= {"self", "variation", *_FIXED, "max_offset_position", "render_mode"}  # set here
        unknown = sorted(set(kwargs) - passed_on)
        if unknown:
            own = set(inspect.signature(type(self).__init__).parameters) - {"self", "kwargs"}
            raise ConfigurationError(unknown[0], f"unknown argument of bar_carry_v0; known: {sorted(own | passed_on)}")
        self.scenario_name = scenario
        self.max_cycles = int(max_cycles)
        self.speed_rule = speed_rule
        self.own_tracking_weight = check_nonnegative("own_tracking_weight", own_tracking_weight)
        self.max_offset_position = check_positive("max_offset_position", max_offset_position)
        # max_offset_angle = pi: every wrapped angle offset is an action in [-1, 1] (never clipped).
        self._env = inner_class(
            action_mode="speed+reference",
            max_offset_position=self.max_offset_position,
            max_offset_angle=np.pi,
            render_mode=render_mode,
            **kwargs,
        )
        inner = self._env
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": inner.metadata["render_fps"]}
        self.possible_agents = list(AGENTS)
        self.agents: list[str] = []
        self._d = d = POSITION_DIM[scenario]
        self._length = float(inner.scenario.params.L_bar)
        self._ts = float(inner.scenario.sample_time)
        self._build_spaces()
        self._state: NDArray[np.float32] | None = None
        self._cycles = 0
        self._end_error = np.zeros((2, d))

    # --------------------------------------------------------------- spaces
    def _build_spaces(self) -> None:
        inner = self._env
        d, n = self._d, inner.n
        nr = n // 2
        base = cast(spaces.Box, inner.observation_space)
        lim = np.full(2 * d, END_ERROR_LIMIT, dtype=np.float32)
        self.state_space = spaces.Box(
            np.concatenate([base.low, -lim]), np.concatenate([base.high, lim]), dtype=np.float32
        )
        axes = "xyz"[:d]
        self.state_names: tuple[str, ...] = (
            *inner.observation_names,
            *(f"{agent}.e_end_{x}" for agent in AGENTS for x in axes),
        )
        n_inner = base.shape[0]
        shared = np.arange(3 * n, n_inner)  # path, errors, phi, obstacle
        self._index: dict[str, NDArray[np.intp]] = {}
        self._obs_spaces: dict[str, spaces.Box] = {}
        self._obs_names: dict[str, tuple[str, ...]] = {}
        self._act_spaces: dict[str, spaces.Box] = {
            agent: spaces.Box(-1.0, 1.0, (1 + d,), dtype=np.float32) for agent in AGENTS
        }
        for i, agent in enumerate(AGENTS):
            own = np.arange(i * nr, (i + 1) * nr)
            idx = np.concatenate([own, n + own, 2 * n + own, n_inner + i * d + np.arange(d), shared])
            self._index[agent] = idx
            self._obs_spaces[agent] = spaces.Box(
                self.state_space.low[idx], self.state_space.high[idx], dtype=np.float32
            )
            names = [self.state_names[j] for j in idx]
            names[3 * nr : 3 * nr + d] = [f"e_end_{x}" for x in axes]
            self._obs_names[agent] = tuple(names)
        # PettingZoo's ParallelEnv attributes, for code that reads them instead of calling
        # observation_space(agent) / action_space(agent): the same space objects.
        self.observation_spaces: dict[str, spaces.Box] = self._obs_spaces
        self.action_spaces: dict[str, spaces.Box] = self._act_spaces

    def _check_agent(self, agent: str) -> None:
        if agent not in self._index:
            raise ConfigurationError("agent", f"unknown agent {agent!r}; the agents are {list(AGENTS)}")

    # The spaces are built once per instance in __init__ (PettingZoo: one space object per
    # agent). Not functools.lru_cache: a cache on the method would keep every instance alive.
    def observation_space(self, agent: str) -> spaces.Box:
        """The agent's observation space (the same object at every call)."""
        self._check_agent(agent)
        return self._obs_spaces[agent]

    def action_space(self, agent: str) -> spaces.Box:
        """The agent's action space ``Box(-1, 1, (1 + d,), float32)`` (the same object at every call)."""
        self._check_agent(agent)
        return self._act_spaces[agent]

    def observation_names(self, agent: str) -> tuple[str, ...]:
        """Name of every entry of the agent's observation."""
        self._check_agent(agent)
        return self._obs_names[agent]

    # -------------------------------------------------------------- actions
    def check_action(self, agent: str, action: Any) -> NDArray[np.float64]:
        """A validated copy of one agent's action, shape (1 + d,), float64, clipped to [-1, 1].

        Raises:
            ActionError: Unknown agent, or a malformed action (NaN, inf, shape, dtype).
        """
        if agent not in self._index:
            raise ActionError(f"actions: unknown agent {agent!r}; the agents are {list(AGENTS)}")
        return validate_action(action, 1 + self._d, what=f"action of agent {agent!r}")

    def _joint_command(
        self, actions: Any
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], dict[str, NDArray[np.float64]]]:
        """The single-agent action of a joint action, the coordination offset (k,) and each end offset (d,) [m]."""
        if not isinstance(actions, Mapping):
            raise ActionError(f"actions must be a dict {{agent: action}}, got {type(actions).__name__}")
        for agent in actions:
            if agent not in self._index:
                raise ActionError(f"actions: unknown agent {agent!r}; the agents are {list(AGENTS)}")
        missing = [agent for agent in self.agents if agent not in actions]
        if missing:
            raise ActionError(f"actions: no action for agent {missing[0]!r} (every live agent acts at every step)")
        a0, a1 = (self.check_action(agent, actions[agent]) for agent in AGENTS)
        speed = min(a0[0], a1[0]) if self.speed_rule == "min" else 0.5 * (a0[0] + a1[0])
        delta_0 = a0[1:] * self.max_offset_position
        delta_1 = a1[1:] * self.max_offset_position
        inner = self._env
        v_ref = np.asarray(inner.scenario.supervisor.tracking.path(inner.engine.s), dtype=float)
        d = self._d
        offset = coordination_offset(self.scenario_name, v_ref, delta_0, delta_1, self._length)
        # Midpoint in action units (both ends share the scale), exact; angles over the scale pi.
        action = np.concatenate([[speed], 0.5 * (a0[1:] + a1[1:]), offset[d:] / np.pi]) + 0.0
        return action, offset, {AGENTS[0]: delta_0, AGENTS[1]: delta_1}

    # ---------------------------------------------------------- observations
    def _end_errors(self, s: float, e: NDArray[np.float64]) -> NDArray[np.float64]:
        """``p_i,ref(s) - p_i`` of both agents, shape (2, d) [m], from the path error ``e`` (k,).

        ``p_i`` is the agent's end of the bar the coordination vector ``v =
        v_ref(s) - e`` describes (midpoint and direction, length ``L``).
        """
        v_ref = np.asarray(self._env.scenario.supervisor.tracking.path(s), dtype=float)
        name, length = self.scenario_name, self._length
        err = end_references(name, v_ref, length) - end_references(name, v_ref - e, length)
        return np.nan_to_num(err, nan=0.0, posinf=0.0, neginf=0.0)

    def _observe(self, inner_obs: NDArray[np.float32], info: dict[str, Any]) -> dict[str, NDArray[np.float32]]:
        self._end_error = self._end_errors(info["s"], info["tracking_error"])
        ends = np.clip(self._end_error.ravel(), -END_ERROR_LIMIT, END_ERROR_LIMIT)
        self._state = np.concatenate([inner_obs, ends.astype(np.float32)])
        return {agent: self._state[self._index[agent]] for agent in self.agents}

    # ----------------------------------------------------------------- API
    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start an episode.

        Args:
            seed: Seed of the random disturbance (when ``disturbance_amplitude > 0``).
            options: Variation of this episode (the single-agent reset options);
                keys the scenario does not know are ignored with a warning.

        Returns:
            ``(observations, infos)``, dicts keyed by agent.
        """
        if options is not None:
            if not isinstance(options, Mapping):
                raise ConfigurationError("options", f"must be a dict or None, got {type(options).__name__}")
            known = {"initial_error", "disturbance_amplitude", *type(self._env).variation_defaults}
            unknown = sorted(set(options) - known)
            if unknown:
                warnings.warn(f"bar_carry_v0: ignoring reset options {unknown} (known: {sorted(known)})", stacklevel=2)
            options = {key: value for key, value in options.items() if key in known}
        obs, info = self._env.reset(seed=seed, options=options)
        self.agents = self.possible_agents[:]
        self._cycles = 0
        observations = self._observe(obs, info)
        # A step's keys, all zero: nothing has run yet, and the command is the neutral one.
        offsets = {agent: np.zeros(self._d) for agent in AGENTS}
        command = {"speed": 1.0, "offset": np.zeros(self._env.k)}
        return observations, self._agent_infos(info, 0.0, (0.0, 0.0), offsets, command)

    def step(self, actions: dict[str, Any]):
        """Run the supervisor for ``control_dt`` with the command the joint action sets.

        Args:
            actions: ``{agent: action}`` for every live agent.

        Returns:
            ``(observations, rewards, terminations, truncations, infos)``, dicts keyed by agent.

        Raises:
            ActionError: Not a dict, an unknown or missing agent, a malformed action.
            gymnasium.error.ResetNeeded: Called before :meth:`reset` or after the episode ended.
        """
        if not self.agents:
            raise gym.error.ResetNeeded("call reset() before step() (the episode has ended or not started)")
        action, offset, offsets = self._joint_command(actions)
        obs, team, terminated, _, info = self._env.step(action)
        self._cycles += 1
        truncated = not terminated and self._cycles >= self.max_cycles
        observations = self._observe(obs, info)
        dt = info["ticks"] * self._ts
        command = {"speed": float(action[0] + 1.0) / 2.0, "offset": offset}
        owns = [-self.own_tracking_weight * float(e @ e) * dt for e in self._end_error]
        rewards = {agent: team + own for agent, own in zip(AGENTS, owns, strict=True)}
        infos = self._agent_infos(info, team, owns, offsets, command)
        terminations = dict.fromkeys(AGENTS, bool(terminated))
        truncations = dict.fromkeys(AGENTS, bool(truncated))
        if terminated or truncated:
            self.agents = []
        return observations, rewards, terminations, truncations, infos

    def _agent_infos(
        self,
        info: dict[str, Any],
        team: float,
        owns: Sequence[float],
        offsets: dict[str, NDArray[np.float64]],
        command: dict[str, Any],
    ) -> dict[str, dict[str, Any]]:
        """Each agent's info: the single-agent ``info`` (its reward terms as ``team_reward_terms``), the
        ``{"team", "own"}`` reward terms, the agent's end error and end offset, and the joint command."""
        team_terms = info.pop("reward_terms")
        return {
            agent: {
                **_fresh(info),
                "reward_terms": {"team": team, "own": own},
                "team_reward_terms": dict(team_terms),
                "end_error": self._end_error[i].copy(),
                "end_offset": offsets[agent],
                "command": _fresh(command),
            }
            for i, (agent, own) in enumerate(zip(AGENTS, owns, strict=True))
        }

    def state(self) -> NDArray[np.float32]:
        """The global state (see ``state_space`` and ``state_names``), a new float32 array.

        Raises:
            gymnasium.error.ResetNeeded: Called before :meth:`reset`.
        """
        if self._state is None:
            raise gym.error.ResetNeeded("call reset() before state()")
        return self._state.copy()

    def render(self):
        """The scene, as the single-agent environments draw it: uint8 (height, width, 3) or None."""
        return self._env.render()

    def close(self) -> None:
        """Release the figure (the environment can still be used)."""
        self._env.close()

    @property
    def single_agent_env(self) -> BarCarryEnv:
        """The composed single-agent environment (its engine, scenario and names)."""
        return self._env


def _fresh(value: Any) -> Any:
    """A copy of nested dicts and arrays (each agent's info is its own)."""
    if isinstance(value, dict):
        return {key: _fresh(item) for key, item in value.items()}
    if isinstance(value, np.ndarray):
        return value.copy()
    return value


# ------------------------------------------------------------ AEC wrapper
class AgentActionChecker(BaseWrapper):
    """Checks each agent's action when it is given (AEC form), not when the cycle completes.

    :func:`pettingzoo.utils.parallel_to_aec` buffers the actions until the
    last agent of the cycle acts; this wrapper raises the
    :class:`~tpsm_envs.errors.ActionError` at the step of the agent that
    gave the bad action, which then still has to act. Stepping before
    :meth:`reset` or after every agent is done raises
    :class:`gymnasium.error.ResetNeeded`, as the parallel form does.
    """

    def step(self, action: Any) -> None:
        agent = getattr(self, "agent_selection", None) if getattr(self, "agents", None) else None  # None: no reset yet
        if agent is None:
            raise gym.error.ResetNeeded("call reset() before step() (the episode has ended or not started)")
        if self.terminations[agent] or self.truncations[agent]:
            if action is not None:
                raise ActionError(f"agent {agent!r} is done: its action must be None, got {action!r}")
        else:
            self.unwrapped.check_action(agent, action)
        super().step(action)


# -------------------------------------------------------------- factories
def parallel_env(scenario: str = "planar", **kwargs: Any) -> BarCarryParallelEnv:
    """The parallel environment (see the module docstring for the arguments)."""
    return BarCarryParallelEnv(scenario, **kwargs)


def raw_env(scenario: str = "planar", **kwargs: Any):
    """The AEC form, as :func:`pettingzoo.utils.parallel_to_aec` converts the parallel environment."""
    return parallel_to_aec(parallel_env(scenario, **kwargs))


def env(scenario: str = "planar", **kwargs: Any):
    """The AEC form with each action checked when it is given (:class:`AgentActionChecker`)."""
    return AgentActionChecker(raw_env(scenario, **kwargs))
