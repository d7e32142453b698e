"""The causal exploration noise of the stable-baselines3 drop-in: :class:`CausalActionNoise`, an
SB3 ``ActionNoise`` whose per-dimension std follows the causal weights (what ACE changes in
TD3 and DDPG, whose actors are deterministic)."""

from __future__ import annotations

import copy
import math
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.noise import NormalActionNoise

from ace_plug.noise import causal_noise_std

__all__ = ["CausalActionNoise", "as_causal_noise", "attach_noise"]


class CausalActionNoise(NormalActionNoise):
    """Gaussian action noise whose per-dimension std follows the causal weights (ACE, Appendix
    "ACE for visual RL"; the TD3 / DDPG counterpart of the causality-aware entropy, Eq. 2).

    A draw is ``N(mean, std)`` with ``std = causal_noise_std(sigma, w)`` for a scalar
    ``sigma`` and ``std = sigma * causal_noise_std(1, w)`` for a per-dimension ``sigma``: the
    mean std is kept, dimensions with a larger causal weight explore more. With ``w = 1``
    (before the first fit) a draw is SB3's :class:`~stable_baselines3.common.noise.NormalActionNoise`,
    bit for bit (same ``np.random.normal`` call on the same arrays).

    Args:
        mean: the noise mean, shape ``(dim A,)`` (SB3's ``mean``).
        sigma: the base std: a float or an array of shape ``(dim A,)`` (SB3's ``sigma``).
        weights: where the weights come from: None (all 1), an array ``(dim A,)``, or any
            object with a ``.weights`` attribute read at every draw: a
            :class:`ace_plug.CausalWeights`, an :class:`ace_plug.ACE` (``ACETD3`` and
            :class:`ACECallback` attach their ``ace`` object).
        dtype: dtype of the draws.
        min_std: as in :func:`ace_plug.causal_noise_std` (for a per-dimension ``sigma``
            the bounds are in units of ``sigma``).
        max_std: as in :func:`ace_plug.causal_noise_std`, in the same units.
        preserve_mean: as in :func:`ace_plug.causal_noise_std`.

    Pickling (SB3's ``save``) and ``copy.deepcopy`` (SB3's ``VectorizedActionNoise``): a
    pickle keeps the last weights read and drops the source (the model re-attaches its
    ``ace`` on load); a deep copy shares the source.

    Example:
        >>> import numpy as np
        >>> noise = CausalActionNoise(np.zeros(3), 0.3, weights=np.array([2.0, 0.5, 0.5]))
        >>> np.round(noise.std(), 3).tolist()
        [0.6, 0.15, 0.15]
    """

    def __init__(
        self,
        mean: np.ndarray[Any, Any],
        sigma: float | np.ndarray[Any, Any],
        weights: Any = None,
        *,
        dtype: Any = np.float32,
        min_std: float = 0.0,
        max_std: float = math.inf,
        preserve_mean: bool = True,
    ) -> None:
        super().__init__(mean, sigma, dtype=dtype)  # type: ignore[arg-type]
        self.options: dict[str, Any] = {"min_std": float(min_std), "max_std": float(max_std), "preserve_mean": bool(preserve_mean)}
        self.source: Any = weights if hasattr(weights, "weights") else None
        dim = int(np.size(mean))
        self._weights = (np.ones(dim, dtype=np.float64) if weights is None or self.source is not None
                         else np.asarray(weights, dtype=np.float64).reshape(-1))
        if self._weights.shape != (dim,):
            raise ValueError(f"weights must have shape ({dim},) like mean, got {self._weights.shape}")
        self._source_weights: Any = None  # the source's last weights object (ACE swaps it at a refit)
        self._std_for: np.ndarray[Any, Any] | None = None
        self._std: np.ndarray[Any, Any] | None = None

    def current_weights(self) -> np.ndarray[Any, Any]:
        """The causal weights of the next draw (float64, ``(dim A,)``)."""
        if self.source is not None:
            w = self.source.weights
            if w is not self._source_weights:  # ACE.weights is one tensor until the next fit: convert once
                self._source_weights = w
                w = w.detach().cpu().numpy() if isinstance(w, th.Tensor) else np.asarray(w)
                self._weights = np.asarray(w, dtype=np.float64).reshape(-1)
        return self._weights

    def std(self) -> np.ndarray[Any, Any]:
        """The per-dimension std of the next draw (recomputed only when the weights change)."""
        w = self.current_weights()
        if self._std is not None and w is self._std_for:
            return self._std
        if self._std is None or self._std_for is None or not np.array_equal(w, self._std_for):
            sigma = np.asarray(self._sigma, dtype=np.float64)
            if sigma.ndim == 0:
                self._std = causal_noise_std(float(sigma), w, **self.options)
            else:
                self._std = sigma * causal_noise_std(1.0, w, **self.options)
        self._std_for = w
        return self._std

    def __call__(self) -> np.ndarray[Any, Any]:
        return np.random.normal(self._mu, self.std()).astype(self._dtype)

    def sample(self, n: int) -> np.ndarray[Any, Any]:
        """``n`` draws at once, shape ``(n, dim A)``, from NumPy's global RNG like ``__call__``
        (the first row is what ``__call__`` would have drawn)."""
        return np.random.normal(self._mu, self.std(), size=(int(n), *np.shape(self._mu))).astype(self._dtype)

    def __repr__(self) -> str:
        return f"CausalActionNoise(mu={self._mu}, sigma={self._sigma}, weights={self.current_weights()})"

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        if state.get("source") is not None:
            state["_weights"] = self.current_weights().copy()
        state["source"] = state["_source_weights"] = None  # a tracker may own a worker; the model re-attaches
        return state

    def __deepcopy__(self, memo: dict[int, Any]) -> CausalActionNoise:
        new = object.__new__(type(self))
        new.__dict__.update({k: v if k == "source" else copy.deepcopy(v, memo) for k, v in self.__dict__.items()})
        return new


def as_causal_noise(noise: Any, action_space: Any) -> CausalActionNoise:
    """The model's exploration noise as a :class:`CausalActionNoise` (TD3 / DDPG with ``causal=True``).

    None gets ``sigma = 0.1`` (the TD3 paper's exploration std, Fujimoto et al. 2018; SB3's
    TD3 has no noise by default); a ``NormalActionNoise`` keeps its mean and sigma.
    """
    if isinstance(noise, CausalActionNoise):
        return noise
    dim = int(np.prod(action_space.shape))
    if noise is None:
        return CausalActionNoise(np.zeros(dim), 0.1 * np.ones(dim))
    if isinstance(noise, NormalActionNoise):
        return CausalActionNoise(noise._mu, noise._sigma, dtype=noise._dtype)
    raise TypeError(
        f"causal=True scales the exploration noise by the causal weights: pass action_noise=None, a "
        f"NormalActionNoise or a CausalActionNoise, got {type(noise).__name__} (or use causal=False)"
    )


def attach_noise(noise: Any, source: Any) -> None:
    """Make a :class:`CausalActionNoise` (or each of a ``VectorizedActionNoise``'s) read ``source.weights``."""
    for n in getattr(noise, "noises", [noise]):
        if isinstance(n, CausalActionNoise) and source is not None:
            n.source = source
