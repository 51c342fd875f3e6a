"""``tpsm_envs/PlanarBarCarry-v0``: two planar 3R robots carrying a bar (paper, Section 7)."""

from __future__ import annotations

from tpsm_envs.envs.base import BarCarryEnv

__all__ = ["PlanarBarCarryEnv"]


class PlanarBarCarryEnv(BarCarryEnv):
    r"""
    ## Description

    Two planar 3R robots, their first joints 1 m apart, carry a rigid bar of 1 m
    whose midpoint and angle must follow the closed reference path of eq. (54)
    (Section 7 of Gracia, Sala and Garelli, "Robot Coordination Using
    Task-Priority and Sliding-Mode Techniques"). The path leaves the robots'
    reach and crosses the workspace limits, so following it exactly is not
    possible. It ends at ``s_end = 2 pi - 0.1`` (Section 7.2.2), short of its
    start, which is the gap in the drawn path.

    The paper's coordination supervisor is a **safety shield** here: every
    environment step runs it for ``control_dt / Ts`` ticks (Ts = 0.5 ms; 40
    ticks at the default ``control_dt = 0.02`` s). Its level 1 (the rigid bar,
    eq. 50; the workspace limits ``x <= 2.2 m`` and ``y >= -2.2 m`` on every
    link end, eqs. 51-52; the bar angle ``|theta| <= 0.1 rad``, eq. 53; and,
    added by this environment, a speed limit on every joint, see *Joint-speed
    limits* below) is enforced by sliding mode at every tick whatever the
    agent does; the agent never commands the joints. It only sets the speed of the path parameter
    and/or an offset of the level-2 set point ``v_ref(s)``; level 2 tracks that
    set point with the kinematic controller of eq. (39) and level 3 damps the
    remaining joint motion (eq. 40). The speed auto-regulation of Section 5.7
    may slow the path down further (never speed it up).

    The all-neutral action (full speed, zero offset) reproduces the paper's
    controller: the episode is then the run of :func:`tpsm_envs.simulate` on the
    ``"planar"`` scenario, step by step.

    ## Action Space

    ``Box(-1, 1, (dim,), float32)``; out-of-range values are clipped to
    [-1, 1]; NaN, inf, a wrong shape or a non-numeric dtype raise
    :class:`~tpsm_envs.errors.ActionError` (a ``ValueError``) and leave the
    state untouched. float64 (or integer) input is accepted. The layout depends
    on ``action_mode`` (the speed first, then the offsets; ``j = 1`` with the
    speed entry, ``j = 0`` without):

    | Num | Action                        | Min | Max | Maps to                     | Unit |
    |-----|-------------------------------|-----|-----|-----------------------------|------|
    | 0   | path speed (modes with speed) | -1  | 1   | ``f_AR <= (a+1)/2``         | 1    |
    | j   | offset of ``x_V,ref``         | -1  | 1   | ``a * max_offset_position`` | m    |
    | j+1 | offset of ``y_V,ref``         | -1  | 1   | ``a * max_offset_position`` | m    |
    | j+2 | offset of ``theta_V,ref``     | -1  | 1   | ``a * max_offset_angle``    | rad  |

    ``"speed"`` has 1 entry, ``"reference"`` 3 (the path speed then stays at
    ``sdot_max``, left to the auto-regulation) and ``"speed+reference"`` 4. The
    neutral action is speed ``+1`` and zero offsets. Whatever the command,
    ``sdot = f_AR sdot_max`` (eq. 44): ``f_AR`` moves towards the commanded
    ``(a+1)/2`` at the integrator's rate ``1 / tau_AR`` (eq. 43, 0.05 s from 0
    to 1), and the auto-regulation may hold it lower, never higher.

    ## Observation Space

    ``Box(low, high, (41,), float32)``, every entry bounded (values are clipped
    to the bounds). Entries are sampled at the end of the step; the tracking
    error, its rate and phi are those the last supervisor tick computed.
    ``env.unwrapped.observation_names`` names them.

    | Num   | Observation                                                    | Min   | Max  | Unit       |
    |-------|----------------------------------------------------------------|-------|------|------------|
    | 0-5   | ``sin(q_j)``, joints 1-3 of robot 1 then robot 2               | -1    | 1    | -          |
    | 6-11  | ``cos(q_j)``                                                   | -1    | 1    | -          |
    | 12-17 | joint speeds ``qdot_j`` (clipped)                              | -20   | 20   | rad/s      |
    | 18    | path progress ``s / s_end``                                    | 0     | 1    | -          |
    | 19    | path speed over the step ``sdot / sdot_max``                   | 0     | 1    | -          |
    | 20    | auto-regulation factor ``f_AR`` (eq. 43)                       | 0     | 1    | -          |
    | 21-22 | tracking error ``e = v_ref(s) - v`` of the bar midpoint x, y   | -1    | 1    | m          |
    | 23    | tracking error of the bar angle theta                          | -0.5  | 0.5  | rad        |
    | 24-25 | error rate ``edot`` of x, y                                    | -5    | 5    | m/s        |
    | 26    | error rate of theta                                            | -5    | 5    | rad/s      |
    | 27    | level-1 margin ``phi`` of the bar length (equality, eq. 50)    | -1    | 1    | m^2        |
    | 28-33 | ``phi`` of the x limit of link ends 1-6 (eq. 51)               | -1    | 1    | m          |
    | 34-39 | ``phi`` of the y limit of link ends 1-6 (eq. 52)               | -1    | 1    | m          |
    | 40    | ``phi`` of the bar-angle limit (eq. 53)                        | -1    | 1    | rad        |

    ``phi = sigma + K_1 dsigma/dt`` (eq. 24): an inequality row is safe while
    ``phi <= 0`` and the shield acts when it reaches 0; equality rows stay
    within the chattering band ``|phi| <= Ts u_1+ = 0.005``. The error is to the
    path itself, not to the offset set point.

    ## Rewards

    With ``dt`` the simulated time of the step (``control_dt``, less on the
    last step), ``ds`` the path advance, ``e`` the tracking error to the path at
    the end of the step, ``W_2 = diag(1, 1, 0.1)`` and ``f_int`` the fraction of
    the step's ticks in which a level-1 inequality was active:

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
    the shield working and no disturbance, ``violation`` is 0; a bounded
    disturbance can push a row past the band by its own one-sample term
    (eq. 41 on the disturbed plant; 77 of 1.13 million stress steps), which is
    reported as a violation (the bar-angle limit of eq. 53,
    ``|theta| <= theta_max``, is conditioned as the smooth pair
    ``+-theta - theta_max``, :class:`~tpsm_envs.supervisor.AbsoluteLimit`, so a
    bar angle crossing zero fast does not make phi jump; docs/reliability.md
    has the stress run that measures it).

    ``info["shield"]`` reports what the shield did: ``active`` (names of the
    level-1 inequality rows active at some tick; the equality row is always
    active), ``margins`` (their ``phi`` at the end), ``active_last``, ``phi``
    (all rows, aligned with ``env.unwrapped.row_names``), ``max_excess``,
    ``intervention``, ``regulated`` (eq. 42 asked to slow down), ``f_ar``,
    ``f_ar_min``, ``max_sigma_ineq``, ``max_abs_sigma_eq``, ``abort``,
    ``reason``, ``stop_rows`` (on and after the step a safe stop
    latched, the names of the level-1 rows behind it, equalities included: the
    rows of the solve that missed level 1, those beyond the excursion limit, or
    the non-finite ones; else empty) and ``amplitude`` (the largest level-1 switching amplitude of the
    step in multiples of ``u_1+``: 1 is eq. (27) as written, more where a row's
    drift outran it and the ``max_amplitude`` ceiling raised it). ``info``
    also has ``t``, ``s``, ``progress``, ``tracking_error`` (unclipped),
    ``ticks`` and ``is_success``; ``reset`` returns the same keys (reward and
    cost terms, ``cost`` and ``ticks`` 0).

    ## Starting State

    The paper's (Section 7.3 viii): ``q(0) = (pi/2, 0.4930, -1.9056, pi/2,
    -1.4126, 1.9056)`` rad at rest, ``e(0) = (-0.1, -0.2, 0)`` (within 3e-5:
    ``(-0.100029, -0.199977, 0)`` from the paper's four-decimal angles), ``s = 0`` and
    ``f_AR = 0`` (the path starts at rest); it is deterministic. With
    ``initial_error`` the robots start at rest at the configuration near the
    paper's start (Gauss-Newton with minimum-norm steps from it) where ``e(0) =
    initial_error`` and the rigid bar holds exactly; it is checked against every
    level-1 row (an unreachable error raises a ``ValueError``). With
    ``disturbance_amplitude > 0`` a bounded sinusoidal joint-acceleration
    disturbance ``d_c`` (eq. 5) with random frequencies (0.2-2 Hz) and phases,
    drawn from ``self.np_random``, acts in every episode.

    ## Episode End

    ### Termination
    1. Success: the path parameter reaches ``s_end = 2 pi - 0.1``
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

    ``gymnasium.make("tpsm_envs/PlanarBarCarry-v0", **kwargs)``; the variation
    arguments marked * may also be given per episode as
    ``reset(options={...})`` (unknown options raise a ``ValueError``).

    | Parameter                 | Default             | Description                                               |
    |---------------------------|---------------------|-----------------------------------------------------------|
    | `action_mode`             | `"speed+reference"` | `"speed"`, `"reference"` or `"speed+reference"`           |
    | `control_dt`              | `0.02`              | agent period [s], a multiple of Ts = 0.5 ms               |
    | `autoregulation`          | `True`              | the speed auto-regulation of Section 5.7                  |
    | `max_offset_position`     | `0.1`               | offset of x, y at action 1 [m], at most 10                |
    | `max_offset_angle`        | `0.1`               | offset of theta at action 1 [rad], at most pi             |
    | `initial_error` *         | `None`              | ``e(0)`` (3,) [m, m, rad], in +-10 m, +-pi; None: paper's |
    | `disturbance_amplitude` * | `0.0`               | random ``d_c`` amplitude [rad/s^2]; 0: none (the paper)   |
    | `progress_weight`         | `100.0`             | reward for the whole path                                 |
    | `tracking_weight`         | `10.0`              | weight of ``e^T W_2 e`` [1/(m^2 s)]                       |
    | `intervention_weight`     | `1.0`               | weight of the shield's intervention [1/s]                 |
    | `time_weight`             | `1.0`               | cost of time [1/s]                                        |
    | `backend`                 | `"auto"`            | `"auto"` (compiled if available), `"fast"`, `"reference"` |
    | `render_mode`             | `None`              | `"rgb_array"` or `"human"`                                |
    | `width`, `height`         | `640`, `480`        | frame size [pixel]                                        |
    | `scenario_overrides`      | `None`              | other ``PlanarBarParams`` fields (``u1_plus``...)         |

    The fields an argument sets (``autoregulation``, ``disturbance``) are
    refused in ``scenario_overrides``, with a message naming that argument.

    ### Joint-speed limits

    Level 1 also holds ``|qdot_j| <= qdot_max,j`` (12 inequality rows
    ``+-qdot_j - qdot_max,j <= 0``, the paper's constraints on the joint speed
    itself, eqs. 22-23; group ``joint_speed``, the last 12 of
    ``env.unwrapped.row_names``; not in the observation, which has the joint
    speeds already). The default, ``qdot_max = (4.5, 7.9, 6.4, 7.6, 8.7, 6.8)``
    rad/s, is the paper run's fastest speed of each joint (4.24, 7.50, 6.01,
    7.21, 8.27, 6.41 rad/s) plus 5 %: the neutral action does not meet it from
    the paper's start (the episode is the paper's run, bit for bit). The run's
    last phase follows round-off, though: from a start moved by one ulp to
    1e-7 rad, robot 2 can reach 12 rad/s without the limits, and with them it
    meets them; the neutral episode still finishes (docs/reproduction.md).
    Without the limits, hostile set points
    at the stretched arms drove the joints to ~11 rad/s, where the rigid bar's
    drift (its ``K qdot^T H qdot`` part) passes ``u_1+`` (eq. 20) and the bar
    left its band (6 of 2,001 stress episodes within eq. 20). With it, the
    stress run of docs/reliability.md has no step beyond the band within eq.
    (20) but those a bounded disturbance's own one-sample term explains, and
    no safe stop. ``scenario_overrides={"qdot_max":
    None}`` removes the limits; a number or 6 numbers replace them.

    ## Version History

    * v0: Initial version (level 1 with the joint-speed limits above).
    """

    scenario_name = "planar"
    qdot_limit = 20.0
    default_qdot_max = (4.5, 7.9, 6.4, 7.6, 8.7, 6.8)
    error_limit = (1.0, 0.5)
    coordinate_names = ("x", "y", "theta")
