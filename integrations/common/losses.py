"""Losses shared by several reference agents (BAC's and DrM's value regressions)."""

from __future__ import annotations

import torch

__all__ = ["expectile_loss"]


def expectile_loss(prediction: torch.Tensor, target: torch.Tensor, expectile: float = 0.7,
                   dim: int | None = None) -> torch.Tensor:
    """Mean asymmetric squared error ``|tau - 1(u < 0)| * u^2`` with ``u = target - prediction``.

    Residuals where the target lies above the prediction weigh ``tau``, those below weigh
    ``1 - tau``, so for ``tau > 0.5`` the minimiser is an upper expectile of the targets
    (Newey & Powell 1987; IQL's ``L_2^tau``, Kostrikov et al. 2022, Eq. 5). Used by BAC's
    V-function (the exploitation value of the BEE operator) and DrM's exploitation value.

    ``dim``: average over that axis only (``-1``: the batch axis, one loss per agent of a
    population ``(P, B)``); None (default): over everything.

    Raises:
        ValueError: ``expectile`` outside ``(0, 1)``.

    Example:
        >>> expectile_loss(torch.zeros(2), torch.tensor([1.0, -1.0]), 0.7)  # (0.7 * 1 + 0.3 * 1) / 2
        tensor(0.5000)
    """
    if not 0.0 < expectile < 1.0:
        raise ValueError(f"expectile must be in (0, 1), got {expectile}")
    diff = target - prediction
    weight = torch.where(diff > 0, expectile, 1.0 - expectile)
    loss = weight * diff.square()
    return loss.mean() if dim is None else loss.mean(dim=dim)
