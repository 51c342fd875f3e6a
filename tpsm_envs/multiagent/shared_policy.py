"""One stable-baselines3 policy for every agent: each agent is a sub-environment of a ``VecEnv``.

No SuperSuit needed. :class:`SharedPolicyVecEnv` presents ``C`` copies of a
PettingZoo parallel environment with ``A`` agents as a
:class:`~stable_baselines3.common.vec_env.VecEnv` of ``C * A``
sub-environments: sub-environment ``j`` is agent ``possible_agents[j % A]``
of copy ``j // A``. Its observation is the agent's observation followed by a
one-hot agent id (``A`` entries in {0, 1}), so one policy (PPO, SAC...)
learns to control every robot and still knows which one it drives. All agents
of a copy step together (one joint action per copy and step) and, as in
:mod:`~tpsm_envs.multiagent.bar_carry_v0`, end together; a copy is then reset
and the sub-environments' ``infos`` carry ``terminal_observation`` and
``TimeLimit.truncated`` (stable-baselines3's conventions). Rewards and
``infos`` (``cost``, ``shield``...) are each agent's own.

::

    from stable_baselines3 import PPO
    from tpsm_envs.multiagent import bar_carry_v0
    from tpsm_envs.multiagent.shared_policy import SharedPolicyVecEnv, joint_action

    venv = SharedPolicyVecEnv([bar_carry_v0.parallel_env("planar") for _ in range(2)])
    model = PPO("MlpPolicy", venv).learn(10_000)

    env = bar_carry_v0.parallel_env("planar")
    observations, _ = env.reset(seed=0)
    actions = joint_action(model, observations, env.possible_agents)

Requires the ``[rl]`` extra (stable-baselines3).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray
from pettingzoo import AECEnv, ParallelEnv
from stable_baselines3.common.vec_env import VecEnv

from tpsm_envs.errors import ConfigurationError

__all__ = ["SharedPolicyVecEnv", "joint_action", "with_agent_ids"]


def with_agent_ids(observations: dict[str, NDArray], agents: Sequence[str]) -> NDArray[np.float32]:
    """The observations of the given agents with their one-hot agent ids appended, one row per agent.

    Args:
        observations: ``{agent: observation}`` of a parallel environment, each shape (N,).
        agents: ``possible_agents`` (their order sets the ids); the rows are
            those of the agents present in ``observations``, in this order.

    Returns:
        Shape (agents present, N + len(agents)), float32; the row of agent
        ``agents[i]`` ends with the unit vector ``e_i``.
    """
    ids = np.eye(len(agents), dtype=np.float32)
    rows = [
        np.concatenate([np.asarray(observations[a], np.float32), ids[i]])
        for i, a in enumerate(agents)
        if a in observations
    ]
    return np.stack(rows)


def joint_action(
    model: Any, observations: dict[str, NDArray], agents: Sequence[str], deterministic: bool = True
) -> dict[str, NDArray]:
    """The joint action of a shared policy: ``{agent: action}`` for the agents in ``observations``.

    Args:
        model: Anything with stable-baselines3's ``predict`` (trained on a
            :class:`SharedPolicyVecEnv`).
        observations: ``{agent: observation}`` of the live agents.
        agents: ``possible_agents`` of the environment (sets the agent ids).
        deterministic: Passed to ``predict``.
    """
    live = [a for a in agents if a in observations]
    actions, _ = model.predict(with_agent_ids(observations, agents), deterministic=deterministic)
    return {a: actions[i] for i, a in enumerate(live)}


def _differences(got: tuple[spaces.Space, spaces.Space], want: tuple[spaces.Space, spaces.Space]) -> str:
    """How an agent's (observation, action) spaces differ from the first agent's, in a few words."""
    out = []
    for what, a, b in zip(("observation", "action"), got, want, strict=True):
        if a != b:
            shapes = (getattr(a, "shape", None), getattr(b, "shape", None))
            out.append(
                f"{what} shape {shapes[0]} vs {shapes[1]}" if shapes[0] != shapes[1] else f"{what} bounds differ"
            )
    return ", ".join(out)


class SharedPolicyVecEnv(VecEnv):
    """Copies of a parallel environment, each agent one sub-environment (see the module docstring).

    Args:
        envs: One parallel environment or a sequence of copies; every agent
            must have the same observation and action space, and all agents
            of a copy must end their episodes together.

    Raises:
        ConfigurationError: No environment, one object given as two copies,
            different agents across copies, or different spaces across agents.
    """

    def __init__(self, envs: ParallelEnv | Sequence[ParallelEnv]) -> None:
        if isinstance(envs, ParallelEnv):
            envs = [envs]
        elif not isinstance(envs, Sequence):
            hint = ": use parallel_env instead of env" if isinstance(envs, AECEnv) else ""
            raise ConfigurationError(
                "envs", f"must be a PettingZoo ParallelEnv or a sequence of them, got {type(envs).__name__}{hint}"
            )
        self.envs: list[ParallelEnv] = list(envs)
        if not self.envs:
            raise ConfigurationError("envs", "needs at least one parallel environment")
        for i, e in enumerate(self.envs):
            if isinstance(e, AECEnv):
                raise ConfigurationError(
                    "envs", f"copy {i} is an AEC environment ({type(e).__name__}): use parallel_env instead of env"
                )
            for j in range(i):
                if self.envs[j] is e:  # [env] * n: one simulation stepped n times a step
                    raise ConfigurationError(
                        "envs", f"copies {j} and {i} are the same object: make each copy with its own parallel_env()"
                    )
        self.agents: list[str] = list(self.envs[0].possible_agents)
        for e in self.envs[1:]:
            if list(e.possible_agents) != self.agents:
                raise ConfigurationError("envs", f"every copy must have the agents {self.agents}")
        obs0 = self.envs[0].observation_space(self.agents[0])
        act0 = self.envs[0].action_space(self.agents[0])
        for i, e in enumerate(self.envs):
            for agent in self.agents:
                if e.observation_space(agent) != obs0 or e.action_space(agent) != act0:
                    where = f"agent {agent!r} of copy {i}" if i else f"agent {agent!r}"
                    got = (e.observation_space(agent), e.action_space(agent))
                    raise ConfigurationError(
                        "envs",
                        f"{where} has other spaces than agent {self.agents[0]!r} of copy 0 "
                        f"({_differences(got, (obs0, act0))}): a shared policy needs one",
                    )
        if not isinstance(obs0, spaces.Box) or len(obs0.shape) != 1:
            raise ConfigurationError("envs", f"needs flat Box observations, got {obs0}")
        na = len(self.agents)
        #: Agents per copy.
        self.n_agents = na
        observation_space = spaces.Box(
            np.concatenate([obs0.low, np.zeros(na, np.float32)]),
            np.concatenate([obs0.high, np.ones(na, np.float32)]),
            dtype=np.float32,
        )
        self._actions: NDArray | None = None
        self._obs_shape: tuple[int, ...] = observation_space.shape
        super().__init__(len(self.envs) * na, observation_space, act0)
        # SB3's VecEnv keeps only render_modes; VecVideoRecorder reads render_fps (else 30 fps,
        # 0.6x real time at the default 50 Hz). The copies share one clock: copy 0's.
        fps = self.envs[0].metadata.get("render_fps")
        if fps is not None:
            self.metadata = {**self.metadata, "render_fps": fps}

    # ------------------------------------------------------------- helpers
    def _copy_of(self, indices) -> list[int]:
        return [j // self.n_agents for j in self._get_indices(indices)]

    def _rows(self, observations: dict[str, NDArray]) -> NDArray[np.float32]:
        return with_agent_ids(observations, self.agents)

    def _reset_copy(self, c: int) -> tuple[NDArray[np.float32], dict[str, dict]]:
        j = c * self.n_agents
        options = self._options[j] or None
        observations, infos = self.envs[c].reset(seed=self._seeds[j], options=options)
        return self._rows(observations), infos

    # ----------------------------------------------------------------- API
    def reset(self) -> NDArray[np.float32]:
        """Reset every copy (with the seeds and options set by ``seed()`` / ``set_options()``)."""
        out = np.empty((self.num_envs, *self._obs_shape), dtype=np.float32)
        na = self.n_agents
        for c in range(len(self.envs)):
            rows, infos = self._reset_copy(c)
            out[c * na : (c + 1) * na] = rows
            for i, agent in enumerate(self.agents):
                self.reset_infos[c * na + i] = infos[agent]
        self._reset_seeds()
        self._reset_options()
        return out

    def step_async(self, actions: NDArray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self):
        """One joint step of every copy; a copy whose episode ended is reset."""
        if self._actions is None:
            raise gym.error.ResetNeeded("step_async() before step_wait()")
        actions, self._actions = self._actions, None
        na = self.n_agents
        obs = np.empty((self.num_envs, *self._obs_shape), dtype=np.float32)
        rewards = np.zeros(self.num_envs, dtype=np.float32)
        dones = np.zeros(self.num_envs, dtype=bool)
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        for c, e in enumerate(self.envs):
            joint = {agent: actions[c * na + i] for i, agent in enumerate(self.agents)}
            observations, rew, term, trunc, inf = e.step(joint)
            rows = self._rows(observations)
            ended = not e.agents
            for i, agent in enumerate(self.agents):
                j = c * na + i
                rewards[j] = rew[agent]
                dones[j] = ended
                infos[j] = dict(inf[agent])
                if ended:
                    infos[j]["terminal_observation"] = rows[i]
                    infos[j]["TimeLimit.truncated"] = bool(trunc[agent] and not term[agent])
            if ended:
                rows, reset_infos = self._reset_copy(c)
                for i, agent in enumerate(self.agents):
                    self.reset_infos[c * na + i] = reset_infos[agent]
                self._seeds[c * na : (c + 1) * na] = [None] * na
                self._options[c * na : (c + 1) * na] = [{} for _ in range(na)]
            obs[c * na : (c + 1) * na] = rows
        return obs, rewards, dones, infos

    def close(self) -> None:
        for e in self.envs:
            e.close()

    def get_images(self) -> Sequence[NDArray | None]:
        """One frame per copy (not per agent: the agents of a copy share the scene)."""
        if self.render_mode != "rgb_array":
            return [None for _ in self.envs]
        return [e.render() for e in self.envs]

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        """The attribute of the copy each sub-environment belongs to."""
        return [getattr(self.envs[c], attr_name) for c in self._copy_of(indices)]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        """Set the attribute on the copies of the sub-environments (all their agents see it)."""
        for c in sorted(set(self._copy_of(indices))):
            setattr(self.envs[c], attr_name, value)

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list[Any]:
        """Call a method of the copy of each sub-environment (once per sub-environment)."""
        return [getattr(self.envs[c], method_name)(*method_args, **method_kwargs) for c in self._copy_of(indices)]

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices=None) -> list[bool]:
        """Parallel environments are not Gymnasium-wrapped: always False."""
        return [False for _ in self._get_indices(indices)]
