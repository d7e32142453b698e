"""``method="authors-lingam"``: the authors' causal estimator, checked against a computation
by hand (the causal order from ``lingam.DirectLiNGAM``, the adaptive lasso written out with
scikit-learn as causal-learn's ``predict_adaptive_lasso`` does it), and a dataset where it
and ``"reward-row"`` rank the actions differently."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.linear_model import LassoLarsIC, LinearRegression

from ace_plug import ACE
from ace_plug.causal import ESTIMATORS, CausalFitError, CausalWeights, estimate_action_effects, fit_action_effects
from ace_plug.causal.estimators import authors_lingam_effects, shrunk_adaptive_lasso

lingam = pytest.importorskip("lingam")


def _by_hand(X: np.ndarray, S: int, A: int) -> tuple[np.ndarray, list[int]]:
    """The authors' reward row, step by step: lingam's order, then the raw adaptive lasso."""
    d = X.shape[1]
    key = (X.tobytes(), S, A)
    if key in _HAND:
        return _HAND[key]
    order = [int(i) for i in lingam.DirectLiNGAM().fit(X).causal_order_]
    before = order[: order.index(d - 1)]
    effects = np.zeros(A)
    if before:
        ols = LinearRegression().fit(X[:, before], X[:, -1])
        w = np.abs(ols.coef_)
        lasso = LassoLarsIC(criterion="bic").fit(X[:, before] * w, X[:, -1])
        for j, c in zip(before, lasso.coef_ * w, strict=True):
            if S <= j < S + A:
                effects[j - S] = c
    _HAND[key] = effects, order
    return effects, order


_HAND: dict[tuple[bytes, int, int], tuple[np.ndarray, list[int]]] = {}  # DirectLiNGAM takes seconds


def _sink_row_by_lingam(X: np.ndarray, S: int, A: int) -> np.ndarray:
    """reward-row's reference: lingam's DirectLiNGAM with "r has no children"."""
    from lingam.utils import make_prior_knowledge

    d = X.shape[1]
    model = lingam.DirectLiNGAM(prior_knowledge=make_prior_knowledge(d, sink_variables=[d - 1])).fit(X)
    return model.adjacency_matrix_[d - 1, S : S + A]


def _random_sem(seed: int, n: int = 1000, S: int = 3, A: int = 3) -> tuple[np.ndarray, ...]:
    """A linear non-Gaussian DAG over [s, a, r] in a random order, with r not always last."""
    rng = np.random.default_rng(seed)
    d = S + A + 1
    perm = rng.permutation(d)
    B = np.tril(rng.uniform(0.5, 1.5, (d, d)) * rng.choice([-1, 1], (d, d)) * (rng.random((d, d)) < 0.6), -1)
    Z = np.zeros((n, d))
    for k in range(d):  # Z[:, k] is the k-th variable of the order
        Z[:, k] = Z[:, :k] @ B[k, :k] + rng.uniform(-1, 1, n) * rng.uniform(0.5, 2.0)
    X = np.empty_like(Z)
    X[:, perm] = Z  # variable perm[k] is the k-th of the order
    return X[:, :S], X[:, S : S + A], X[:, -1], X


@pytest.mark.parametrize("seed", [0, 3, 7])
def test_equals_the_computation_by_hand(seed: int) -> None:
    s, a, r, X = _random_sem(seed)
    want, order = _by_hand(X, 3, 3)
    got = estimate_action_effects(s, a, r, method="authors-lingam")
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    assert ESTIMATORS["authors-lingam"].fit is authors_lingam_effects  # the registry entry is this function
    # the actions after r in the order got 0
    after = [j - 3 for j in order[order.index(6) + 1 :] if 3 <= j < 6]
    assert np.all(got[after] == 0.0)


def test_the_seeds_above_cover_r_early_and_late_and_nonzero_effects() -> None:
    """The by-hand test would be weak if r came first or last every time."""
    positions, nonzero = set(), 0
    for seed in (0, 3, 7):
        s, a, r, X = _random_sem(seed)
        effects, order = _by_hand(X, 3, 3)
        positions.add(order.index(6))
        nonzero += int(np.count_nonzero(effects))
    assert len(positions) >= 2 and max(positions) > 0 and nonzero >= 2, (positions, nonzero)


def test_coefficients_are_shrunk_not_refitted() -> None:
    """lingam (and reward-row) refit the kept predictors by OLS; causal-learn keeps the lasso's values."""
    rng = np.random.default_rng(5)
    x = rng.uniform(-1, 1, (400, 3))
    y = 0.3 * x[:, 0] - 0.2 * x[:, 2] + rng.uniform(-1, 1, 400)
    X = np.column_stack([x, y])
    coef = shrunk_adaptive_lasso(X, [0, 1, 2], 3)
    kept = coef != 0
    refit = np.zeros(3)
    refit[kept] = LinearRegression().fit(x[:, kept], y).coef_
    assert kept[0] and kept[2]
    assert np.all(np.abs(coef[kept]) < np.abs(refit[kept]) - 1e-3), (coef, refit)  # pulled towards 0
    # and it is the lasso of the raw columns, by hand
    w = np.abs(LinearRegression().fit(x, y).coef_)
    np.testing.assert_allclose(coef, LassoLarsIC(criterion="bic").fit(x * w, y).coef_ * w, rtol=0, atol=1e-15)


def _action_caused_by_r(seed: int, n: int = 1200) -> tuple[np.ndarray, ...]:
    """r = 0.5 s0 + 1.0 a0 + 0.6 a1 + e and a2 = 1.5 r + e': a2 is an effect of r.

    The sink row regresses r on a2 too and finds a2 its best predictor; the authors'
    unconstrained order puts a2 after r and gives it 0.
    """
    rng = np.random.default_rng(seed)
    s = rng.uniform(-1, 1, (n, 2))
    a = rng.uniform(-1, 1, (n, 3))
    r = 0.5 * s[:, 0] + 1.0 * a[:, 0] + 0.6 * a[:, 1] + rng.uniform(-1, 1, n)
    a[:, 2] = 1.5 * r + rng.uniform(-0.3, 0.3, n)
    return s, a, r, np.column_stack([s, a, r])


@pytest.mark.parametrize("seed", [0, 1])
def test_ranks_the_actions_differently_from_reward_row(seed: int) -> None:
    s, a, r, X = _action_caused_by_r(seed)
    authors = estimate_action_effects(s, a, r, method="authors-lingam")
    sink = estimate_action_effects(s, a, r, method="reward-row")
    # each equals its independent computation
    want_authors, order = _by_hand(X, 2, 3)
    np.testing.assert_allclose(authors, want_authors, rtol=0, atol=1e-12)
    np.testing.assert_allclose(sink, _sink_row_by_lingam(X, 2, 3), rtol=1e-6, atol=1e-9)
    assert order.index(4) > order.index(5)  # a2 (column 4) after r (column 5)
    # ... and they rank the actions differently
    rank_authors, rank_sink = np.argsort(-authors).tolist(), np.argsort(-sink).tolist()
    assert rank_authors == [0, 1, 2]
    assert rank_sink[0] == 2
    assert rank_authors != rank_sink
    assert authors[2] == 0.0 and sink[2] > 0.5
    wa = CausalWeights(3, sample_size=len(r), method="authors-lingam", background=False)
    ws = CausalWeights(3, sample_size=len(r), method="reward-row")
    for cw in (wa, ws):
        cw.add(s, a, r)
        assert cw.maybe_refit()
    assert int(np.argmax(wa.weights)) == 0 and int(np.argmax(ws.weights)) == 2


def test_registry_and_where_it_is_reachable() -> None:
    spec = ESTIMATORS["authors-lingam"]
    assert spec.slow and spec.imports == "lingam"
    assert CausalWeights(2, method="authors-lingam").background is True  # slow: background by default
    with ACE(2, causal_method="authors-lingam", causal_sync=True, reset=False,
             causal_sample_size=300, causal_interval=300) as ace:
        assert ace.causal_tracker is not None and ace.causal_tracker.method_name == "authors-lingam"
        s, a, r, X = _random_sem(3, n=300, S=3, A=2)
        assert ace.observe(s, a, r)
        np.testing.assert_allclose(ace.causal_tracker.effects, _by_hand(X, 3, 2)[0], rtol=0, atol=1e-12)


def test_takes_no_prior_knowledge() -> None:
    s, a, r, _ = _random_sem(0, n=200)
    with pytest.raises(ValueError, match="authors-lingam .* unconstrained .* takes no prior knowledge"):
        estimate_action_effects(s, a, r, method="authors-lingam", reward_is_sink=True)


def test_shrunk_adaptive_lasso_refuses_bad_indices() -> None:
    X = np.random.default_rng(0).uniform(size=(50, 3))
    with pytest.raises(ValueError, match="at least one column"):
        shrunk_adaptive_lasso(X, [], 2)
    with pytest.raises(ValueError, match=r"target 2 and predictors \[0, 2\] must be distinct columns"):
        shrunk_adaptive_lasso(X, [0, 2], 2)
    with pytest.raises(ValueError, match=r"predictors \[5\]"):
        shrunk_adaptive_lasso(X, [5], 2)


# --------------------------------------------------------------------------- bad input


def _fit_error(method: str, s: np.ndarray, a: np.ndarray, r: np.ndarray) -> tuple[str, str]:
    with pytest.raises(CausalFitError) as info:
        fit_action_effects(s, a, r, method=method)
    return info.value.reason, str(info.value)


def test_bad_input_gets_the_same_errors_as_the_other_methods() -> None:
    rng = np.random.default_rng(0)
    s, a = rng.uniform(-1, 1, (300, 3)), rng.uniform(-1, 1, (300, 2))
    cases = {
        "constant-reward": (s, a, np.full(300, 0.5)),
        "constant-actions": (s, np.ones((300, 2)), rng.uniform(size=300)),
        "too-few-samples": (s[:8], a[:8], rng.uniform(size=8)),
        "bad-shape": (s, a[:299], rng.uniform(size=300)),
    }
    for reason, (ss, aa, rr) in cases.items():
        got = _fit_error("authors-lingam", ss, aa, rr)
        assert got == _fit_error("reward-row", ss, aa, rr)
        assert got[0] == reason


def _authors_by_hand_on_all_columns(X: np.ndarray, S: int, A: int) -> np.ndarray:
    """What the authors' code does with constant columns kept: lingam's order on all of X
    (NaN scores), then the raw lasso of r on what precedes it, constant columns included."""
    import warnings

    d = X.shape[1]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # the zero std the authors' code divides by
        order = [int(i) for i in lingam.DirectLiNGAM().fit(X).causal_order_]
    before = order[: order.index(d - 1)]
    w = np.abs(LinearRegression().fit(X[:, before], X[:, -1]).coef_)
    coef = LassoLarsIC(criterion="bic").fit(X[:, before] * w, X[:, -1]).coef_ * w
    effects = np.zeros(A)
    for j, c in zip(before, coef, strict=True):
        if S <= j < S + A:
            effects[j - S] = c
    return effects


def test_nonfinite_rows_and_constant_columns_as_the_authors_code_sees_them() -> None:
    """A constant column (Meta-World's zero padding) turns the authors' order search into
    the index order [s, a, r]: r last, a sink row after all (and a2 then gets an effect)."""
    s, a, r, _ = _action_caused_by_r(0, n=800)
    s = np.column_stack([s, np.zeros(len(r))])  # a zero-padded observation
    a = np.column_stack([a, np.full(len(r), 0.2)])  # a constant action dimension
    s[3, 0], r[10] = np.nan, np.inf
    fit = fit_action_effects(s, a, r, method="authors-lingam")
    assert (fit.n_dropped, fit.constant_state_columns, fit.constant_action_columns) == (2, (2,), (3,))
    keep = np.isfinite(r) & np.isfinite(s).all(axis=1)
    full = np.column_stack([s[keep], a[keep], r[keep]])  # what the authors' code fits
    want = _authors_by_hand_on_all_columns(full, 3, 4)
    np.testing.assert_allclose(fit.effects, want, rtol=0, atol=1e-12)
    assert want[2] > 0.5 and want[3] == 0.0  # r came last: a2 regressed on, the constant action 0
    assert fit.n_warnings == 0  # nothing reached lingam that it warns about
    # constant_columns="search": the order search on the non-constant columns instead
    searched = fit_action_effects(s, a, r, method="authors-lingam", constant_columns="search")
    kept = np.column_stack([s[keep][:, :2], a[keep][:, :3], r[keep]])
    np.testing.assert_allclose(searched.effects, [*_by_hand(kept, 2, 3)[0], 0.0], rtol=0, atol=1e-12)
    assert searched.effects[2] == 0.0  # a2 after r again
    with pytest.raises(ValueError, match="constant_columns must be 'authors' or 'search', got 'drop'"):
        fit_action_effects(s, a, r, method="authors-lingam", constant_columns="drop")


def test_equals_causal_learn_where_it_is_installed() -> None:
    """The package the authors bundled (not a dependency of ace-plug: skipped without it).

    Checked by hand with causal-learn 0.1.4.8 and with the copy bundled in the authors'
    repository: the effects agreed exactly (difference 0.0) on the datasets of this file,
    and to 1e-14 with a zero column added at the start, after the states or after the
    actions.
    """
    import warnings

    cl = pytest.importorskip("causallearn.search.FCMBased.lingam")
    for s, a, r, X in (_random_sem(3), _action_caused_by_r(0)):
        S, A = s.shape[1], a.shape[1]
        ref = cl.DirectLiNGAM().fit(X).adjacency_matrix_[-1, S : S + A]
        np.testing.assert_allclose(estimate_action_effects(s, a, r, method="authors-lingam"), ref, rtol=0, atol=1e-12)
        padded = np.column_stack([s, np.zeros(len(r))])  # with a constant column, as on Meta-World
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            ref = cl.DirectLiNGAM().fit(np.column_stack([padded, a, r])).adjacency_matrix_[-1, S + 1 : S + 1 + A]
        np.testing.assert_allclose(estimate_action_effects(padded, a, r, method="authors-lingam"), ref, atol=1e-12)


@pytest.mark.slow
def test_background_fit_in_the_worker_equals_the_foreground_one() -> None:
    s, a, r, X = _action_caused_by_r(1, n=600)
    s = np.column_stack([s, np.zeros(len(r))])  # n_constant reaches the worker's fit too
    with CausalWeights(3, sample_size=600, method="authors-lingam") as cw:
        assert cw.background
        cw.add(s, a, r)
        cw.maybe_refit()
        assert cw.wait(timeout=120)
        rec = cw.history[-1]
    assert rec.background and rec.method == "authors-lingam"
    np.testing.assert_allclose(rec.effects, estimate_action_effects(s, a, r, method="authors-lingam"), rtol=0, atol=1e-12)
