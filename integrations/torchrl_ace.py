"""ACE in TorchRL: the causality-aware SAC loss, D_c fed from collector batches, the soft reset.

Three pieces that plug ACE (ICML 2024) into a TorchRL training loop without copying
TorchRL's SAC:

* :class:`CausalSACLoss`, a :class:`torchrl.objectives.SACLoss` whose ``log pi(a|s)`` is the
  causality-weighted ``sum_i w_i log pi(a_i|s)`` (paper Eq. 2, the operator T_c of Eq. 3)
  everywhere SACLoss uses it: actor loss, soft target (and v1's value target), temperature
  loss; the target entropy stays ``-dim A``. The weights come from an
  :class:`ace_plug.ACE`, an :class:`ace_plug.CausalWeights` or a fixed tensor, read at
  every call. :class:`CausalTanhNormal` is the distribution that computes it:
  TorchRL's :class:`~torchrl.modules.TanhNormal` with the per-dimension log-probabilities
  (the tanh correction taken per dimension) weighted before the sum.
* :func:`observe_tensordict` feeds D_c from a collector's TensorDict (``[frames]`` or
  ``[envs, time]``, padded trajectories masked).
* :func:`make_ace` builds the :class:`ace_plug.ACE` whose dormancy-guided soft reset
  (Eq. 4) acts on the loss module's functional parameters: ``loss.actor_network_params``
  (the actor module's own parameters), ``loss.qvalue_network_params`` (the stacked
  critics) and ``loss.target_qvalue_network_params``; optimiser states of the reset
  parameters are cleared as in :func:`ace_plug.soft_reset`.

Loop (``examples/torchrl_sac_ace.py`` runs it on HalfCheetah-v5)::

    loss = CausalSACLoss(actor, qvalue, action_spec=env.action_spec)
    actor_opt = Adam(loss.actor_network_params.values(True, True))
    critic_opt = Adam(loss.qvalue_network_params.values(True, True))
    ace = make_ace(loss, actor_opt, critic_opt, reset_interval=..., reset_start=...)
    loss.causal_weights = ace                     # ACE: the loss reads ace.weights
    for data in collector:
        observe_tensordict(ace, data)             # ACE: D_c and the refits
        buffer.extend(data.reshape(-1))
        for _ in range(updates):
            out = loss(buffer.sample())
            ...zero_grad(); (out["loss_qvalue"] + out["loss_actor"] + out["loss_alpha"]).backward(); ...step()
            ace.after_actor_backward()            # ACE: dormancy and soft reset, before the next zero_grad()
            target_updater.step()

One backward for the three losses, as TorchRL's own SAC: the actor loss reads the
critics' weights detached but in place, so stepping the critics before the actor's
``backward()`` makes autograd refuse it.

TorchRL's references: ``torchrl/objectives/sac.py`` (SACLoss computes every log-prob
through ``actor_network.get_dist`` and the distribution's ``rsample_and_log_prob``),
``torchrl/objectives/common.py`` (``convert_to_functional``: the actor's params are its
own Parameters, a critic ensemble's are expanded clones).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from functools import partial
from typing import Any

import numpy as np
import torch
from numpy.typing import ArrayLike
from tensordict import TensorDictBase
from tensordict.nn import ProbabilisticTensorDictModule, ProbabilisticTensorDictSequential
from tensordict.utils import NestedKey
from torch import nn
from torchrl.modules import TanhNormal
from torchrl.objectives import SACLoss

from ace_plug import ACE, CausalWeights, causal_log_prob
from ace_plug.dormancy import ResetGroup, fresh_init, orthogonal_init

__all__ = [
    "CausalSACLoss",
    "CausalTanhNormal",
    "TORCHRL_TANH_CORRECTIONS",
    "FunctionalParams",
    "action_dim_of",
    "make_ace",
    "observe_tensordict",
    "reset_groups",
    "tensordict_transitions",
]

WeightsSource = ACE | CausalWeights | torch.Tensor | np.ndarray | Sequence[float] | None


# ---------------------------------------------------------------------- (1) the loss
#: ``tanh_correction`` of :class:`CausalTanhNormal` and :class:`CausalSACLoss`: TorchRL's exact
#: Jacobian (default) or the released ACE code's ``log(scale (1 - tanh(u)^2) + 1e-6)``.
TORCHRL_TANH_CORRECTIONS: tuple[str, ...] = ("exact", "authors")


class CausalTanhNormal(TanhNormal):
    """TorchRL's :class:`~torchrl.modules.TanhNormal` whose log-probability is ``sum_i w_i log pi(a_i|s)``.

    The per-dimension log-probability of the tanh-squashed Gaussian is
    ``log N(u_i; mu_i, sigma_i) - log|d tanh(u_i)/d u_i|`` (and the affine rescaling to
    ``[low, high]``, also per dimension): TorchRL's transform is elementwise, so the
    Jacobian term of each dimension is read from ``transform.log_abs_det_jacobian``
    before it is summed. Both terms are weighted by ``causal_weights`` (shape
    ``(dim A,)``) and summed (:func:`ace_plug.causal_log_prob`, paper Eq. 2). With all
    weights 1 the result equals TanhNormal's bit for bit (same terms, same sums); with
    ``causal_weights=None`` it *is* TanhNormal's.

    Args:
        loc: the Gaussian's mean, as :class:`~torchrl.modules.TanhNormal`'s.
        scale: the Gaussian's std, as :class:`~torchrl.modules.TanhNormal`'s.
        **kwargs: the rest of :class:`~torchrl.modules.TanhNormal`'s arguments
            (``event_dims`` must be 1, the action dimension).
        causal_weights: the weights ``w`` (a tensor or array of shape ``(dim A,)``), or None.
        tanh_correction: ``"exact"`` (TorchRL's own Jacobian, the default) or ``"authors"``:
            ``log(scale (1 - tanh(u_i)^2) + 1e-6)`` per dimension with ``scale = (high - low) / 2``,
            the released ACE code's (``model/model.py`` line 117; see
            :func:`ace_plug.squashed_gaussian_log_prob`). With ``"authors"`` the log-probs are
            this class's also when ``causal_weights`` is None (weights 1).

    Example:
        >>> loc, scale = torch.zeros(2, 3), torch.ones(2, 3)
        >>> _ = torch.manual_seed(0); a, lp = TanhNormal(loc, scale).rsample_and_log_prob()
        >>> _ = torch.manual_seed(0)
        >>> a_w, lp_w = CausalTanhNormal(loc, scale, causal_weights=torch.ones(3)).rsample_and_log_prob()
        >>> torch.equal(a, a_w), torch.equal(lp, lp_w)
        (True, True)
        >>> _ = torch.manual_seed(0)
        >>> _, lp_2 = CausalTanhNormal(loc, scale, causal_weights=torch.tensor([3.0, 0.0, 0.0])).rsample_and_log_prob()
        >>> _ = torch.manual_seed(0); _, per_dim = TanhNormal(loc, scale, event_dims=0).rsample_and_log_prob()
        >>> torch.allclose(lp_2, 3 * per_dim[:, 0])
        True
    """

    def __init__(self, loc: torch.Tensor, scale: Any, *args: Any,
                 causal_weights: torch.Tensor | ArrayLike | None = None, tanh_correction: str = "exact",
                 **kwargs: Any) -> None:
        super().__init__(loc, scale, *args, **kwargs)
        if tanh_correction not in TORCHRL_TANH_CORRECTIONS:
            raise ValueError(f"tanh_correction must be one of {TORCHRL_TANH_CORRECTIONS}, got {tanh_correction!r}")
        self.tanh_correction = tanh_correction
        if tanh_correction == "authors" and causal_weights is None:
            causal_weights = torch.ones(self.event_shape[-1:] if len(self.event_shape) else (1,))
        if causal_weights is not None and self._event_dims != 1:
            raise ValueError(f"CausalTanhNormal weights the action dimension: event_dims must be 1, got {self._event_dims}")
        if causal_weights is not None:
            w = torch.as_tensor(causal_weights, dtype=self.loc.dtype, device=self.loc.device)
            if w.shape != self.event_shape:
                raise ValueError(
                    f"causal_weights of shape {tuple(w.shape)} for actions of shape {tuple(self.event_shape)}: "
                    f"expected ({self.event_shape[-1]},)"
                )
            causal_weights = w
        self.causal_weights = causal_weights

    def _weighted(self, preimage: torch.Tensor, sample: torch.Tensor) -> torch.Tensor:
        """``sum_i w_i [log N(u_i) - log|J_i|]`` as ``sum_i w_i log N(u_i) - sum_i w_i log|J_i|``
        (TanhNormal's own two sums, each weighted: equal to it at ``w = 1``)."""
        w = self.causal_weights
        assert w is not None  # the callers pass to TanhNormal's own methods without weights
        normal = self.root_dist.log_prob(preimage)  # per dimension, (..., A)
        if self.tanh_correction == "authors":  # the release's log(scale (1 - tanh(u)^2) + 1e-6), model/model.py:117
            half_range = (self.high - self.low) / 2
            jacobian = torch.log(half_range * (1 - torch.tanh(preimage) ** 2) + 1e-6)
        else:
            jacobian = self.transforms[0].log_abs_det_jacobian(preimage, sample)
        if jacobian.shape != normal.shape:
            jacobian = jacobian.expand_as(normal)
        return causal_log_prob(normal, w) - causal_log_prob(jacobian, w)

    def rsample_and_log_prob(self, sample_shape: torch.Size | tuple[int, ...] = ()) -> tuple[torch.Tensor, torch.Tensor]:
        """As TanhNormal's (one reparameterised draw, scored on its exact pre-tanh value), weighted."""
        if self.causal_weights is None:
            return super().rsample_and_log_prob(sample_shape)
        preimage = self.base_dist.rsample(torch.Size(sample_shape))
        sample = self.transforms[0](preimage)
        return sample, self._weighted(preimage, sample)

    def sample_and_log_prob(self, sample_shape: torch.Size | tuple[int, ...] = ()) -> tuple[torch.Tensor, torch.Tensor]:
        """As TanhNormal's (the action detached, the log-prob differentiable), weighted."""
        if self.causal_weights is None:
            return super().sample_and_log_prob(sample_shape)
        preimage = self.base_dist.sample(torch.Size(sample_shape))
        with torch.no_grad():
            sample = self.transforms[0](preimage)
        return sample, self._weighted(preimage, sample)

    def log_prob(self, value: torch.Tensor) -> torch.Tensor:
        """Weighted log-probability of a given action (its pre-tanh value recovered by the inverse)."""
        if self.causal_weights is None:
            return super().log_prob(value)
        preimage = self.transforms[0].inv(value)
        return self._weighted(preimage, value)


def _probabilistic_module(actor: nn.Module) -> ProbabilisticTensorDictModule:
    """The module of ``actor`` that builds the action distribution (the last probabilistic one)."""
    if isinstance(actor, ProbabilisticTensorDictModule):
        return actor
    if isinstance(actor, ProbabilisticTensorDictSequential):
        if getattr(actor, "return_composite", False):
            raise TypeError("CausalSACLoss needs one TanhNormal action distribution, not a composite one")
        last = actor._last_module
        if isinstance(last, ProbabilisticTensorDictModule):
            return last
    raise TypeError(
        f"CausalSACLoss needs a probabilistic actor (ProbabilisticActor / ProbabilisticTensorDictSequential), "
        f"got {type(actor).__name__}"
    )


def action_dim_of(loss: SACLoss) -> int | None:
    """``dim A`` of a SAC loss, from its ``action_spec`` or its actor's spec (None when neither says)."""
    for spec in (getattr(loss, "_action_spec", None), getattr(loss.actor_network, "spec", None)):
        if spec is not None and hasattr(spec, "keys"):  # a Composite: its action entry
            spec = spec.get(loss.tensor_keys.action, None) if loss.tensor_keys.action in spec.keys(True) else None
        shape = getattr(spec, "shape", None)
        if shape is not None and len(shape):
            return int(shape[-1])
    return None


class CausalSACLoss(SACLoss):
    """TorchRL's SAC loss with ACE's causality-aware entropy (paper Eq. 2-3).

    Every ``log pi(a|s)`` that :class:`~torchrl.objectives.SACLoss` computes (the actor
    loss ``alpha log pi - min Q``, the soft target ``min Q' - alpha log pi'`` of v2, the
    value target of v1, and the temperature loss ``-log alpha (log pi + H_target)``, which
    SACLoss feeds with the actor's log-prob) becomes ``sum_i w_i log pi(a_i|s)``; the
    reported ``entropy`` is its negative, ``target_entropy`` stays ``-dim A`` ("auto").
    Nothing of SACLoss's computation is copied: :meth:`actor_loss`,
    :meth:`_compute_target_v2` and :meth:`value_loss` call SACLoss's under a context in
    which the actor's distribution is a :class:`CausalTanhNormal` carrying the current
    weights (the actor's ``distribution_class`` is swapped for the duration of the call
    and restored after it, also on an error; the collector's sampling outside the loss
    is untouched; do not run the same actor in another thread during a loss call).

    Args:
        actor_network: a probabilistic actor whose distribution is
            :class:`~torchrl.modules.TanhNormal` (or a :class:`CausalTanhNormal` subclass)
            over one action vector.
        qvalue_network: the Q-value network, as :class:`~torchrl.objectives.SACLoss`'s.
        *args: the rest of :class:`~torchrl.objectives.SACLoss`'s positional arguments.
        **kwargs: the rest of :class:`~torchrl.objectives.SACLoss`'s keyword arguments.
        causal_weights: where ``w`` comes from, read at each call: an :class:`ace_plug.ACE`
            (its ``.weights``), an :class:`ace_plug.CausalWeights` (its ``.weights``), a
            fixed tensor / array of shape ``(dim A,)``, or None (``w = 1``: SACLoss's
            values). Assignable later (``loss.causal_weights = ace``).
        tanh_correction: ``"exact"`` (TorchRL's, default) or ``"authors"`` (the released ACE
            code's ``log(scale (1 - tanh(u)^2) + 1e-6)``, :class:`CausalTanhNormal`), in every
            log-prob of the loss.

    Raises:
        TypeError: the actor's distribution is not a TanhNormal.
        ValueError: at a call, weights that are not finite or not of shape ``(dim A,)``.
    """

    def __init__(self, actor_network: ProbabilisticTensorDictSequential, qvalue_network: Any, *args: Any,
                 causal_weights: WeightsSource = None, tanh_correction: str = "exact", **kwargs: Any) -> None:
        if tanh_correction not in TORCHRL_TANH_CORRECTIONS:
            raise ValueError(f"tanh_correction must be one of {TORCHRL_TANH_CORRECTIONS}, got {tanh_correction!r}")
        prob = _probabilistic_module(actor_network)
        dist_class = prob.distribution_class
        if not (dist_class is TanhNormal or isinstance(dist_class, type) and issubclass(dist_class, CausalTanhNormal)):
            raise TypeError(
                f"CausalSACLoss weights TanhNormal's per-dimension log-probabilities: the actor's distribution_class "
                f"must be torchrl.modules.TanhNormal or a subclass of CausalTanhNormal, got {dist_class!r}"
            )
        super().__init__(actor_network, qvalue_network, *args, **kwargs)
        self.__dict__["_prob_module"] = prob  # not a submodule: its params are the actor's
        self.__dict__["_causal_class"] = CausalTanhNormal if dist_class is TanhNormal else dist_class
        self.__dict__["tanh_correction"] = tanh_correction
        self.causal_weights = causal_weights

    @property
    def weights(self) -> torch.Tensor | None:
        """The causal weights used now: float tensor ``(dim A,)``; None without a source (SACLoss's values)."""
        source = self.causal_weights
        if source is None:
            return None
        raw = source.weights if isinstance(source, (ACE, CausalWeights)) else source
        w = torch.as_tensor(np.asarray(raw, dtype=np.float32) if not isinstance(raw, torch.Tensor) else raw)
        w = w.detach().to(device=self.log_alpha.device, dtype=torch.float32)
        action_dim = action_dim_of(self)
        expected = (action_dim,) if action_dim is not None else (w.numel(),)
        if w.shape != expected or not bool(torch.isfinite(w).all()):
            raise ValueError(f"causal weights must be finite with shape {expected}, got shape {tuple(w.shape)}: {w.tolist()}")
        return w

    @contextmanager
    def _causal_distribution(self) -> Iterator[None]:
        weights = self.weights
        if weights is None and self.tanh_correction == "exact":  # no source: SACLoss's own distribution
            yield
            return
        prob = self._prob_module
        original = prob.distribution_class
        prob.distribution_class = partial(self._causal_class, causal_weights=weights,
                                          tanh_correction=self.tanh_correction)
        try:
            yield
        finally:
            prob.distribution_class = original

    def actor_loss(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """SACLoss's actor loss with ``log pi`` weighted (Eq. 2); its ``log_prob`` feeds the temperature loss."""
        with self._causal_distribution():
            return super().actor_loss(tensordict)

    def _compute_target_v2(self, tensordict: TensorDictBase) -> torch.Tensor:
        """SACLoss's soft target ``r + gamma (min Q' - alpha sum_i w_i log pi(a'_i|s'))`` (T_c, Eq. 3)."""
        with self._causal_distribution():
            return super()._compute_target_v2(tensordict)

    def value_loss(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """SACLoss's v1 value loss, its target ``min Q - alpha log pi`` weighted."""
        with self._causal_distribution():
            return super().value_loss(tensordict)


# ---------------------------------------------------------------------- (2) feeding D_c
def tensordict_transitions(
    td: TensorDictBase,
    *,
    obs_key: NestedKey = "observation",
    action_key: NestedKey = "action",
    reward_key: NestedKey = ("next", "reward"),
    mask_key: NestedKey | None = ("collector", "mask"),
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The ``(s_t, a_t, r_t)`` rows of a collector's TensorDict, as float64 arrays ``(n, S)``, ``(n, A)``, ``(n,)``.

    Shapes: ``[frames]`` (a single env, or ``collector.rollout`` flattened) gives the rows
    in order; ``[envs, time]`` (a batched env, ``split_trajs=True`` padding) gives them
    time-major (all envs at t=0, then t=1, ...), so D_c's rolling window drops the oldest
    steps first (with ``split_trajs=True`` the rows are trajectories: step t of each). The time dim is the one named ``"time"`` (TorchRL's collectors name it),
    else the last; the other dims are flattened. Rows where
    ``mask_key`` (a boolean ``[*batch]`` entry, the collector's ``("collector", "mask")``
    of padded trajectories) is False are dropped; an absent mask key keeps every row.
    Observations with more than one feature dim are flattened per row.

    Raises:
        KeyError: naming the missing key and the keys present.
        ValueError: a reward that is not one number per row, a mask that is not boolean
            of the batch shape, or a TensorDict without a batch dimension.
    """
    if td.batch_dims < 1:
        raise ValueError(f"the TensorDict needs a batch dimension ([frames] or [envs, time]), got batch_size {tuple(td.batch_size)}")
    present = td.keys(include_nested=True, leaves_only=True)
    for name, key in (("obs_key", obs_key), ("action_key", action_key), ("reward_key", reward_key)):
        if key not in present:
            raise KeyError(f"{name}={key!r} is not in the TensorDict; its keys are {sorted(map(str, present))}")
    if td.batch_dims > 1:  # time first, then everything else: time-major rows
        try:
            names = list(td.names)
        except (AttributeError, RuntimeError, ValueError):  # a TensorDict type without dim names
            names = []
        time_dim = names.index("time") if "time" in names else td.batch_dims - 1
        td = td.permute(time_dim, *(d for d in range(td.batch_dims) if d != time_dim))
    batch = td.batch_size
    flat = td.reshape(-1)
    obs = flat.get(obs_key).reshape(flat.shape[0], -1)
    action = flat.get(action_key).reshape(flat.shape[0], -1)
    reward = flat.get(reward_key)
    if reward.numel() != flat.shape[0]:
        raise ValueError(
            f"reward_key={reward_key!r} has shape {tuple(td.get(reward_key).shape)} for batch {tuple(batch)}: "
            "expected one reward per row ([*batch] or [*batch, 1])"
        )
    reward = reward.reshape(-1)
    if mask_key is not None and mask_key in present:
        mask = flat.get(mask_key)
        if mask.dtype != torch.bool or mask.numel() != flat.shape[0]:
            raise ValueError(
                f"mask_key={mask_key!r} must be boolean with one value per row (batch {tuple(batch)}), "
                f"got dtype {mask.dtype} and shape {tuple(td.get(mask_key).shape)}"
            )
        keep = mask.reshape(-1)
        obs, action, reward = obs[keep], action[keep], reward[keep]

    def to_np(t: torch.Tensor) -> np.ndarray:
        return t.detach().to("cpu", torch.float64).numpy()

    return to_np(obs), to_np(action), to_np(reward)


def observe_tensordict(
    target: ACE | CausalWeights,
    td: TensorDictBase,
    *,
    obs_key: NestedKey = "observation",
    action_key: NestedKey = "action",
    reward_key: NestedKey = ("next", "reward"),
    mask_key: NestedKey | None = ("collector", "mask"),
) -> bool:
    """Add a collector batch's transitions to D_c and refit when due (paper Algorithm 1, D_c).

    ``target`` is an :class:`ace_plug.ACE` (``observe``) or an :class:`ace_plug.CausalWeights`
    (``add`` then ``maybe_refit``). Keys and shapes as :func:`tensordict_transitions`.

    Returns:
        True when new weights arrived during this call.
    """
    if not isinstance(target, (ACE, CausalWeights)):
        raise TypeError(f"target must be an ace_plug.ACE or an ace_plug.CausalWeights, got {type(target).__name__}")
    obs, action, reward = tensordict_transitions(td, obs_key=obs_key, action_key=action_key,
                                                 reward_key=reward_key, mask_key=mask_key)
    if isinstance(target, ACE):
        return target.observe(obs, action, reward)
    target.add(obs, action, reward)
    return target.maybe_refit()


# ---------------------------------------------------------------------- (3) the soft reset
def _flat_name(key: tuple[str, ...] | str) -> str:
    return "/".join(key) if isinstance(key, tuple) else key  # "." is not allowed in a parameter name


class FunctionalParams(nn.Module):
    """A module view of a TorchRL loss's functional parameters, so that :func:`ace_plug.soft_reset` resets them.

    Its parameters *are* the leaves of ``params`` (a ``TensorDictParams`` such as
    ``loss.qvalue_network_params``) that are parameters of ``template``: Parameters are
    registered as they are, the detached copies of target parameters as Parameters sharing
    their storage, so an in-place blend (Eq. 4) changes the loss's tensors. The template's
    buffers (e.g. BatchNorm statistics) are left out, as :func:`ace_plug.soft_reset` never
    changes buffers. ``reset_parameters()`` draws a fresh initialisation of ``template``
    (each submodule's ``reset_parameters()``, :func:`ace_plug.dormancy.fresh_init`) per
    member of a stacked ensemble (``members``: the leading dim of ``params``, e.g.
    ``num_qvalue_nets``), which is how :func:`~ace_plug.dormancy.fresh_init` makes
    ``phi`` of this view; ``orthogonal_init_`` does the same with
    :func:`~ace_plug.dormancy.orthogonal_init` (the authors' init, ``init_fn=orthogonal_init``).

    Args:
        params: the loss's parameters (``TensorDictParams``), keys as the template's.
        template: a module with the same parameter structure (one member), e.g.
            ``loss.qvalue_network``.
        members: None for unstacked parameters, else the size of their leading dim.
    """

    def __init__(self, params: TensorDictBase, template: nn.Module, members: int | None = None) -> None:
        super().__init__()
        self.__dict__["_template"] = template  # not a submodule: its own parameters are not the loss's
        self.members = members
        self._keys: list[tuple[str, ...]] = []
        template_params = {_flat_name(k): v for k, v in _leaf_items(_template_params(template))}
        for key, value in _leaf_items(params):
            name = _flat_name(key)
            if name not in template_params:
                raise ValueError(f"params entry {key!r} is not a parameter or buffer of the template {type(template).__name__}")
            expected = template_params[name].shape if members is None else (members, *template_params[name].shape)
            if tuple(value.shape) != tuple(expected):
                raise ValueError(f"params entry {key!r} has shape {tuple(value.shape)}, expected {tuple(expected)}")
            if not isinstance(template_params[name], nn.Parameter):
                continue  # a buffer (e.g. BatchNorm statistics): a soft reset never changes buffers
            p = value if isinstance(value, nn.Parameter) else nn.Parameter(value, requires_grad=False)
            self.register_parameter(name, p)
            self._keys.append(key if isinstance(key, tuple) else (key,))

    def _draw(self, init_fn: Any) -> None:
        template: nn.Module = self.__dict__["_template"]
        n = 1 if self.members is None else self.members
        fresh = [fresh_init(template, init_fn=init_fn) for _ in range(n)]  # global RNG: seeded by soft_reset
        with torch.no_grad():
            for key in self._keys:
                name = _flat_name(key)
                values = [m.get_submodule(".".join(key[:-1])) if len(key) > 1 else m for m in fresh]
                drawn = [getattr(v, key[-1]).detach() for v in values]
                own = getattr(self, name)
                own.copy_(drawn[0] if self.members is None else torch.stack(drawn))

    def reset_parameters(self) -> None:
        """Fresh parameters: the template's default initialisation, one draw per member."""
        self._draw(None)

    def orthogonal_init_(self, gain: float = 1.0) -> None:
        """Fresh parameters by :func:`~ace_plug.dormancy.orthogonal_init` (per member)."""
        self._draw(partial(orthogonal_init, gain=gain))


def _template_params(module: nn.Module) -> TensorDictBase:
    """``TensorDict.from_module(module)``: the parameter and buffer tree TorchRL's losses use."""
    from tensordict import TensorDict

    return TensorDict.from_module(module)


def _leaf_items(td: TensorDictBase) -> list[tuple[Any, torch.Tensor]]:
    return list(td.items(include_nested=True, leaves_only=True))


def reset_groups(loss: SACLoss, qvalue_optimizer: torch.optim.Optimizer | None = None) -> list[ResetGroup]:
    """The critics of ``loss`` as an :class:`ace_plug.dormancy.ResetGroup` for ACE's reset.

    The group's module is a :class:`FunctionalParams` over ``loss.qvalue_network_params``
    (its optimiser ``qvalue_optimizer``), its target one over
    ``loss.target_qvalue_network_params`` (when the loss has target critics,
    ``delay_qvalue=True``, SACLoss's default); a v1 loss's value network is a second group.
    Soft-resetting the group blends the loss's own critic tensors in place (Eq. 4).
    ``qvalue_optimizer`` holds the critics' (and a v1 value network's) parameters: at a
    reset their state in it is cleared; parameters it does not hold are skipped.
    """
    n = int(loss.num_qvalue_nets)
    groups: list[ResetGroup] = []
    pairs: list[tuple[str, int | None]] = [("qvalue_network", n)]
    if getattr(loss, "_version", 2) == 1:
        pairs.append(("value_network", None))
    for name, members in pairs:
        template = getattr(loss, name)
        online = FunctionalParams(getattr(loss, f"{name}_params"), template, members)
        targets = []
        if getattr(loss, f"delay_{name.split('_')[0]}", False):
            targets.append(FunctionalParams(loss._modules[f"target_{name}_params"], template, members))
        groups.append(ResetGroup(online, qvalue_optimizer, targets))
    return groups


def make_ace(
    loss: SACLoss,
    actor_optimizer: torch.optim.Optimizer | None,
    qvalue_optimizer: torch.optim.Optimizer | None,
    **ace_options: Any,
) -> ACE:
    """An :class:`ace_plug.ACE` for a TorchRL SAC loss: causal weights plus the reset of its networks.

    The policy is ``loss.actor_network`` (its gradient dormancy drives eta; TorchRL keeps
    the actor's own Parameters in ``loss.actor_network_params``, so resetting the module
    resets the loss's actor); the critics and their targets come from :func:`reset_groups`.
    ``ace_options`` go to :class:`ace_plug.ACE` (``causal_sample_size``, ``causal_interval``,
    ``reset_interval``, ``reset_start``, ``tau``, ``eta_max``, ``generator``, ...).

    Raises:
        ValueError: a loss with a target actor (``delay_actor=True``; not supported), or one
            whose actor parameters are not the actor module's own.
    """
    if getattr(loss, "delay_actor", False):
        raise ValueError("make_ace: a loss with a target actor (delay_actor=True) is not supported; SAC's default is False")
    actor = loss.actor_network
    own = {id(p) for p in actor.parameters()}
    loss_actor = [p for _, p in _leaf_items(loss.actor_network_params) if isinstance(p, nn.Parameter)]
    if not loss_actor or any(id(p) not in own for p in loss_actor):
        raise ValueError("make_ace: loss.actor_network_params are not the actor module's own parameters; "
                         "resetting the module would not reset the loss's actor")
    action_dim = ace_options.pop("action_dim", None) or action_dim_of(loss)
    if action_dim is None:
        raise ValueError("make_ace: the loss has no action_spec and its actor no spec; pass action_dim=")
    return ACE(action_dim, actor, actor_optimizer, others=reset_groups(loss, qvalue_optimizer), **ace_options)
