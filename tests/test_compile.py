"""``--compile``: the closed-form update compiled by ``torch.compile`` (inductor) against
the same update run eagerly.

The compiled update must give the eager numbers within float rounding (stated tolerance:
gradients within 2e-5 of their largest entry, parameters and metrics within 1e-5 after
the updates; a wrong term would be off by orders of magnitude more), consume the random
streams identically, fall back to eager with one warning when compiling fails, and resume
across the setting. Every test here uses the same shapes, so inductor compiles once per
worker process (about 20 s) and the later tests reuse its graphs.
"""

from __future__ import annotations

import dataclasses
import shutil
import warnings

import pytest
import torch

from integrations.common import analytic, fast
from integrations.sac_ace import SACAgent, SACConfig
from integrations.sac_ace import train as train_sac
from integrations.td3_ace import TD3Agent, TD3Config
from tests.test_analytic import _assert_same_update, _pair


def _compiled_pair(agent_cls, cfg_cls=SACConfig, **kw):
    """(compiled, eager) agents of one seed and state: ``_pair``'s closed-form agent twice."""
    (a, buf_a), _ = _pair(agent_cls, cfg_cls, **kw)
    (b, buf_b), _ = _pair(agent_cls, cfg_cls, **kw)
    a.forms = analytic.Forms(compiled=True)
    assert a.analytic and b.analytic and not b.forms.compiled
    return (a, buf_a), (b, buf_b)


def test_the_compiled_sac_update_equals_the_eager_one() -> None:
    pair = _compiled_pair(SACAgent, algo="ace")
    _assert_same_update(pair, updates=6)
    assert pair[0][0].forms.compiled  # it did run compiled (no fallback)
    assert all(getattr(pair[0][0].forms, name).is_compiled for name in ("target_value", "critic_grads", "actor_grads"))


def test_the_compiled_td3_update_equals_the_eager_one() -> None:
    pair = _compiled_pair(TD3Agent, TD3Config, algo="ace-td3", policy_delay=2)
    _assert_same_update(pair, updates=6)
    assert pair[0][0].forms.compiled


def test_a_failed_compile_warns_once_and_the_whole_update_runs_eagerly(monkeypatch) -> None:
    def broken(fn, **kw):
        def call(*a, **k):
            raise RuntimeError("no C++ compiler found")
        return call

    monkeypatch.setattr(torch, "compile", broken)
    pair = _compiled_pair(SACAgent, algo="ace")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        _assert_same_update(pair, updates=3, grad_tol=0.0, param_tol=0.0)  # eager: bit for bit
    messages = [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)]
    assert len(messages) == 1 and "the closed-form update (--compile)" in messages[0]
    assert "no C++ compiler found" in messages[0] and "running it eagerly" in messages[0]
    forms = pair[0][0].forms
    assert not forms.compiled and isinstance(forms.group, fast.CompileGroup) and forms.group.failure is not None
    assert not any(getattr(forms, name).is_compiled for name in analytic.COMPILED_FORMS)


def test_what_compile_on_off_and_auto_choose() -> None:
    def agent(**kw):
        cfg = SACConfig(**({"hidden": 16, "batch_size": 8, "device": "cpu", "progress": False} | kw))
        import gymnasium as gym
        import numpy as np

        return SACAgent(4, gym.spaces.Box(-np.ones(2, np.float32), np.ones(2, np.float32)), cfg, torch.device("cpu"))

    assert agent(compile="on").forms.group is not None
    assert agent(compile="off", total_steps=10**6).forms.group is None
    assert agent(compile="auto", total_steps=analytic.AUTO_COMPILE_UPDATES - 1).forms.group is None
    assert agent(compile="auto", total_steps=analytic.AUTO_COMPILE_UPDATES).forms.group is not None
    with pytest.warns(RuntimeWarning, match="--compile on: nothing compiled, the update takes autograd "
                                            r"\(--gradients autograd\)"):
        assert agent(compile="on", gradients="autograd").forms.group is None
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # auto says nothing when it compiles nothing
        assert agent(compile="auto", gradients="autograd", total_steps=10**6).forms.group is None
    with pytest.raises(ValueError, match="compile"):
        SACConfig(compile="always")


def test_a_run_resumes_across_the_compile_settings(tmp_path) -> None:
    """A compiled run's checkpoint resumes eagerly (not refused as a changed setting): it
    follows the compiled continuation of the same checkpoint, and the eager run resumed
    from its own checkpoint, within float rounding."""
    cfg = SACConfig(env="Pendulum-v1", algo="ace", total_steps=250, learning_starts=100, hidden=16, batch_size=24,
                    causal_sample_size=100, causal_interval=100, reset_interval=50, reset_start=0,
                    eval_every=10**6, eval_episodes=1, checkpoint_every=150, log_every=50, progress=False,
                    device="cpu", threads=1, out=str(tmp_path / "c"), compile="on")
    eager_cfg = dataclasses.replace(cfg, compile="off", out=str(tmp_path / "ref"))
    train_sac(dataclasses.replace(cfg, total_steps=150))
    train_sac(dataclasses.replace(eager_cfg, total_steps=150))
    shutil.copytree(tmp_path / "c", tmp_path / "e")
    resumed = train_sac(dataclasses.replace(cfg, resume=True, compile="off", out=str(tmp_path / "e")))
    compiled = train_sac(dataclasses.replace(cfg, resume=True))  # the compiled run goes on compiled
    eager = train_sac(dataclasses.replace(eager_cfg, resume=True))
    a, b, c = resumed["agent"], compiled["agent"], eager["agent"]
    assert b.forms.compiled and not a.forms.compiled and not c.forms.compiled
    assert a.updates == b.updates == c.updates == 150
    for net in ("actor", "critic", "critic_target"):
        for p, q, r in zip(getattr(a, net).parameters(), getattr(b, net).parameters(), getattr(c, net).parameters(),
                           strict=True):
            torch.testing.assert_close(p, q, rtol=0, atol=1e-5)
            torch.testing.assert_close(p, r, rtol=0, atol=1e-4)


def test_a_compiled_population_follows_the_eager_one(tmp_path) -> None:
    """``--population 2 --compile on``: the fused agent's closed forms compile on the
    population's shapes, and every member follows the eager population's within rounding."""
    from tests.test_population import TINY

    base = dict(TINY, algo="ace", total_steps=200, seed=2, population=2, hidden=16, batch_size=24)
    compiled = train_sac(SACConfig(**base, compile="on", out=str(tmp_path / "c")))["population"]
    eager = train_sac(SACConfig(**base, out=str(tmp_path / "e")))["population"]
    assert compiled.fused.forms.compiled and not eager.fused.forms.compiled
    for k in range(2):
        a, b = compiled.members[k], eager.members[k]
        assert a.updates == b.updates == 100
        for net in ("actor", "critic", "critic_target"):
            for p, q in zip(getattr(a, net).parameters(), getattr(b, net).parameters(), strict=True):
                torch.testing.assert_close(p, q, rtol=0, atol=1e-5)
