"""ace-plug: the ACE method (ICML 2024) as plug-ins for any reinforcement-learning code.

Three backbone-independent pieces (paper Section 3):

* causal weights of each action dimension on the reward (:mod:`ace_plug.causal`),
* the causality-aware entropy that weights each dimension's entropy by them
  (:mod:`ace_plug.entropy`, Eq. 2),
* the gradient-dormancy-guided soft reset of any ``torch.nn.Module``
  (:mod:`ace_plug.dormancy`, Definitions 3.1-3.2 and Eq. 4).

:class:`ACE` (:mod:`ace_plug.ace`) composes the three for any training loop;
:class:`ACESettings` (:mod:`ace_plug.settings`) holds its settings, with the paper's and
the authors' values, and builds one.

Adapters to other libraries are optional subpackages that import only ``ace_plug`` and their
library, never imported by ``import ace_plug``: :mod:`ace_plug.sb3` (stable-baselines3's
``ACESAC``, ``ace(TQC)``, ``ACECallback``; ``pip install 'ace-plug[sb3]'``).
"""

from ace_plug.ace import ACE
from ace_plug.causal import (
    ActionEffectsFit,
    CausalFitError,
    CausalWeights,
    FitRecord,
    causal_weights,
    estimate_action_effects,
    fit_action_effects,
)
from ace_plug.dormancy import (
    DormancyGuidedReset,
    ResetEvent,
    activation_dormant_ratio,
    gradient_dormancy,
    gradient_dormancy_by_layer,
    soft_reset,
)
from ace_plug.entropy import (
    SquashedGaussianSample,
    causal_entropy,
    causal_log_prob,
    squashed_gaussian,
    squashed_gaussian_log_prob,
)
from ace_plug.noise import (
    AwakenSchedule,
    awaken_std,
    causal_noise_std,
    exploitation_lambda,
    linear_decay,
    perturb_factor,
)
from ace_plug.settings import ACE_PRESETS, ACESettings
from ace_plug.wrappers import CausalWeightTracker, VectorCausalWeightTracker

__version__ = "0.1.0"

__all__ = [
    # the three plug-ins composed (ace_plug.ace)
    "ACE",
    "ACESettings",
    "ACE_PRESETS",
    # causality-aware entropy (ace_plug.entropy)
    "SquashedGaussianSample",
    "causal_entropy",
    "causal_log_prob",
    "squashed_gaussian",
    "squashed_gaussian_log_prob",
    # gradient dormancy and the soft reset (ace_plug.dormancy)
    "DormancyGuidedReset",
    "ResetEvent",
    "activation_dormant_ratio",
    "gradient_dormancy",
    "gradient_dormancy_by_layer",
    "soft_reset",
    # causal weights (ace_plug.causal, ace_plug.wrappers)
    "ActionEffectsFit",
    "CausalFitError",
    "CausalWeights",
    "CausalWeightTracker",
    "FitRecord",
    "VectorCausalWeightTracker",
    "causal_weights",
    "estimate_action_effects",
    "fit_action_effects",
    # DrM-style noise scaling and dormancy-driven schedules (ace_plug.noise)
    "AwakenSchedule",
    "awaken_std",
    "causal_noise_std",
    "exploitation_lambda",
    "linear_decay",
    "perturb_factor",
]
