"""What the fused agent of a population sees of its members, behind one interface each: their
``ACE`` objects (:class:`PopulationACE`), their replay buffers sampled together
(:class:`PopulationBuffer`), and the fused update's metrics split per member
(:class:`MemberMetrics`, :func:`split_metrics`).

Used by :class:`integrations.common.population.Population`, which re-exports the names.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from typing import Any

import numpy as np
import torch

from integrations.common.buffer import BATCH_FIELDS, Batch, ReplayBuffer, as_batch_tensor
from integrations.common.population_fusion import MemberLink, share_grads

__all__ = ["PopulationACE", "PopulationBuffer", "MemberMetrics", "split_metrics"]


class PopulationACE:
    """The fused agent's ``ace``: the members' :class:`ace_plug.ACE` objects behind the
    calls an agent's update makes (``log_prob`` for SAC's family, ``noise_std`` for TD3's,
    ``after_actor_backward``), and nothing else (each member's own ACE answers for its
    weights, fits, dormancy and resets).

    ``log_prob`` weights member ``k``'s per-dimension log-probabilities by member ``k``'s
    causal weights (Eq. 2, each agent its own ``w``); ``after_actor_backward`` hands the
    fused policy gradients to the members and runs each member's dormancy measurement and
    soft reset (Eq. 4) on its own slice, returning one event (or None) per member (the
    gradients are handed over only at an update where some member measures:
    :meth:`ace_plug.ACE.measures_next`).
    """

    def __init__(self, members: Sequence[Any], actor_links: Sequence[MemberLink]) -> None:
        self.members = list(members)
        self.actor_links = list(actor_links)
        self._ids: list[int] = []
        self._stacked: torch.Tensor | None = None

    @property
    def weights(self) -> torch.Tensor:
        """``(P, dim A)``: each member's causal weights (restacked only after a member refits)."""
        current = [m.weights for m in self.members]
        ids = [id(w) for w in current]
        if ids != self._ids or self._stacked is None:
            self._stacked, self._ids = torch.stack(current), ids
        return self._stacked

    @property
    def updates(self) -> int:
        """Policy updates so far: the members' (in lockstep, so member 0's)."""
        return int(self.members[0].updates)

    @updates.setter
    def updates(self, value: int) -> None:
        for m in self.members:
            m.updates = int(value)

    def noise_std(self, base_std: float, **options: Any) -> torch.Tensor:
        """``(P, 1, dim A)``: each member's causally scaled noise std
        (:meth:`ace_plug.ACE.noise_std`), shaped to broadcast over a ``(P, B, dim A)`` batch."""
        return torch.stack([m.noise_std(base_std, **options) for m in self.members]).unsqueeze(1)

    def log_prob(self, per_dim_log_prob: torch.Tensor, keepdim: bool = False) -> torch.Tensor:
        """``sum_i w_{k,i} log pi_k(a_i|s)`` for every member ``k``: ``(P, B, A)`` -> ``(P, B)``."""
        return (per_dim_log_prob * self.weights.unsqueeze(1)).sum(dim=-1, keepdim=keepdim)

    def after_actor_backward(self) -> list[Any]:
        if any(m.measures_next() for m in self.members):  # only then do the members read their gradients
            share_grads(self.actor_links)
        return [m.after_actor_backward() for m in self.members]

    def close(self) -> None:
        for m in self.members:
            m.close()


class PopulationBuffer:
    """The members' replay buffers sampled together: ``sample`` draws each member's minibatch
    indices from its own buffer's generator (as a ``P = 1`` run draws them) and returns the
    stacked batch ``(P, B, .)``.

    When the members' buffers are plain :class:`ReplayBuffer` s of one shape, their storage
    is moved into one ``(P, capacity, .)`` array per field, each member's buffer keeping a
    view of its row (so its ``add``, ``state_dict`` and ``load_state_dict`` work unchanged):
    a sample is then one gather per field for all members, not ``P`` gathers and a stack.
    Other buffers (RND's :class:`~integrations.common.rnd.IntrinsicRewardBuffer`) are
    sampled one by one and stacked.
    """

    def __init__(self, buffers: Sequence[ReplayBuffer]) -> None:
        self.buffers = list(buffers)
        self.stacked: dict[str, np.ndarray[Any, Any]] | None = None
        shapes = {(b.capacity, b.obs_dim, b.action_dim, b.obs_dtype) for b in self.buffers if type(b) is ReplayBuffer}
        if len(shapes) == 1 and all(type(b) is ReplayBuffer for b in self.buffers):
            self.stacked = {}
            for f in BATCH_FIELDS:
                first = getattr(self.buffers[0], f)
                stacked = np.zeros((len(self.buffers), *first.shape), dtype=first.dtype)
                for k, b in enumerate(self.buffers):  # one member's copy at a time: the peak is one buffer more
                    stacked[k] = getattr(b, f)
                    setattr(b, f, stacked[k])
                self.stacked[f] = stacked
            #: member k's row r is row k * capacity + r of each field's (P * capacity, .) view
            self._offsets = (np.arange(len(self.buffers)) * self.buffers[0].capacity)[:, None]
            self._flat = {f: a.reshape(-1, *a.shape[2:]) for f, a in self.stacked.items()}

    def __len__(self) -> int:
        return min(len(b) for b in self.buffers)

    def sample(self, batch_size: int, device: torch.device | str = "cpu") -> Batch:
        if self.stacked is None:
            batches = [b.sample(batch_size, device) for b in self.buffers]
            return Batch(*(torch.stack(parts) for parts in zip(*batches, strict=True)))
        if any(b.size == 0 for b in self.buffers):
            raise ValueError("cannot sample from an empty replay buffer")
        idx = np.stack([b.rng.integers(0, b.size, size=batch_size) for b in self.buffers])  # ReplayBuffer.sample's draw
        flat = (idx + self._offsets).ravel()
        p = len(self.buffers)
        return Batch(*(as_batch_tensor(self._flat[f].take(flat, axis=0).reshape(p, batch_size, *self._flat[f].shape[1:]),
                                       device) for f in BATCH_FIELDS))


class MemberMetrics(Mapping[str, Any]):
    """Member ``k``'s metrics of a fused update, split only when read: a ``(P,)`` tensor
    gives its ``k``-th entry, a list (per-member reset metrics) its ``k``-th item (None:
    the key is absent), anything else is shared. The loop keeps the last update's metrics
    and reads them at a logged row, so most updates' metrics are never split."""

    __slots__ = ("_metrics", "_k", "_p")

    def __init__(self, metrics: dict[str, Any], k: int, population: int) -> None:
        self._metrics, self._k, self._p = metrics, k, population

    def _per_member(self, value: Any) -> bool:
        if isinstance(value, torch.Tensor):
            return value.dim() == 1 and value.shape[0] == self._p
        return isinstance(value, list) and len(value) == self._p

    def __getitem__(self, key: str) -> Any:
        value = self._metrics[key]
        if not self._per_member(value):
            return value
        item = value[self._k]
        if item is None:
            raise KeyError(key)
        return item

    def __iter__(self) -> Iterator[str]:
        return (key for key, value in self._metrics.items()
                if not (isinstance(value, list) and self._per_member(value) and value[self._k] is None))

    def __len__(self) -> int:
        return sum(1 for _ in self)


def split_metrics(metrics: dict[str, Any], population: int) -> list[MemberMetrics]:
    """One metrics mapping per member from the fused update's (:class:`MemberMetrics`:
    split when read)."""
    return [MemberMetrics(metrics, k, population) for k in range(population)]
