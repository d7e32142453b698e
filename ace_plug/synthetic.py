"""A small synthetic environment whose action->reward causal effects are known.

It follows the reward model of the ACE paper (Section 3.1, Eq. 1) in its linear,
non-Gaussian form, the setting in which DirectLiNGAM identifies the effects uniquely
(Appendix A, proof of Theorem 3.3):

.. math::

    r_t = c^\\top s_t + b^\\top a_t + \\epsilon_t, \\qquad
    s_{t+1} = \\rho\\, s_t + G a_t + u_t,

with uniform (non-Gaussian) noises ``epsilon_t`` and ``u_t``. The true
``B_{a->r|s}`` is ``b`` (:attr:`SyntheticCausalEnv.action_effects`); by default every
third action dimension has no effect and the others have distinct effects, so both the
support and the order can be checked. The state drives the reward too (``c``), and the
behaviour policy :meth:`SyntheticCausalEnv.policy` makes actions depend on the state, so
a regression of the reward on the actions alone would be confounded: an estimator has to
condition on the state, as ``B_{a->r|s}`` does.

Tests, examples and ``benchmarks/bench_causal.py`` share this module.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import gymnasium as gym
import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "SYNTHETIC_ENV_ID",
    "SyntheticCausalEnv",
    "SyntheticTransitions",
    "default_action_effects",
    "synthetic_transitions",
]


def default_action_effects(action_dim: int) -> NDArray[np.float64]:
    """The default true effects ``b``: every third dimension (2, 5, 8, ...) is 0.

    The nonzero effects decrease linearly from 2.0 to 0.5 with the dimension index, so
    their order is unambiguous.

    Example:
        >>> default_action_effects(6)
        array([2. , 1.5, 0. , 1. , 0.5, 0. ])
    """
    if action_dim < 1:
        raise ValueError(f"action_dim must be >= 1, got {action_dim}")
    effects = np.zeros(action_dim)
    nonzero = [i for i in range(action_dim) if i % 3 != 2]
    effects[nonzero] = np.linspace(2.0, 0.5, len(nonzero)) if len(nonzero) > 1 else 2.0
    return effects


class SyntheticCausalEnv(gym.Env[NDArray[np.float64], NDArray[np.float64]]):
    """Linear MDP with known action->reward effects and non-Gaussian noise.

    Observation: ``s_t`` in R^state_dim. Action: a Box in ``[-1, 1]^action_dim``; the
    environment does **not** clip actions (the reward stays exactly linear in what the
    agent sent). Reward: ``c . s_t + b . a_t + eps_t`` with ``eps_t ~ U(-reward_noise,
    reward_noise)``. Episodes are truncated after ``episode_length`` steps.

    Args:
        state_dim: dimension of the state.
        action_dim: dimension of the action.
        action_effects: the true ``b`` (default :func:`default_action_effects`).
        state_effects: the true ``c`` (default 0.5 on even state dimensions, else 0).
        reward_noise: half-width of the uniform reward noise.
        episode_length: steps before truncation.

    Example:
        >>> env = SyntheticCausalEnv(state_dim=3, action_dim=3)
        >>> obs, info = env.reset(seed=0)
        >>> obs.shape, env.action_effects.tolist()
        ((3,), [2.0, 0.5, 0.0])
        >>> obs, reward, terminated, truncated, info = env.step(np.zeros(3))
        >>> isinstance(reward, float), terminated, truncated
        (True, False, False)
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(
        self,
        state_dim: int = 6,
        action_dim: int = 4,
        action_effects: ArrayLike | None = None,
        state_effects: ArrayLike | None = None,
        reward_noise: float = 0.5,
        episode_length: int = 200,
    ) -> None:
        if state_dim < 1 or action_dim < 1:
            raise ValueError("state_dim and action_dim must be >= 1")
        self.state_dim = state_dim
        self.action_dim = action_dim
        b = default_action_effects(action_dim) if action_effects is None else action_effects
        self.action_effects = np.asarray(b, dtype=np.float64).reshape(action_dim)
        if state_effects is None:
            c = np.where(np.arange(state_dim) % 2 == 0, 0.5, 0.0)
        else:
            c = np.asarray(state_effects, dtype=np.float64).reshape(state_dim)
        self.state_effects = c
        self.reward_noise = float(reward_noise)
        self.episode_length = int(episode_length)
        # s_{t+1} = rho s_t + G a_t + U(-0.5, 0.5); policy a = K s + U(-0.5, 0.5).
        self.rho = 0.5
        self.transition_gain = np.zeros((state_dim, action_dim))
        self.transition_gain[np.arange(state_dim), np.arange(state_dim) % action_dim] = 0.2
        self.policy_gain = np.zeros((action_dim, state_dim))
        self.policy_gain[np.arange(action_dim), np.arange(action_dim) % state_dim] = 0.3
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (state_dim,), np.float64)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (action_dim,), np.float64)
        self._state: NDArray[np.float64] = np.zeros(state_dim)
        self._t = 0

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.float64], dict[str, Any]]:
        """Start an episode at ``s_0 ~ U(-0.5, 0.5)^state_dim``."""
        super().reset(seed=seed)
        self._state = self.np_random.uniform(-0.5, 0.5, self.state_dim)
        self._t = 0
        return self._state.copy(), {}

    def step(
        self, action: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], float, bool, bool, dict[str, Any]]:
        """Reward ``c.s + b.a + eps`` for the current state, then move the state."""
        a = np.asarray(action, dtype=np.float64).reshape(self.action_dim)
        noise = self.np_random.uniform(-self.reward_noise, self.reward_noise)
        reward = float(self.state_effects @ self._state + self.action_effects @ a + noise)
        self._state = (
            self.rho * self._state
            + self.transition_gain @ a
            + self.np_random.uniform(-0.5, 0.5, self.state_dim)
        )
        self._t += 1
        return self._state.copy(), reward, False, self._t >= self.episode_length, {}

    def policy(self, obs: ArrayLike, rng: np.random.Generator) -> NDArray[np.float64]:
        """Behaviour policy ``a = K s + U(-0.5, 0.5)``: actions depend on the state.

        Stays inside the action box for the default gains.
        """
        s = np.asarray(obs, dtype=np.float64)
        return self.policy_gain @ s + rng.uniform(-0.5, 0.5, self.action_dim)


class SyntheticTransitions(NamedTuple):
    """Transitions from :func:`synthetic_transitions` and the true effects."""

    states: NDArray[np.float64]
    actions: NDArray[np.float64]
    rewards: NDArray[np.float64]
    action_effects: NDArray[np.float64]


def synthetic_transitions(
    n: int,
    state_dim: int = 6,
    action_dim: int = 4,
    seed: int = 0,
    **env_kwargs: Any,
) -> SyntheticTransitions:
    """Roll :class:`SyntheticCausalEnv` with its behaviour policy for ``n`` steps.

    Args:
        n: number of transitions.
        state_dim: state dimension of the environment.
        action_dim: action dimension of the environment.
        seed: seeds the environment and the policy noise.
        **env_kwargs: passed to :class:`SyntheticCausalEnv` (``episode_length`` is set to
            ``n`` unless given, so the rows form one trajectory).

    Returns:
        ``(states (n, S), actions (n, A), rewards (n,), action_effects (A,))``.

    Example:
        >>> data = synthetic_transitions(100, state_dim=4, action_dim=3, seed=1)
        >>> data.states.shape, data.actions.shape, data.rewards.shape
        ((100, 4), (100, 3), (100,))
        >>> bool(np.abs(data.actions).max() <= 1.0)
        True
    """
    env_kwargs.setdefault("episode_length", max(n, 1))
    env = SyntheticCausalEnv(state_dim, action_dim, **env_kwargs)
    rng = np.random.default_rng(seed)
    states = np.empty((n, state_dim))
    actions = np.empty((n, action_dim))
    rewards = np.empty(n)
    obs, _ = env.reset(seed=seed)
    for t in range(n):
        a = env.policy(obs, rng)
        states[t], actions[t] = obs, a
        obs, rewards[t], terminated, truncated, _ = env.step(a)
        if terminated or truncated:
            obs, _ = env.reset()
    return SyntheticTransitions(states, actions, rewards, env.action_effects.copy())


#: The gymnasium id of :class:`SyntheticCausalEnv` with its defaults (6 states, 4 actions,
#: 200-step episodes), registered when this module is imported: ``gym.make(SYNTHETIC_ENV_ID)``
#: or, with nothing imported yet, ``gym.make("ace_plug.synthetic:SyntheticCausal-v0")``.
#: A run on it is cheap and its linear dynamics do not amplify rounding (the numeric
#: fingerprints of the reference agents use it).
SYNTHETIC_ENV_ID = "SyntheticCausal-v0"
if SYNTHETIC_ENV_ID not in gym.registry:
    gym.register(SYNTHETIC_ENV_ID, entry_point="ace_plug.synthetic:SyntheticCausalEnv")
