"""The named sets of ACE's values: the paper's table and the authors' released code.

A leaf module (it imports nothing of ace_plug), so that :mod:`ace_plug.dormancy`
(:meth:`~ace_plug.dormancy.DormancyGuidedReset.authors_defaults`), :class:`ace_plug.ACESettings`
and the agents read the one table without importing each other.
"""

from __future__ import annotations

from typing import Any

__all__ = ["ACE_PRESETS", "AUTHORS_CAUSAL_METHOD", "RESET_INITS", "preset_values"]

#: ``reset_init``: the fresh network of a soft reset drawn by each layer's
#: ``reset_parameters()`` (PyTorch's default) or orthogonally (gain 1, zero bias, the authors').
RESET_INITS: tuple[str, ...] = ("default", "orthogonal")

#: The estimator of the authors' preset: their unconstrained DirectLiNGAM with the
#: causal-learn adaptive lasso (``authors-lingam``, :mod:`ace_plug.causal.estimators`).
AUTHORS_CAUSAL_METHOD: str = "authors-lingam"

#: The named sets of ACE values: what each sets over :class:`ACESettings`' defaults (the
#: paper's table). ``authors`` is the released code (``model/algorithm.py``,
#: ``model/dormant_utils.py``, ``main_causal.py``): the reset every 100,000 updates counted
#: from 0 after update 5,000 (``updates % 100000 == 0 and updates > 5000``), tau 0.05 with a
#: strict ``<``, eta in [0.1, 0.8], orthogonal fresh init and a fresh init of the target's
#: own, blocking causal fits with their estimator. The reset counts are in the authors'
#: updates; :func:`preset_values` converts them to policy updates for a policy delay.
ACE_PRESETS: dict[str, dict[str, Any]] = {
    "paper": {},
    "authors": {
        "causal_method": AUTHORS_CAUSAL_METHOD,
        "causal_sync": True,
        "reset_interval": 100_000,
        "reset_start": 5_001,
        "reset_zero_based": True,
        "dormancy_tau": 0.05,
        "dormancy_strict": True,
        "eta_min": 0.1,
        "eta_max": 0.8,
        "reset_init": "orthogonal",
        "target_reset": "own",
    },
}


def preset_values(name: str, policy_delay: int = 1) -> dict[str, Any]:
    """The values preset ``name`` sets, its reset schedule in policy updates of a backbone
    that updates the policy every ``policy_delay``-th update.

    The authors count every update from 0 and reset at update 100,000 after update 5,000;
    with the policy updated every ``d``-th update, their update ``n`` is policy update
    ``n / d``: interval ``100,000 / d``, first due after policy update ``5,000 / d``.

    Example:
        >>> v = preset_values("authors", policy_delay=2)
        >>> v["reset_interval"], v["reset_start"], v["reset_zero_based"]
        (50000, 2501, True)
        >>> preset_values("paper")
        {}
    """
    if name not in ACE_PRESETS:
        raise ValueError(f"unknown ACE preset {name!r}; choose one of {tuple(ACE_PRESETS)}")
    if int(policy_delay) < 1:
        raise ValueError(f"policy_delay must be >= 1, got {policy_delay}")
    values = dict(ACE_PRESETS[name])
    d = int(policy_delay)
    if "reset_interval" in values:
        values["reset_interval"] = max(1, values["reset_interval"] // d)
    if "reset_start" in values:
        values["reset_start"] = (values["reset_start"] - 1) // d + 1
    return values
