"""``tpsm_envs/PumaBarCarry-v0``: two PUMA-762 robots carrying a bar past a sphere (paper, Section 8)."""

from __future__ import annotations

import dataclasses
from typing import Any, cast

import numpy as np
from numpy.typing import NDArray

from tpsm_envs.envs.base import BarCarryEnv
from tpsm_envs.scenarios.base import check_positive, check_vector
from tpsm_envs.scenarios.puma_bar import PumaBarParams

__all__ = ["PumaBarCarryEnv"]

_FIELDS = {f.name: f for f in dataclasses.fields(PumaBarParams)}
#: The paper's sphere (Section 8.3 ii) [m].
PAPER_OBSTACLE_CENTER = cast(tuple[float, float, float], _FIELDS["obstacle_center"].default)
PAPER_OBSTACLE_RADIUS = cast(float, _FIELDS["R_so"].default)

#: Bounds of the obstacle observations [m].
OBSTACLE_POSITION_LIMIT = 3.0
OBSTACLE_RADIUS_LIMIT = 2.0


class PumaBarCarryEnv(BarCarryEnv):
    r"""
    ## Description

    Two 6R PUMA-762 robots, their bases 2 m apart and facing each other, carry
    a rigid bar (0.6 x 0.08 x 0.04 m) whose midpoint and orientation must
    follow the straight line of eq. (70) while a sphere obstacle (radius
    0.25 m at (0, 0.95, 0.2) m) lies in the way (Section 8 of Gracia, Sala
    and Garelli, "Robot Coordination Using Task-Priority and Sliding-Mode
    Techniques").

    The paper's coordination supervisor is a **safety shield** here: every
    environment step runs it for ``control_dt / Ts`` ticks (Ts = 0.2 ms; 100
    ticks at the default ``control_dt = 0.02`` s). Its level 1 (the six
    rigid-body equalities of the bar, eqs. 58-63; collision avoidance of seven
    characteristic points on the bar axis with the sphere plus a 0.1 m margin,
    eq. 67; the bar tilt ``<= 0.5 rad``, eq. 68; and, added by this
    environment, ``|qdot_j| <= 5 rad/s`` on every joint, see *Joint-speed
    limits* below) is enforced by sliding mode at every tick whatever the
    agent does; the agent never commands the joints.
    It only sets the speed of the path parameter and/or an offset of the
    level-2 set point ``v_ref(s)``; level 2 tracks that set point with eq. (39)
    and level 3 damps the remaining joint motion (eq. 40). The speed
    auto-regulation of Section 5.7 may slow the path down further (never speed
    it up).

    The all-neutral action (full speed, zero offset) reproduces the paper's
    controller: the episode is then the run of :func:`tpsm_envs.simulate` on the
    ``"puma"`` scenario, step by step.

    ## Action Space

    ``Box(-1, 1, (dim,), float32)``; out-of-range values are clipped to
    [-1, 1]; NaN, inf, a wrong shape or a non-numeric dtype raise
    :class:`~tpsm_envs.errors.ActionError` (a ``ValueError``) and leave the
    state untouched. float64 (or integer) input is accepted. The layout depends
    on ``action_mode`` (the speed first, then the offsets; ``j = 1`` with the
    speed entry, ``j = 0`` without):

    | Num      | Action                                    | Min | Max | Maps to                     | Unit |
    |----------|-------------------------------------------|-----|-----|-----------------------------|------|
    | 0        | path speed (modes with speed)             | -1  | 1   | ``f_AR <= (a+1)/2``         | 1    |
    | j..j+2   | offsets of the midpoint reference x, y, z | -1  | 1   | ``a * max_offset_position`` | m    |
    | j+3..j+5 | offsets of the RPY reference              | -1  | 1   | ``a * max_offset_angle``    | rad  |

    ``"speed"`` has 1 entry, ``"reference"`` 6 (the path speed then stays at
    ``sdot_max``, left to the auto-regulation) and ``"speed+reference"`` 7. The
    neutral action is speed ``+1`` and zero offsets. Whatever the command,
    ``sdot = f_AR sdot_max`` (eq. 44): ``f_AR`` moves towards the commanded
    ``(a+1)/2`` at the integrator's rate ``1 / tau_AR`` (eq. 43, 0.05 s from 0
    to 1), and the auto-regulation may hold it lower, never higher.

    ## Observation Space

    ``Box(low, high, (69,), float32)``, every entry bounded (values are clipped
    to the bounds). Entries are sampled at the end of the step; the tracking
    error, its rate and phi are those the last supervisor tick computed.
    ``env.unwrapped.observation_names`` names them.

    | Num   | Observation                                                 | Min | Max | Unit  |
    |-------|-------------------------------------------------------------|-----|-----|-------|
    | 0-11  | ``sin(q_j)``, joints 1-6 of robot A then robot B            | -1  | 1   | -     |
    | 12-23 | ``cos(q_j)``                                                | -1  | 1   | -     |
    | 24-35 | joint speeds ``qdot_j`` (clipped)                           | -10 | 10  | rad/s |
    | 36    | path progress ``s / s_end``                                 | 0   | 1   | -     |
    | 37    | path speed over the step ``sdot / sdot_max``                | 0   | 1   | -     |
    | 38    | auto-regulation factor ``f_AR`` (eq. 43)                    | 0   | 1   | -     |
    | 39-41 | tracking error ``e = v_ref(s) - v``, bar midpoint x, y, z   | -1  | 1   | m     |
    | 42-44 | tracking error of the bar RPY angles alpha, beta, gamma     | -pi | pi  | rad   |
    | 45-47 | error rate ``edot`` of x, y, z                              | -5  | 5   | m/s   |
    | 48-50 | error rate of alpha, beta, gamma                            | -5  | 5   | rad/s |
    | 51    | level-1 margin ``phi`` of the bar length (equality, eq. 58) | -1  | 1   | m^2   |
    | 52-53 | ``phi`` of the bar-axis rows u, v (equalities, eqs. 59-60)  | -1  | 1   | m     |
    | 54-56 | ``phi`` of the orientation rows (equalities, eqs. 61-63)    | -1  | 1   | rad   |
    | 57-63 | ``phi`` of the collision rows of points P1-P7 (eq. 67)      | -1  | 1   | m     |
    | 64    | ``phi`` of the bar-tilt limit (eq. 68)                      | -1  | 1   | rad   |
    | 65-67 | obstacle centre x, y, z (clipped)                           | -3  | 3   | m     |
    | 68    | obstacle radius ``R_so`` (clipped)                          | 0   | 2   | m     |

    ``phi = sigma + K_1 dsigma/dt`` (eq. 24): an inequality row is safe while
    ``phi <= 0`` and the shield acts when it reaches 0; equality rows stay
    within the chattering band ``|phi| <= Ts u_1+ = 0.002``. The error is to
    the path itself, not to the offset set point.

    ## Rewards

    With ``dt`` the simulated time of the step (``control_dt``, less on the
    last step), ``ds`` the path advance, ``e`` the tracking error to the path at
    the end of the step, ``W_2 = diag(1, 1, 1, 0.1, 0.1, 0.1)`` and ``f_int``
    the fraction of the step's ticks in which a level-1 inequality was active:

    ``reward = progress + tracking + intervention + time``

    * ``progress = progress_weight * ds / s_end`` (100 for the whole path),
    * ``tracking = -tracking_weight * (e^T W_2 e) * dt``,
    * ``intervention = -intervention_weight * f_int * dt``,
    * ``time = -time_weight * dt``.

    ``info["reward_terms"]`` holds the four terms; they add up to the reward.

    ## Cost

    ``info["cost"] = intervention + violation`` (in [0, 2]), terms in
    ``info["cost_terms"]``: ``intervention`` is ``f_int`` above (how much the
    step relied on the shield); ``violation`` is 1 when a level-1 row went
    beyond the toleranced chattering band during the step
    (``info["shield"]["max_excess"] > 0``) or a safe stop latched, else 0. With
    the shield working and no disturbance, ``violation`` is 0; a disturbance
    (``disturbance_amplitude`` > 0) can push a row past the band by its own
    one-sample term (eq. 41 on the disturbed plant), which is reported as a
    violation: at ``disturbance_amplitude=2`` the neutral action's first step
    from ``reset(seed=20)`` exceeds it by 4e-6 (docs/reliability.md has the
    stress runs).

    ``info["shield"]`` reports what the shield did: ``active`` (names of the
    level-1 inequality rows active at some tick; the six rigid-body rows are
    always active), ``margins`` (their ``phi`` at the end), ``active_last``,
    ``phi`` (all rows, aligned with ``env.unwrapped.row_names``),
    ``max_excess``, ``intervention``, ``regulated`` (eq. 42 asked to slow
    down), ``f_ar``, ``f_ar_min``, ``max_sigma_ineq``, ``max_abs_sigma_eq``,
    ``abort``, ``reason``, ``stop_rows`` (on and after the step a safe stop
    latched, the names of the level-1 rows behind it, equalities included: the
    rows of the solve that missed level 1, those beyond the excursion limit, or
    the non-finite ones; else empty) and ``amplitude`` (the largest level-1 switching
    amplitude of the step in multiples of ``u_1+``: 1 is eq. (27) as written,
    more where a row's drift outran it and the ``max_amplitude`` ceiling raised
    it). ``info`` also has ``t``, ``s``, ``progress``,
    ``tracking_error`` (unclipped), ``ticks`` and ``is_success``; ``reset`` returns the
    same keys (reward and cost terms, ``cost`` and ``ticks`` 0).

    ## Starting State

    The paper's (Section 8.3 v): ``q_A(0) = (0.6226, -1.2196, 0.0976, -1.2689,
    -1.0176, 2.6065)`` rad and ``q_B(0) = (2.1998, -1.4427, 0.3852, 0.9771,
    -0.7893, -2.3775)`` rad at rest, ``e(0) = 0`` (within 3.5e-5, the rounding of
    that 4-decimal q(0)), ``s = 0`` and ``f_AR = 0``
    (the path starts at rest); it is deterministic. With ``initial_error`` the
    robots start at rest at the configuration near the paper's start
    (Gauss-Newton with minimum-norm steps from it) where ``e(0) =
    initial_error`` and the six rigid-body equalities hold exactly; it is
    checked against every level-1 row (an unreachable error raises a
    ``ValueError``). ``obstacle_center`` and ``obstacle_radius`` move or resize
    the sphere (the start must stay clear of it, else a ``ValueError``). With
    ``disturbance_amplitude > 0`` a bounded sinusoidal joint-acceleration
    disturbance ``d_c`` (eq. 5) with random frequencies (0.2-2 Hz) and phases,
    drawn from ``self.np_random``, acts in every episode.

    ## Episode End

    ### Termination
    1. Success: the path parameter reaches ``s_end = 10``
       (``info["is_success"]``).
    2. Safe stop: the supervisor could not meet level 1 and braked
       (Section 5.3.1; ``info["shield"]["abort"]``, with ``reason``).

    After a termination, ``step`` raises ``gymnasium.error.ResetNeeded``
    until the next ``reset`` (as the PettingZoo environment does).

    ### Truncation
    By the ``TimeLimit`` wrapper that ``gymnasium.make`` adds: 1000 steps (20 s
    of simulated time at the default ``control_dt``; pass
    ``max_episode_steps`` to ``gymnasium.make`` to change it).

    ## Arguments

    ``gymnasium.make("tpsm_envs/PumaBarCarry-v0", **kwargs)``; the variation
    arguments marked * may also be given per episode as
    ``reset(options={...})`` (unknown options raise a ``ValueError``).

    | Parameter                 | Default             | Description                                               |
    |---------------------------|---------------------|-----------------------------------------------------------|
    | `action_mode`             | `"speed+reference"` | `"speed"`, `"reference"` or `"speed+reference"`           |
    | `control_dt`              | `0.02`              | agent period [s], a multiple of Ts = 0.2 ms               |
    | `autoregulation`          | `True`              | the speed auto-regulation of Section 5.7                  |
    | `max_offset_position`     | `0.05`              | offset of x, y, z at action 1 [m], at most 10 (see below) |
    | `max_offset_angle`        | `0.05`              | offset of alpha, beta, gamma at action 1 [rad], <= pi     |
    | `initial_error` *         | `None`              | ``e(0)`` (6,) [m, rad], within 10 m, +-pi; None: paper's  |
    | `obstacle_center` *       | `(0.0, 0.95, 0.2)`  | sphere centre [m], entries within +-1e6                   |
    | `obstacle_radius` *       | `0.25`              | sphere radius ``R_so`` [m]                                |
    | `disturbance_amplitude` * | `0.0`               | random ``d_c`` amplitude [rad/s^2]; 0: none (the paper)   |
    | `progress_weight`         | `100.0`             | reward for the whole path                                 |
    | `tracking_weight`         | `10.0`              | weight of ``e^T W_2 e`` [1/(m^2 s)]                       |
    | `intervention_weight`     | `1.0`               | weight of the shield's intervention [1/s]                 |
    | `time_weight`             | `1.0`               | cost of time [1/s]                                        |
    | `backend`                 | `"auto"`            | `"auto"` (compiled if available), `"fast"`, `"reference"` |
    | `render_mode`             | `None`              | `"rgb_array"` or `"human"`                                |
    | `width`, `height`         | `640`, `480`        | frame size [pixel]                                        |
    | `scenario_overrides`      | `None`              | other ``PumaBarParams`` fields (``obstacle_velocity``...) |

    The fields an argument sets (``autoregulation``, ``disturbance``,
    ``obstacle_center``, ``R_so``) are refused in ``scenario_overrides``, with
    a message naming that argument.

    The default offsets are the range the shield was measured to hold level 1
    in: with 0.05 m / 0.05 rad and the joint-speed limits below, the 2,001
    stress episodes within eq. (20) (random, bang-bang and adversarial set
    points, varied spheres, bounded disturbances) had no step beyond the
    chattering band (without the limits, one had two). With 0.1 m / 0.1 rad, bang-bang set points
    (jumps of 0.2 m and 0.2 rad between vertices) drove the joints to 8-15 rad/s
    and the rigid-body rows' drift past ``u_1+`` (eq. 20) in ~5 % of the
    bang-bang episodes, which then stopped safely (docs/reliability.md).

    ### Joint-speed limits

    Level 1 also holds ``|qdot_j| <= qdot_max = 5 rad/s`` (24 inequality rows
    ``+-qdot_j - qdot_max <= 0``, the paper's constraints on the joint speed
    itself, eqs. 22-23; group ``joint_speed``, the last 24 of
    ``env.unwrapped.row_names``; not in the observation, which has the joint
    speeds already). The paper run's fastest joint reaches 3.74 rad/s, so the
    neutral action never meets the limit (the episode is the paper's run, bit
    for bit). It keeps hostile set points from driving the joints so fast that
    the rigid-body rows' drift passes ``u_1+`` (eq. 20): one bang-bang stress
    episode of 2,001 within eq. (20) did so without it, none with it
    (docs/reliability.md). ``scenario_overrides={"qdot_max": None}`` removes
    the limits; a number or 12 numbers replace them.

    ## Version History

    * v0: Initial version (level 1 with the joint-speed limits above).
    """

    scenario_name = "puma"
    qdot_limit = 10.0
    default_max_offset = (0.05, 0.05)
    default_qdot_max = 5.0
    error_limit = (1.0, np.pi)
    coordinate_names = ("x", "y", "z", "alpha", "beta", "gamma")
    variation_defaults = {"obstacle_center": PAPER_OBSTACLE_CENTER, "obstacle_radius": PAPER_OBSTACLE_RADIUS}
    variation_fields = {"obstacle_center": "obstacle_center", "R_so": "obstacle_radius"}

    def _validate_extra(self, name: str, value: Any) -> Any:
        if name == "obstacle_center":
            return check_vector(name, value, 3)
        if name == "obstacle_radius":
            return check_positive(name, value)
        return super()._validate_extra(name, value)

    def _scenario_changes(self, variation: dict[str, Any]) -> dict[str, Any]:
        return {"obstacle_center": variation["obstacle_center"], "R_so": variation["obstacle_radius"]}

    def _extra_bounds(self) -> tuple[NDArray[np.float64], NDArray[np.float64], tuple[str, ...]]:
        lim = OBSTACLE_POSITION_LIMIT
        low = np.array([-lim, -lim, -lim, 0.0])
        high = np.array([lim, lim, lim, OBSTACLE_RADIUS_LIMIT])
        return low, high, ("obstacle_x", "obstacle_y", "obstacle_z", "obstacle_radius")

    _params: PumaBarParams
    #: The parameters whose sphere :attr:`_obstacle` holds.
    _obstacle_of: PumaBarParams | None = None
    #: ``((x, vx), (y, vy), (z, vz), R_so)`` of the sphere [m, m/s], as Python floats.
    _obstacle: tuple[tuple[float, float], tuple[float, float], tuple[float, float], float]

    def _extra_observation(self, out: NDArray[np.float64], t: float) -> None:
        p = self._params
        if p is not self._obstacle_of:  # centre and velocity as Python floats, once per episode's parameters
            centre, velocity = (np.asarray(v).tolist() for v in (p.obstacle_center, p.obstacle_velocity))
            (cx, vx), (cy, vy), (cz, vz) = zip(centre, velocity, strict=True)
            self._obstacle, self._obstacle_of = ((cx, vx), (cy, vy), (cz, vz), p.R_so), p
        (c0, v0), (c1, v1), (c2, v2), radius = self._obstacle
        # p.obstacle_at(t), centre + t velocity, with the same float operations
        out[0], out[1], out[2], out[3] = c0 + t * v0, c1 + t * v1, c2 + t * v2, radius

    def _geometry(self) -> dict:
        return self._geometry_function()(self._engine.q, self._engine.t)
