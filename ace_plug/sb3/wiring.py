"""What the ACE algorithms (:mod:`ace_plug.sb3.algorithms`) and :class:`~ace_plug.sb3.ACECallback`
both do to an SB3 model: build the :class:`ace_plug.ACE` object on its networks, read its
observations as rows of D_c, make its actor copyable for the soft reset, and log ACE's
progress in its logger."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch as th

from ace_plug.ace import ACE
from ace_plug.dormancy import ResetEvent, ResetGroup
from ace_plug.sb3.options import ace_settings

__all__ = ["build_ace", "drop_sampled_tensors", "flat_obs", "record_event", "record_progress"]


def flat_obs(obs: np.ndarray[Any, Any] | Mapping[str, np.ndarray[Any, Any]], n: int) -> np.ndarray[Any, Any]:
    """Observations of ``n`` envs as rows; Dict observations concatenated in key order."""
    if isinstance(obs, Mapping):
        return np.concatenate([np.asarray(obs[k], dtype=np.float64).reshape(n, -1) for k in sorted(obs)], axis=1)
    return np.asarray(obs, dtype=np.float64).reshape(n, -1)


def drop_sampled_tensors(actor: Any) -> None:
    """Forget the tensors of the last sample that SB3's squashed Gaussian keeps
    (``distribution``, ``gaussian_actions``): after a log-prob with gradients (CrossQ's actor
    update comes last in its ``train()``) they are non-leaf, and the soft reset's fresh copy
    (``copy.deepcopy``) of the actor would refuse them. Every sample sets them again."""
    dist = getattr(actor, "action_dist", None)
    if dist is not None and hasattr(dist, "gaussian_actions"):
        dist.distribution = None
        dist.gaussian_actions = None


def record_event(logger: Any, event: ResetEvent, ace_obj: ACE | None, verbose: int = 0) -> None:
    """``ace/dormancy`` of a measured update; ``ace/reset/eta``, ``ace/reset/dormancy`` and
    ``ace/reset/count`` of a reset, in SB3's logger (the agents' keys,
    :data:`integrations.common.agent.LOGGED_KEYS`, under SB3's ``ace/`` namespace)."""
    logger.record("ace/dormancy", event.dormancy)
    if event.reset:
        logger.record("ace/reset/eta", event.eta)
        logger.record("ace/reset/dormancy", event.dormancy)
        resets = ace_obj.ace_reset if ace_obj is not None else None
        logger.record("ace/reset/count", len(resets.history) if resets is not None else 0)
        if verbose >= 1:
            print(f"ACE: soft reset at update {event.update}, dormancy {event.dormancy:.3f}, eta {event.eta:.3f}")


def record_progress(logger: Any, ace_obj: ACE) -> None:
    """:meth:`ace_plug.ACE.progress` under ``ace/*`` (``ace/causal_weight_<i>`` for the weights)."""
    for key, value in ace_obj.progress().items():
        if key == "weights":
            for i, wi in enumerate(np.asarray(value).ravel().tolist()):
                logger.record(f"ace/causal_weight_{i}", wi)
        elif math.isfinite(value):  # reset/last_eta is nan before the first reset
            logger.record(f"ace/{key}", value)


def build_ace(opts: Any, model: Any, seed: int | None) -> ACE:
    """The :class:`ace_plug.ACE` object of ``model``'s networks with the options stored on ``opts``.

    The soft reset takes the actor (and ``actor_target``: TD3, DDPG), the critic and
    ``critic_target`` (none in CrossQ), guided by the actor's gradient dormancy (Eq. 4).
    """
    actor, critic = getattr(model, "actor", None), getattr(model, "critic", None)
    if not isinstance(actor, th.nn.Module) or not isinstance(critic, th.nn.Module):
        raise TypeError(f"ACE needs an actor-critic with .actor and .critic networks; {type(model).__name__} "
                        "has none (ACE is for continuous actions: SAC, TD3, DDPG, TQC, CrossQ)")
    action_dim = int(np.prod(model.action_space.shape))
    # ACE: D_c and the causal weights (all 1 until the first fit), and the soft reset of actor, critic
    # and their targets.
    return ace_settings(opts).build(
        action_dim, actor, _optimizer(actor), causal=bool(opts.causal), reset=bool(opts.reset),
        others=[ResetGroup(critic, _optimizer(critic), _targets(model, "critic_target"))],
        policy_targets=_targets(model, "actor_target"), generator=seed,
    )


def _optimizer(net: th.nn.Module) -> th.optim.Optimizer:
    """The optimiser an SB3 network holds (``actor.optimizer``, ``critic.optimizer``)."""
    optimizer = getattr(net, "optimizer", None)
    if not isinstance(optimizer, th.optim.Optimizer):
        raise TypeError(f"ACE needs the optimiser of {type(net).__name__} as its .optimizer (SB3's networks hold one)")
    return optimizer


def _targets(model: Any, name: str) -> list[th.nn.Module]:
    """``[model.<name>]`` when the algorithm has that target network (CrossQ has no critic target)."""
    target = getattr(model, name, None)
    return [target] if isinstance(target, th.nn.Module) else []
