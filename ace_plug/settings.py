"""ACE's settings in one object, with the paper's and the authors' values in one table.

:class:`ACESettings` holds what ACE adds to a backbone's hyperparameters: the causal
weights' estimator and schedule (Section 3.1, Eq. 1: ``N_c``, ``I``, the softmax
temperature) and the gradient-dormancy-guided reset's schedule and factor (Definitions
3.1-3.2, Eq. 4: the interval, tau, the clip of eta, the fresh initialisation). Its
defaults are the paper's hyperparameter table (Appendix D); :data:`ACE_PRESETS` holds the
named sets (``paper``, ``authors``: the released code as read, ``docs/paper-vs-code.md``);
:meth:`ACESettings.build` (or ``ACE(..., settings=s)``) makes the :class:`~ace_plug.ACE`
object of a given actor, optimiser, reset groups and targets. Every reference agent, the
stable-baselines3 drop-in and its callback take their ACE values from here.

The class is defined next to :class:`~ace_plug.ACE` (:mod:`ace_plug.ace`), which is built
from it, and the table in the leaf :mod:`ace_plug.presets`; this module is where both are
imported from, as before.

Example:
    >>> s = ACESettings.preset("authors", policy_delay=2)
    >>> s.reset_interval, s.reset_start, s.dormancy_tau, s.eta_min   # the authors' 100,000 updates at delay 2
    (50000, 2501, 0.05, 0.1)
    >>> import torch
    >>> actor = torch.nn.Linear(4, 6)
    >>> ace = ACESettings(reset_interval=10).build(3, actor, torch.optim.Adam(actor.parameters()))
    >>> ace.ace_reset.interval, ace.causal_tracker.interval
    (10, 10000)
    >>> ace.close()
"""

from __future__ import annotations

from ace_plug.ace import ACESettings
from ace_plug.presets import ACE_PRESETS, AUTHORS_CAUSAL_METHOD, RESET_INITS, preset_values

__all__ = ["ACESettings", "ACE_PRESETS", "RESET_INITS", "AUTHORS_CAUSAL_METHOD", "preset_values"]
