"""Additions to ace_plug.ACE made for the DrM and stable-baselines3 agents (issue 11.1)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from ace_plug import ACE
from ace_plug.synthetic import synthetic_transitions

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_wait_collects_a_background_fit_into_the_weights() -> None:
    s, a, r, _ = synthetic_transitions(300, state_dim=4, action_dim=3, seed=0)
    with ACE(3, causal_sample_size=300, causal_interval=300, reset=False, causal_method="reward-ols",
             causal_options={"background": True}) as ace:
        assert ace.causal_tracker.background
        assert not ace.wait(1.0)  # nothing pending yet
        assert not ace.observe(s, a, r)  # D_c full: the fit starts in the worker, no weights yet
        assert ace.wait(60.0)  # the fit lands: ACE's weights are the tracker's, not the old ones
        want = torch.as_tensor(ace.causal_tracker.weights)
        assert torch.equal(ace.weights, want) and not torch.equal(want, torch.ones(3))
        np.testing.assert_allclose(float(ace.weights.sum()), 3.0, rtol=1e-5)
        assert not ace.wait(1.0)  # collected: nothing pending
    with ACE(3, reset=False, causal=False) as plain:
        assert not plain.wait()
