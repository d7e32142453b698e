"""Causal weights of the action dimensions on the reward (ACE paper Section 3.1, Appendix D).

* :func:`estimate_action_effects` / :func:`fit_action_effects`: ``B_{a->r|s}`` from
  transitions, by DirectLiNGAM, DAGMA, the fast ``"reward-row"`` estimator (DirectLiNGAM's
  reward row under "the reward has no children", :func:`adaptive_lasso_row`), its
  least-squares variant ``"reward-ols"``, or ``"authors-lingam"``, what the authors'
  released code computes (unconstrained DirectLiNGAM, causal-learn's shrunk adaptive
  lasso on the raw data, :func:`authors_lingam_effects`).
* :func:`causal_weights`: ``w = softmax(B / T) * dim A``, the ``w_i`` of Eq. 2.
* :class:`CausalWeights`: the rolling local buffer D_c with periodic (background) refits,
  for any training loop; it counts the fits whose weights came out all 1
  (:func:`is_uniform`: ACE's entropy is then plain SAC's). The gymnasium wrappers are in
  :mod:`ace_plug.wrappers`.

Example:
    >>> from ace_plug.causal import causal_weights
    >>> causal_weights([0.0, 0.0]).tolist()
    [1.0, 1.0]
"""

from ace_plug.causal.estimators import (
    DATA_REASONS,
    ESTIMATORS,
    ActionEffectsFit,
    CausalFitError,
    adaptive_lasso_row,
    authors_lingam_effects,
    causal_weights,
    estimate_action_effects,
    fit_action_effects,
    shrunk_adaptive_lasso,
)
from ace_plug.causal.tracker import UNIFORM_ATOL, CausalWeights, FitRecord, is_uniform, weight_spread
from ace_plug.causal.worker import FitWorker, WorkerOutcome

__all__ = [
    "DATA_REASONS",
    "ESTIMATORS",
    "UNIFORM_ATOL",
    "ActionEffectsFit",
    "CausalFitError",
    "CausalWeights",
    "FitRecord",
    "FitWorker",
    "WorkerOutcome",
    "adaptive_lasso_row",
    "authors_lingam_effects",
    "causal_weights",
    "estimate_action_effects",
    "fit_action_effects",
    "is_uniform",
    "shrunk_adaptive_lasso",
    "weight_spread",
]
