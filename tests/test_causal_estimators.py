"""Estimators of B_{a->r|s} and the weight rule (paper Sec. 3.1, Appendix D)."""

from __future__ import annotations

import warnings

import lingam
import numpy as np
import pytest
import torch
from lingam.utils import make_prior_knowledge

from ace_plug import (
    CausalFitError,
    causal_weights,
    estimate_action_effects,
    fit_action_effects,
)
from ace_plug.causal import adaptive_lasso_row
from ace_plug.synthetic import (
    SyntheticCausalEnv,
    default_action_effects,
    synthetic_transitions,
)


def _sink_lingam_row(s: np.ndarray, a: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Reference: DirectLiNGAM with the prior knowledge 'the reward has no children'."""
    X = np.column_stack([s, a, r])
    d = X.shape[1]
    pk = make_prior_knowledge(d, sink_variables=[d - 1])
    # Convention check: pk[i, j] == 0 means no directed path x_j -> x_i; r = x_{d-1}.
    assert (pk[: d - 1, d - 1] == 0).all() and (pk[d - 1, : d - 1] == -1).all()
    model = lingam.DirectLiNGAM(prior_knowledge=pk).fit(X)
    assert model.causal_order_[-1] == d - 1  # the reward is last in the causal order
    return model.adjacency_matrix_[d - 1, s.shape[1] : s.shape[1] + a.shape[1]]


@pytest.mark.parametrize(("n", "S", "A", "seed"), [(600, 4, 3, 0), (800, 6, 4, 1), (500, 3, 6, 2)])
def test_reward_row_equals_directlingam_with_reward_sink(n: int, S: int, A: int, seed: int) -> None:
    s, a, r, _ = synthetic_transitions(n, S, A, seed=seed)
    expected = _sink_lingam_row(s, a, r)
    got = estimate_action_effects(s, a, r, method="reward-row")
    np.testing.assert_allclose(got, expected, atol=1e-6, rtol=0)
    # ... and the "directlingam" method with reward_is_sink=True is the same model.
    via = estimate_action_effects(s, a, r, method="directlingam", reward_is_sink=True)
    np.testing.assert_allclose(via, expected, atol=1e-9, rtol=0)


@pytest.mark.parametrize("seed", range(6))
def test_own_adaptive_lasso_equals_lingams_on_well_scaled_data(seed: int) -> None:
    """adaptive_lasso_row is lingam.utils.predict_adaptive_lasso, rewritten on scikit-learn."""
    from lingam.utils import predict_adaptive_lasso

    rng = np.random.default_rng(seed)
    s, a, r, _ = synthetic_transitions(400 + 200 * seed, 2 + seed, 1 + seed % 4, seed=seed)
    s = s * rng.choice([1e-2, 1e-1, 1.0, 10.0, 100.0], size=s.shape[1])  # scales lingam handles
    if seed % 2:
        r = (r > np.median(r)).astype(float)  # 0/1 rewards too
    X = np.column_stack([s, a, r])
    d = X.shape[1]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        expected = predict_adaptive_lasso(X, list(range(d - 1)), d - 1)
    np.testing.assert_allclose(adaptive_lasso_row(X), expected, atol=1e-6 * max(1.0, np.abs(expected).max()), rtol=0)


def test_reward_row_equals_directlingam_with_reward_sink_on_mixed_scales() -> None:
    s, a, r, _ = synthetic_transitions(800, 4, 3, seed=11)
    s = s * np.array([1e-2, 1e-1, 1e1, 1e2])
    np.testing.assert_allclose(estimate_action_effects(s, a, r), _sink_lingam_row(s, a, r), atol=1e-6, rtol=0)


def test_reward_row_on_unstandardised_scale() -> None:
    """Effects are in the data's units: scaling the reward by 10 scales them by 10."""
    s, a, r, _ = synthetic_transitions(1500, 4, 3, seed=3)
    base = estimate_action_effects(s, a, r)
    np.testing.assert_allclose(estimate_action_effects(s, a, 10.0 * r), 10.0 * base, atol=1e-9)
    # standardised effects are scale-free and equal B_i * std(a_i) / std(r)
    std = estimate_action_effects(s, a, 10.0 * r, standardize=True)
    np.testing.assert_allclose(std, base * a.std(axis=0) / r.std(), atol=1e-9)


@pytest.mark.parametrize("method", ["reward-row", "directlingam", "dagma"])
def test_estimators_recover_support_and_order(method: str) -> None:
    s, a, r, true = synthetic_transitions(2000, 4, 3, seed=0)
    assert true.tolist() == [2.0, 0.5, 0.0]
    # DAGMA's l1 penalty (default lambda1=0.03, threshold 0.3) would prune the 0.5 effect
    options = {"lambda1": 0.01, "w_threshold": 0.1} if method == "dagma" else {}
    effects = estimate_action_effects(s, a, r, method=method, **options)
    assert effects.shape == (3,)
    assert effects[0] > effects[1] > 0.2  # effective dimensions, in order
    assert abs(effects[2]) < 0.1  # the dimension without effect
    if method != "dagma":  # DAGMA's l1 penalty shrinks; the others are unbiased
        np.testing.assert_allclose(effects, true, atol=0.1)


def test_reward_row_needs_the_state() -> None:
    """Actions depend on the state, which drives the reward: ignoring s is biased."""
    s, a, r, true = synthetic_transitions(4000, 4, 3, seed=4)
    with_state = estimate_action_effects(s, a, r)
    without = estimate_action_effects(np.zeros((len(r), 0)), a, r)
    assert np.abs(with_state - true).max() < 0.1
    assert np.abs(without - true).max() > 0.15


def test_causal_weights_hand_computed() -> None:
    b = np.array([1.0, 0.0, -1.0])
    e = np.exp(b)
    np.testing.assert_allclose(causal_weights(b), 3 * e / e.sum(), rtol=1e-6)
    e2 = np.exp(b / 0.5)
    np.testing.assert_allclose(causal_weights(b, temperature=0.5), 3 * e2 / e2.sum(), rtol=1e-6)
    e3 = np.exp(np.abs(b))
    np.testing.assert_allclose(causal_weights(b, magnitude=True), 3 * e3 / e3.sum(), rtol=1e-6)
    w = causal_weights([1000.0, 0.0])  # no overflow
    assert w.dtype == np.float32 and np.isfinite(w).all() and w.tolist() == [2.0, 0.0]
    assert causal_weights(np.zeros(5)).tolist() == [1.0] * 5
    for bad in ([np.nan, 1.0], [], [[1.0]]):
        with pytest.raises(ValueError):
            causal_weights(bad)
    with pytest.raises(ValueError):
        causal_weights([1.0], temperature=0.0)


def test_nonfinite_rows_are_dropped_and_counted() -> None:
    s, a, r, _ = synthetic_transitions(1000, 4, 3, seed=5)
    clean = fit_action_effects(s[10:], a[10:], r[10:])
    s, a, r = s.copy(), a.copy(), r.copy()
    s[0, 1], a[3, 2], r[5], r[7] = np.nan, np.inf, -np.inf, np.nan
    s[1:10, 0] = np.nan
    fit = fit_action_effects(s, a, r)
    assert fit.n_dropped == 10 and fit.n_samples == 990
    np.testing.assert_allclose(fit.effects, clean.effects, atol=1e-12)
    assert np.isfinite(fit.effects).all()


@pytest.mark.parametrize("method", ["reward-row", "directlingam"])
def test_constant_columns_excluded_with_zero_effect(method: str) -> None:
    s, a, r, true = synthetic_transitions(1200, 4, 3, seed=6)
    pad = np.zeros((len(r), 3))  # Meta-World-style zero padding of the observation
    s_pad = np.column_stack([s[:, :2], pad, s[:, 2:]])
    a_const = a.copy()
    a_const[:, 1] = 0.25  # a stuck actuator
    fit = fit_action_effects(s_pad, a_const, r, method=method)
    assert fit.constant_state_columns == (2, 3, 4)
    assert fit.constant_action_columns == (1,)
    assert fit.effects[1] == 0.0 and fit.standardized_effects[1] == 0.0
    assert np.isfinite(fit.effects).all()
    assert abs(fit.effects[0] - true[0]) < 0.3 and abs(fit.effects[2]) < 0.2
    # the same as fitting without the constant columns at all
    ref = fit_action_effects(s, a_const[:, [0, 2]], r, method=method)
    np.testing.assert_allclose(fit.effects[[0, 2]], ref.effects, atol=1e-9)


def test_constant_reward_and_too_few_samples_raise_with_reason() -> None:
    s, a, r, _ = synthetic_transitions(200, 4, 3, seed=7)
    with pytest.raises(CausalFitError) as info:
        fit_action_effects(s, a, np.zeros_like(r))
    assert info.value.reason == "constant-reward"
    with pytest.raises(CausalFitError) as info:
        fit_action_effects(s[:12], a[:12], r[:12])  # 8 variables need 16 rows
    assert info.value.reason == "too-few-samples" and "16" in str(info.value)
    fit_action_effects(s[:16], a[:16], r[:16])  # enough
    with pytest.raises(CausalFitError) as info:
        fit_action_effects(s, np.ones_like(a), r)
    assert info.value.reason == "constant-actions"
    with pytest.raises(CausalFitError) as info:
        fit_action_effects(s[:-1], a, r)
    assert info.value.reason == "bad-shape"
    with pytest.raises(ValueError, match="unknown method"):
        fit_action_effects(s, a, r, method="pc")


def test_binary_rewards_are_accepted() -> None:
    s, a, r, _ = synthetic_transitions(1500, 4, 3, seed=8)
    effects = estimate_action_effects(s, a, (r > np.median(r)).astype(float))
    assert effects.shape == (3,) and np.isfinite(effects).all() and effects[0] > effects[2]


def test_dagma_side_effects_do_not_leak(capfd: pytest.CaptureFixture[str]) -> None:
    s, a, r, _ = synthetic_transitions(300, 2, 2, seed=9)
    s0, a0, r0 = s.copy(), a.copy(), r.copy()
    X = np.column_stack([s, a, r])
    X0 = X.copy()
    torch.set_default_dtype(torch.float32)
    estimate_action_effects(s, a, r, method="dagma", T=2, warm_iter=200, max_iter=400)
    effects = estimate_action_effects(s, a, r, method="dagma-mlp", T=1, warm_iter=20, max_iter=40)
    assert torch.get_default_dtype() == torch.float32  # nonlinear DAGMA sets float64
    assert effects.shape == (2,) and (effects >= 0).all()
    for got, want in ((s, s0), (a, a0), (r, r0), (X, X0)):
        np.testing.assert_array_equal(got, want)  # DagmaLinear centres its input in place
    assert "it/s" not in capfd.readouterr().err  # no tqdm bars


def test_custom_callable_estimator_gets_cleaned_data() -> None:
    seen = {}

    def ols(states: np.ndarray, actions: np.ndarray, rewards: np.ndarray, scale: float = 1.0) -> np.ndarray:
        seen["shapes"] = (states.shape, actions.shape, rewards.shape)
        X = np.column_stack([states, actions, np.ones(len(rewards))])
        coef = np.linalg.lstsq(X, rewards, rcond=None)[0]
        return scale * coef[states.shape[1] : states.shape[1] + actions.shape[1]]

    s, a, r, true = synthetic_transitions(2000, 4, 3, seed=10)
    s = np.column_stack([s, np.zeros(len(r))])
    r = r.copy()
    r[0] = np.nan
    fit = fit_action_effects(s, a, r, method=ols, scale=2.0)
    assert seen["shapes"] == ((1999, 4), (1999, 3), (1999,))
    np.testing.assert_allclose(fit.effects / 2.0, true, atol=0.1)
    assert fit.method.endswith("ols")

    with pytest.raises(CausalFitError) as info:
        fit_action_effects(s, a, r, method=lambda s, a, r: np.full(3, np.nan))
    assert info.value.reason == "estimator-failed"


def test_synthetic_env_matches_its_equations() -> None:
    env = SyntheticCausalEnv(state_dim=3, action_dim=4)
    assert env.action_effects.tolist() == default_action_effects(4).tolist() == [2.0, 1.25, 0.0, 0.5]
    obs, _ = env.reset(seed=0)
    action = np.array([0.1, -0.2, 0.3, 0.4])
    _, reward, _, _, _ = env.step(action)
    mean = env.state_effects @ obs + env.action_effects @ action
    assert abs(reward - mean) <= env.reward_noise


def test_reward_ols_equals_least_squares_and_keeps_small_effects() -> None:
    s, a, r, true = synthetic_transitions(2000, 4, 3, seed=0)
    effects = estimate_action_effects(s, a, r, method="reward-ols")
    X = np.column_stack([s, a, np.ones(len(r))])  # least squares with an intercept, by hand
    coef = np.linalg.lstsq(X, r, rcond=None)[0]
    np.testing.assert_allclose(effects, coef[4:7], atol=1e-9)
    np.testing.assert_allclose(effects, true, atol=0.1)
    # a tiny real effect: the adaptive lasso may prune it to exactly 0, least squares keeps it
    rng = np.random.default_rng(1)
    a2 = rng.uniform(-1, 1, size=(3000, 2))
    r2 = 0.02 * a2[:, 0] + rng.uniform(-1, 1, size=3000)
    s2 = rng.uniform(-1, 1, size=(3000, 2))
    ols = estimate_action_effects(s2, a2, r2, method="reward-ols")
    assert ols[0] != 0.0 and ols[1] != 0.0
    assert abs(ols[0] - 0.02) < 0.05


def test_one_registry_says_what_each_estimator_imports_and_whether_it_is_slow():
    import importlib

    from ace_plug.causal import CausalWeights
    from ace_plug.causal.estimators import ESTIMATORS, EstimatorSpec, estimator_name, is_slow_estimator
    from ace_plug.causal.tracker import SLOW_METHODS

    assert SLOW_METHODS == {"directlingam", "authors-lingam", "dagma", "dagma-mlp"}
    for name, spec in ESTIMATORS.items():
        assert isinstance(spec, EstimatorSpec) and spec.name == name and estimator_name(name) == name
        assert is_slow_estimator(name) is spec.slow is (name in SLOW_METHODS)
        assert CausalWeights(2, method=name, background=None).background is spec.slow
        if spec.imports:
            importlib.import_module(spec.imports)
    X = np.random.default_rng(0).normal(size=(200, 4))
    X[:, -1] = 2.0 * X[:, 1] - X[:, 2]
    np.testing.assert_allclose(ESTIMATORS["reward-ols"](X, 1, 2), [2.0, -1.0], atol=1e-9)  # specs are callable
    assert not is_slow_estimator(lambda s, a, r: a[0])
    with pytest.raises(ValueError, match="unknown method 'nope'"):
        estimator_name("nope")
