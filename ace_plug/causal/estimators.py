"""Causal effects of the action dimensions on the reward, and the weights made from them.

ACE (paper Section 3.1, Eq. 1) models the reward of one transition as a structural
equation over ``X = [s_t, a_t, r_t]`` and reads the action->reward effects
``B_{a->r|s}`` (one per action dimension) from the fitted adjacency matrix: the reward's
row at the action columns (Appendix D, "Causal discovery"). The causality-aware entropy
(Eq. 2) then weights each action dimension by ``w = softmax(B) * dim A``.

Estimators (``method=``):

* ``"reward-row"`` (default): the reward is a sink of the time-ordered model, since
  ``r_t`` cannot cause ``s_t`` or ``a_t`` of its own step (proof of Theorem 3.3). Its row
  of DirectLiNGAM's adjacency matrix is then what DirectLiNGAM's second phase computes
  for the last variable of the causal order: the adaptive lasso of ``r`` on all of
  ``[s, a]`` (:func:`adaptive_lasso_row`, the algorithm of
  ``lingam.utils.predict_adaptive_lasso``, written here on scikit-learn alone so that the
  default path never imports lingam, pandas, statsmodels or matplotlib). This is
  ``lingam.DirectLiNGAM`` with the prior knowledge "r has no children", without the
  O(d^3 n) ordering phase. One deliberate difference: lingam refits the kept
  coefficients on the raw columns, where scikit-learn's least squares (singular values
  below 1e-6 of the largest are cut) drops columns on a scale 1e6 times smaller than the
  largest (e.g. actions next to unnormalised observations): every effect comes out 0.
  Here the refit runs on standardised columns and its coefficients are mapped back to
  the raw scale; in exact arithmetic the two are the same, so on well-scaled data they
  agree to rounding (tested to 1e-6), and on badly scaled data this one stays right.
* ``"reward-ols"``: the same sink row by ordinary least squares, without the adaptive
  lasso's pruning. The lasso (BIC-selected) sets small effects to exactly 0, and when it
  prunes every action the weights fall back to all ones; least squares keeps every
  dimension's (noisier) effect. Not DirectLiNGAM's answer: an option, never the default.
* ``"directlingam"``: ``lingam.DirectLiNGAM`` on all of X, as the paper does
  (``reward_is_sink=True`` adds the prior knowledge above). Its coefficients are
  lingam's: standardised adaptive lasso, then an OLS refit of the kept ones.
* ``"authors-lingam"``: what the authors' released code computes
  (``utilis/causal_weight.py`` with its bundled causal-learn): an unconstrained
  DirectLiNGAM causal order on X, then the reward's row by causal-learn's adaptive
  lasso on the *raw* data, shrunk coefficients kept, no OLS refit
  (:func:`shrunk_adaptive_lasso`). An action that the order puts after r gets 0. With a
  constant column (Meta-World's zero padding) the authors' order search degenerates to
  the index order, r last, and so does this one (:func:`authors_lingam_effects`).
* ``"dagma"``: ``dagma.linear.DagmaLinear`` (l2 loss) on X; effects are
  ``W[action, reward]`` (shrunk by DAGMA's l1 penalty, thresholded at ``w_threshold``).
* ``"dagma-mlp"``: nonlinear DAGMA (``dagma.nonlinear.DagmaMLP``); effects are the
  non-negative edge strengths ``W[action, reward]`` of ``fc1_to_adj`` (no sign).
* any callable ``f(states, actions, rewards, **options) -> effects`` (module-level, so a
  background worker process can import it), called on the cleaned data.

Bad input is handled before any estimator runs (:func:`fit_action_effects`): rows with
NaN or inf are dropped and counted; constant columns are excluded and reported (a
constant action dimension gets effect 0); a constant reward, constant actions or too few
samples raise :class:`CausalFitError` with a machine-readable ``reason``
(:data:`DATA_REASONS`: the data refuse a fit). An estimator that raises or returns
None, NaN / inf or the wrong shape raises ``CausalFitError("estimator-failed")``.
Warnings raised during a fit (scikit-learn's ``ConvergenceWarning`` on 0/1 rewards,
numpy's ``RuntimeWarning``) do not escape: they are counted in
:attr:`ActionEffectsFit.n_warnings`. 0/1 rewards are accepted but lie outside LiNGAM's
linear non-Gaussian assumptions.
"""

from __future__ import annotations

import contextlib
import dataclasses
import threading
import time
import warnings
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from typing import Any, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "DATA_REASONS",
    "ESTIMATORS",
    "ActionEffectsFit",
    "CausalFitError",
    "EstimatorSpec",
    "PreparedData",
    "adaptive_lasso_row",
    "authors_lingam_effects",
    "causal_weights",
    "check_temperature",
    "estimate_action_effects",
    "estimator_name",
    "fit_action_effects",
    "is_slow_estimator",
    "preload_estimator",
    "require_estimator",
    "prepare_data",
    "shrunk_adaptive_lasso",
]

Estimator = Callable[..., ArrayLike]


class CausalFitError(ValueError):
    """The data do not allow a fit; ``reason`` says why in one word.

    Reasons: ``"constant-reward"``, ``"constant-actions"``, ``"too-few-samples"``,
    ``"bad-shape"``, ``"estimator-failed"``.
    """

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason


#: Reasons for which the *data* refuse a fit: reported as ``"skipped"`` (INFO log).
#: Every other reason (``"estimator-failed"``, ``"worker-crashed"``, ``"timeout"``) is a
#: failure: ``"failed"``, logged as a WARNING, in the foreground and background alike.
DATA_REASONS = frozenset({"constant-reward", "constant-actions", "too-few-samples", "bad-shape"})


@dataclasses.dataclass(frozen=True)
class ActionEffectsFit:
    """Result of :func:`fit_action_effects`.

    Attributes:
        effects: ``B_{a->r|s}``, shape ``(dim A,)``, float64; 0 for constant actions.
        standardized_effects: ``B_i * std(a_i) / std(r)`` on the data used, same shape
            (scale-free: a unit change of the reward's scale does not change it).
        method: the estimator's name.
        n_samples: rows used (after dropping non-finite ones).
        n_dropped: rows dropped because some value was NaN or inf.
        constant_state_columns: state columns excluded as constant.
        constant_action_columns: action columns excluded as constant (effect 0).
        seconds: wall time of the estimator alone.
        n_warnings: warnings raised during the fit (caught and counted, not shown), e.g.
            scikit-learn's ``ConvergenceWarning`` in the LARS path on 0/1 rewards.
        warning_messages: up to 3 distinct ``"Category: message"`` strings among them.
    """

    effects: NDArray[np.float64]
    standardized_effects: NDArray[np.float64]
    method: str
    n_samples: int
    n_dropped: int
    constant_state_columns: tuple[int, ...]
    constant_action_columns: tuple[int, ...]
    seconds: float
    n_warnings: int = 0
    warning_messages: tuple[str, ...] = ()


@dataclasses.dataclass
class PreparedData:
    """Cleaned data of one fit (:func:`prepare_data`): the estimator's input and what was excluded."""

    X: NDArray[np.float64]  # (n, kept S + kept A + 1), reward last
    state_columns: NDArray[np.intp]
    action_columns: NDArray[np.intp]
    action_dim: int
    n_dropped: int
    constant_state: tuple[int, ...]
    constant_action: tuple[int, ...]

    @property
    def n_state(self) -> int:
        return len(self.state_columns)

    @property
    def n_action(self) -> int:
        return len(self.action_columns)


def _as_2d(name: str, value: ArrayLike, n: int | None) -> NDArray[np.float64]:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 1:
        arr = arr.reshape(-1, 1) if n is None or arr.shape[0] == n else arr.reshape(1, -1)
    elif arr.ndim > 2:
        arr = arr.reshape(arr.shape[0], -1)
    if arr.ndim != 2:
        raise CausalFitError("bad-shape", f"{name} must be 2-D (n, dim), got shape {arr.shape}")
    return arr


def _is_constant(column: NDArray[np.float64]) -> bool:
    if column.size == 0:
        return True
    spread = float(column.max() - column.min())
    return spread <= 1e-12 * max(1.0, float(np.abs(column).max()))


def prepare_data(
    states: ArrayLike, actions: ArrayLike, rewards: ArrayLike, min_samples: int | None
) -> PreparedData:
    """Drop non-finite rows, exclude constant columns and check what is left can be fitted.

    Raises:
        CausalFitError: bad shapes, a constant reward, constant actions or too few samples
            (the reason is one of :data:`DATA_REASONS` or ``"bad-shape"``).
    """
    r: NDArray[np.float64] = np.asarray(rewards, dtype=np.float64).reshape(-1)
    n = r.shape[0]
    s = _as_2d("states", states, n)
    a = _as_2d("actions", actions, n)
    if s.shape[0] != n or a.shape[0] != n:
        raise CausalFitError(
            "bad-shape",
            f"states, actions and rewards must have the same number of rows, got "
            f"{s.shape[0]}, {a.shape[0]} and {n}",
        )
    finite = np.isfinite(r) & np.isfinite(s).all(axis=1) & np.isfinite(a).all(axis=1)
    n_dropped = int(n - finite.sum())
    if n_dropped:
        s, a, r = s[finite], a[finite], r[finite]
    if _is_constant(r):
        raise CausalFitError(
            "constant-reward",
            f"the reward is constant over the {r.shape[0]} usable samples (a sparse task "
            "before its first success?): no causal effect can be estimated",
        )
    keep_s = np.array([j for j in range(s.shape[1]) if not _is_constant(s[:, j])], dtype=np.intp)
    keep_a = np.array([j for j in range(a.shape[1]) if not _is_constant(a[:, j])], dtype=np.intp)
    constant_s = tuple(int(j) for j in sorted(set(range(s.shape[1])) - set(keep_s.tolist())))
    constant_a = tuple(int(j) for j in sorted(set(range(a.shape[1])) - set(keep_a.tolist())))
    if len(keep_a) == 0:
        raise CausalFitError("constant-actions", "every action dimension is constant")
    n_vars = len(keep_s) + len(keep_a) + 1
    needed = max(10, 2 * n_vars) if min_samples is None else int(min_samples)
    if r.shape[0] < max(needed, n_vars + 1):
        raise CausalFitError(
            "too-few-samples",
            f"{r.shape[0]} usable samples for {n_vars} variables; at least "
            f"{max(needed, n_vars + 1)} are needed",
        )
    X = np.ascontiguousarray(np.column_stack([s[:, keep_s], a[:, keep_a], r]))
    return PreparedData(X, keep_s, keep_a, a.shape[1], n_dropped, constant_s, constant_a)


# --------------------------------------------------------------------------- estimators


def adaptive_lasso_row(X: ArrayLike, gamma: float = 1.0) -> NDArray[np.float64]:
    """Adaptive lasso of the last column of ``X`` on all the others (DirectLiNGAM's 2nd phase).

    The algorithm of ``lingam.utils.predict_adaptive_lasso`` (Zou 2006, as DirectLiNGAM
    prunes each variable's row of the adjacency matrix, Shimizu et al. 2011), on
    scikit-learn alone:

    1. standardise every column (mean 0, std 1);
    2. least squares of the target on the predictors gives ``w_j = |beta_j|^gamma``;
    3. ``LassoLarsIC(criterion="bic")`` on the predictors times ``w``: predictor ``j`` is
       kept where its lasso coefficient times ``w_j`` is non-zero;
    4. least squares of the target on the kept predictors.

    Step 4 runs on the standardised columns and its coefficients are mapped back to the
    raw scale (``beta_j * std(target) / std(x_j)``); lingam runs it on the raw columns,
    where scikit-learn's least squares cuts singular values below 1e-6 of the largest
    and so drops predictors on a scale 1e6 times smaller than others. The two agree in
    exact arithmetic; only this one is scale-invariant in floating point.

    Args:
        X: ``(n, d)`` data, target last; columns must not be constant.
        gamma: exponent of the adaptive weights.

    Returns:
        ``(d - 1,)`` coefficients on the raw scale (0 where pruned).

    Example:
        >>> rng = np.random.default_rng(1)
        >>> x = rng.uniform(-1, 1, (2000, 3))
        >>> y = 2.0 * x[:, 0] - 1.0 * x[:, 2] + rng.uniform(-0.5, 0.5, 2000)
        >>> np.round(adaptive_lasso_row(np.column_stack([x, y])), 1).tolist()  # x_1 pruned
        [2.0, 0.0, -1.0]
    """
    from sklearn.linear_model import LassoLarsIC, LinearRegression

    X = np.asarray(X, dtype=np.float64)
    mean = X.mean(axis=0)
    std = X.std(axis=0)
    std = np.where(std > 0, std, 1.0)  # as StandardScaler does
    Z = (X - mean) / std
    predictors, target = Z[:, :-1], Z[:, -1]
    weight = np.power(np.abs(LinearRegression().fit(predictors, target).coef_), gamma)
    lasso = LassoLarsIC(criterion="bic").fit(predictors * weight, target)
    kept = np.abs(lasso.coef_ * weight) > 0.0
    coef = np.zeros(X.shape[1] - 1)
    if kept.any():
        refit = LinearRegression().fit(predictors[:, kept], target)
        coef[kept] = refit.coef_ * std[-1] / std[:-1][kept]
    return coef


def _reward_row(X: NDArray[np.float64], n_state: int, n_action: int, gamma: float = 1.0) -> ArrayLike:
    """Adaptive lasso of r on [s, a]: DirectLiNGAM's second phase for the sink r."""
    coef = adaptive_lasso_row(X, gamma=gamma)
    return coef[n_state : n_state + n_action]


def _reward_ols(X: NDArray[np.float64], n_state: int, n_action: int) -> ArrayLike:
    """Least squares of r on [s, a] (with intercept): the sink row without pruning."""
    Xc = X - X.mean(axis=0)
    coef, *_ = np.linalg.lstsq(Xc[:, :-1], Xc[:, -1], rcond=None)
    return cast(ArrayLike, coef[n_state : n_state + n_action])


def _directlingam(
    X: NDArray[np.float64],
    n_state: int,
    n_action: int,
    reward_is_sink: bool = False,
    **options: Any,
) -> ArrayLike:
    import lingam
    from lingam.utils import make_prior_knowledge

    d = X.shape[1]
    if reward_is_sink:
        # pk[i, j] = 0: no directed path from x_j to x_i; column d-1 all 0: r has no child.
        options.setdefault("prior_knowledge", make_prior_knowledge(d, sink_variables=[d - 1]))
    model = lingam.DirectLiNGAM(**options)
    model.fit(X)
    return cast(ArrayLike, model.adjacency_matrix_[d - 1, n_state : n_state + n_action])


def shrunk_adaptive_lasso(
    X: ArrayLike, predictors: Sequence[int], target: int, gamma: float = 1.0
) -> NDArray[np.float64]:
    """Adaptive lasso of ``X[:, target]`` on ``X[:, predictors]`` as causal-learn computes it.

    The coefficients of causal-learn's ``predict_adaptive_lasso``
    (``causallearn/search/FCMBased/lingam/utils``, bundled with the authors' ACE code and
    used there for every row of DirectLiNGAM's adjacency matrix), written on scikit-learn:

    1. least squares (with intercept) of the target on the predictors, on the *raw*
       columns: ``w_j = |beta_j|^gamma``;
    2. ``LassoLarsIC(criterion="bic")`` (with intercept) of the target on the predictors
       times ``w``;
    3. the result is the lasso's coefficients times ``w``: *shrunk*, not refitted.

    Against :func:`adaptive_lasso_row` (``lingam.utils.predict_adaptive_lasso``, the
    ``"reward-row"`` estimator): no standardisation, and no least-squares refit of the kept
    predictors, so every kept effect is pulled towards 0 by the l1 penalty. The
    authors pinned scikit-learn 1.2.2, where ``LassoLarsIC`` no longer normalises its
    input by default (``normalize=False`` since 1.2), as in the scikit-learn used here.
    On the raw scale, scikit-learn's least squares in step 1 returns 0 for a column whose
    scale is about 1e-6 of the largest, and such a predictor is then pruned: the authors'
    behaviour, kept.

    Args:
        X: ``(n, d)`` data.
        predictors: column indices of the regressors (non-empty).
        target: column index of the regressand.
        gamma: exponent of the adaptive weights.

    Returns:
        ``(len(predictors),)`` coefficients in the order of ``predictors`` (0 where pruned).

    Raises:
        ValueError: no predictors, or an index out of range / the target among them.

    Example:
        >>> rng = np.random.default_rng(1)
        >>> x = rng.uniform(-1, 1, (2000, 3))
        >>> y = 2.0 * x[:, 0] - 1.0 * x[:, 2] + rng.uniform(-0.5, 0.5, 2000)
        >>> X = np.column_stack([x, y])
        >>> np.round(shrunk_adaptive_lasso(X, [0, 1, 2], 3), 4).tolist()  # x_1 pruned
        [1.9939, 0.0, -1.0255]
        >>> np.round(adaptive_lasso_row(X), 4).tolist()  # reward-row refits: larger in size
        [1.9942, 0.0, -1.026]
    """
    from sklearn.linear_model import LassoLarsIC, LinearRegression

    X = np.asarray(X, dtype=np.float64)
    pred = [int(j) for j in predictors]
    d = X.shape[1] if X.ndim == 2 else -1
    if not pred:
        raise ValueError("predictors must name at least one column")
    if X.ndim != 2 or not 0 <= int(target) < d or any(not 0 <= j < d for j in pred) or int(target) in pred:
        raise ValueError(
            f"target {target} and predictors {pred} must be distinct columns of X with shape {X.shape}"
        )
    Xp, y = X[:, pred], X[:, int(target)]
    weight = np.power(np.abs(LinearRegression().fit(Xp, y).coef_), gamma)
    lasso = LassoLarsIC(criterion="bic").fit(Xp * weight, y)
    return np.asarray(lasso.coef_ * weight, dtype=np.float64)


def authors_lingam_effects(
    X: ArrayLike,
    n_state: int,
    n_action: int,
    gamma: float = 1.0,
    n_constant: int = 0,
    constant_columns: str = "authors",
    **options: Any,
) -> NDArray[np.float64]:
    """``B_{a->r|s}`` as the authors' released code computes it (``"authors-lingam"``).

    The authors (``utilis/causal_weight.py::get_sa2r_weight``) fit causal-learn's
    ``DirectLiNGAM()`` on ``[s, a, r]`` and read ``adjacency_matrix_[-1, S:S+A]``. Here:

    1. the causal order of an unconstrained DirectLiNGAM (``lingam.DirectLiNGAM``, whose
       pairwise-likelihood order search is causal-learn's up to one detail: from lingam
       1.9 its residual regresses with ``np.cov(xi, xj, bias=True)`` where causal-learn's
       ``_residual`` uses the unbiased ``np.cov``, a factor n / (n - 1) on each
       coefficient; the orders agreed on the synthetic checks made, not guaranteed; no
       prior knowledge);
    2. the reward's row: :func:`shrunk_adaptive_lasso` of ``r`` on the variables before
       it in that order (raw data, shrunk, no refit); an action after ``r`` in the order
       gets 0, and so does every action when ``r`` comes first.

    Constant columns. Like every method, this one gets the data with constant columns
    excluded (:func:`prepare_data`). The authors' code keeps them, and one constant
    column (Meta-World pads its observations with zeros) makes every score of the order
    search NaN (a division by its zero std, then residuals divided by its zero
    variance), so the search returns the columns in their index order, ``[s, a, r]``:
    ``r`` comes last and its row is the shrunk adaptive lasso of ``r`` on all of
    ``[s, a]``, a sink row after all. With ``constant_columns="authors"`` (default) and
    ``n_constant > 0`` this is what is computed (no order search); the constant columns
    themselves would get coefficient 0 there (zero least-squares weight), which leaves
    the other coefficients as they are (checked against the authors' bundled
    causal-learn to 1e-14). ``constant_columns="search"`` runs the order search on the
    non-constant columns instead (what the authors' code would do without the padding).

    How it differs from ``"reward-row"`` (:func:`adaptive_lasso_row`), which is the sink
    row of the paper's time-ordered model:

    * no sink prior: the order may put ``r`` before some actions (measured on trained
      HalfCheetah agents: before 2 and 4 of the 6 actions in 2 of 4 runs), and those
      actions get effect 0 whatever their regression coefficient;
    * raw data instead of standardised columns for the adaptive lasso;
    * the kept coefficients stay shrunk by the lasso; reward-row (and lingam) refit them by
      least squares.

    It is also as slow as DirectLiNGAM (its O(d^3 n) order search), so it fits in the
    background worker by default.

    Args:
        X: ``(n, S + A + 1)``: states, actions, reward last (prepared data).
        n_state: ``S``; ``n_action``: ``A``.
        gamma: exponent of the adaptive weights.
        n_constant: state and action columns excluded as constant before this call
            (:func:`fit_action_effects` passes it).
        constant_columns: ``"authors"`` or ``"search"``, see above.
        **options: passed to ``lingam.DirectLiNGAM`` (e.g. ``measure="kernel"``).

    Returns:
        ``(A,)`` effects.

    Raises:
        ValueError: ``prior_knowledge`` among the options (the authors' fit is
            unconstrained: use ``"directlingam"`` for a constrained one), or an unknown
            ``constant_columns``.
    """
    if "prior_knowledge" in options or "reward_is_sink" in options:
        raise ValueError(
            "authors-lingam is the authors' unconstrained DirectLiNGAM and takes no prior knowledge; "
            "use method='directlingam' (reward_is_sink=True) or 'reward-row' for the sink prior"
        )
    if constant_columns not in ("authors", "search"):
        raise ValueError(f"constant_columns must be 'authors' or 'search', got {constant_columns!r}")
    X = np.asarray(X, dtype=np.float64)
    d = X.shape[1]
    if n_constant > 0 and constant_columns == "authors":
        order = list(range(d))  # the authors' NaN-poisoned search: index order, r last
    else:
        import lingam

        order = [int(i) for i in lingam.DirectLiNGAM(**options).fit(X).causal_order_]
    predictors = order[: order.index(d - 1)]
    effects = np.zeros(int(n_action))
    if predictors:
        coef = shrunk_adaptive_lasso(X, predictors, d - 1, gamma=gamma)
        for j, c in zip(predictors, coef, strict=True):
            if n_state <= j < n_state + n_action:
                effects[j - n_state] = c
    return effects


_DAGMA_LOCK = threading.Lock()


@contextlib.contextmanager
def _dagma_guard(*modules: Any) -> Iterator[None]:
    """Keep DAGMA's side effects from reaching the caller.

    DAGMA sets ``torch``'s global default dtype (nonlinear) and draws a tqdm bar on
    stderr for every fit: both are restored / silenced for the duration of the call.
    """
    import functools

    import torch

    with _DAGMA_LOCK:
        dtype = torch.get_default_dtype()
        saved = [(m, m.tqdm) for m in modules]
        try:
            for m, bar in saved:
                m.tqdm = functools.partial(bar, disable=True)
            yield
        finally:
            for m, bar in saved:
                m.tqdm = bar
            torch.set_default_dtype(dtype)


def _dagma(
    X: NDArray[np.float64],
    n_state: int,
    n_action: int,
    reward_is_sink: bool = False,
    **options: Any,
) -> ArrayLike:
    import dagma.linear

    d = X.shape[1]
    if reward_is_sink:
        options.setdefault("exclude_edges", tuple((d - 1, j) for j in range(d - 1)))
    with _dagma_guard(dagma.linear):
        # DagmaLinear centres X in place: give it a copy.
        W = dagma.linear.DagmaLinear(loss_type="l2").fit(X.copy(), **options)
    return cast(ArrayLike, W[n_state : n_state + n_action, d - 1])


def _dagma_mlp(
    X: NDArray[np.float64],
    n_state: int,
    n_action: int,
    hidden: int = 10,
    **options: Any,
) -> ArrayLike:
    import dagma.nonlinear
    import torch

    d = X.shape[1]
    with _dagma_guard(dagma.nonlinear):
        torch.manual_seed(int(options.pop("seed", 0)))
        model = dagma.nonlinear.DagmaMLP(dims=[d, hidden, 1], bias=True, dtype=torch.double)
        fitter = dagma.nonlinear.DagmaNonlinear(model, verbose=False, dtype=torch.double)
        W = fitter.fit(X.copy(), **options)
    return cast(ArrayLike, W[n_state : n_state + n_action, d - 1])


@dataclasses.dataclass(frozen=True)
class EstimatorSpec:
    """One built-in estimator: how to call it, what it imports, whether it is slow.

    Attributes:
        name: the ``method=`` name.
        fit: ``fit(X, n_state, n_action, **options) -> effects`` on the prepared data
            (``X`` = kept state columns, kept action columns, reward last).
        imports: the module its first fit imports (imported up front by
            :func:`preload_estimator`, so that the import does not stall a training step).
        slow: fitted in a background worker process by default
            (:class:`~ace_plug.causal.CausalWeights` ``background=None``).
        counts_constant: ``fit`` also gets ``n_constant=``, how many state and action
            columns :func:`prepare_data` excluded as constant (``"authors-lingam"``:
            the authors' code keeps them, and they change its answer).
    """

    name: str
    fit: Callable[..., ArrayLike]
    imports: str | None = None
    slow: bool = False
    counts_constant: bool = False

    def __call__(self, X: NDArray[np.float64], n_state: int, n_action: int, **options: Any) -> ArrayLike:
        return self.fit(X, n_state, n_action, **options)


#: The built-in estimators by name: the one registry of what exists, what each imports and
#: which ones fit in the background by default.
ESTIMATORS: dict[str, EstimatorSpec] = {
    spec.name: spec
    for spec in (
        EstimatorSpec("reward-row", _reward_row, imports="sklearn.linear_model"),
        EstimatorSpec("reward-ols", _reward_ols),
        EstimatorSpec("directlingam", _directlingam, imports="lingam", slow=True),
        EstimatorSpec("authors-lingam", authors_lingam_effects, imports="lingam", slow=True, counts_constant=True),
        EstimatorSpec("dagma", _dagma, imports="dagma.linear", slow=True),
        EstimatorSpec("dagma-mlp", _dagma_mlp, imports="dagma.nonlinear", slow=True),
    )
}


def is_slow_estimator(method: str | Estimator) -> bool:
    """Whether ``method`` fits in a background worker by default (built-in slow ones only)."""
    return isinstance(method, str) and method in ESTIMATORS and ESTIMATORS[method].slow


#: The extra of ace-plug that installs an estimator's library (the core install has only
#: scikit-learn, which the default ``reward-row`` needs).
EXTRAS: dict[str, str] = {"lingam": "causal", "dagma": "causal"}


def require_estimator(method: str | Estimator) -> None:
    """Fail now, with the ``pip install`` line, when a built-in estimator's library is not
    installed (without importing it: a run learns this at its start, not at its first fit).

    Raises:
        ImportError: e.g. ``method="directlingam"`` without lingam (``ace-plug[causal]``).
    """
    import importlib.util

    imports = ESTIMATORS[method].imports if isinstance(method, str) and method in ESTIMATORS else None
    if imports is None:
        return
    top = imports.split(".")[0]
    if importlib.util.find_spec(top) is None:
        extra = EXTRAS.get(top)
        how = f"pip install 'ace-plug[{extra}]'" if extra else f"pip install {top}"
        raise ImportError(f"causal method {method!r} needs the {top} package, which is not installed: {how} "
                          "(the default method 'reward-row' needs only scikit-learn)")


def preload_estimator(method: str | Estimator) -> None:
    """Import an estimator's library now (seconds for lingam / sklearn), not mid-training.

    Raises:
        ImportError: the library is not installed (:func:`require_estimator`'s message).
    """
    require_estimator(method)
    imports = ESTIMATORS[method].imports if isinstance(method, str) and method in ESTIMATORS else None
    if imports:
        import importlib

        importlib.import_module(imports)


def estimator_name(method: str | Estimator) -> str:
    """The name of a built-in estimator, or ``module.qualname`` of a callable one.

    Raises:
        ValueError: an unknown name.
        TypeError: neither a name nor a callable.
    """
    if isinstance(method, str):
        if method not in ESTIMATORS:
            raise ValueError(f"unknown method {method!r}; choose one of {sorted(ESTIMATORS)} or pass a callable")
        return method
    if not callable(method):
        raise TypeError(f"method must be a name or a callable, got {type(method).__name__}")
    return f"{getattr(method, '__module__', '?')}.{getattr(method, '__qualname__', repr(method))}"


def _run_estimator(
    method: str | Estimator, prep: PreparedData, options: Mapping[str, Any]
) -> NDArray[np.float64]:
    X, ns, na = prep.X, prep.n_state, prep.n_action
    if isinstance(method, str):
        spec = ESTIMATORS[method]
        require_estimator(method)
        extra = {"n_constant": len(prep.constant_state) + len(prep.constant_action)} if spec.counts_constant else {}
        raw = spec(X, ns, na, **dict(options), **extra)
    else:
        raw = method(X[:, :ns], X[:, ns : ns + na], X[:, -1], **dict(options))
    name = estimator_name(method)
    if raw is None:
        raise CausalFitError(
            "estimator-failed", f"estimator {name} returned None, expected effects of shape ({na},)"
        )
    try:
        kept = np.asarray(raw, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise CausalFitError(
            "estimator-failed",
            f"estimator {name} returned {type(raw).__name__}, not numbers of shape ({na},): {exc}",
        ) from None
    if kept.shape != (na,):
        raise CausalFitError(
            "estimator-failed",
            f"estimator {name} returned shape {np.shape(raw)}, expected ({na},)",
        )
    if not np.isfinite(kept).all():
        raise CausalFitError("estimator-failed", f"estimator {name} returned non-finite effects {kept}")
    return kept


def _assemble(
    prep: PreparedData,
    kept: NDArray[np.float64],
    method: str,
    seconds: float,
    caught: list[warnings.WarningMessage] | None = None,
) -> ActionEffectsFit:
    effects = np.zeros(prep.action_dim)
    effects[prep.action_columns] = kept
    std_a = np.zeros(prep.action_dim)
    std_a[prep.action_columns] = prep.X[:, prep.n_state : prep.n_state + prep.n_action].std(axis=0)
    standardized = effects * std_a / prep.X[:, -1].std()
    return ActionEffectsFit(
        effects=effects,
        standardized_effects=standardized,
        method=method,
        n_samples=int(prep.X.shape[0]),
        n_dropped=prep.n_dropped,
        constant_state_columns=prep.constant_state,
        constant_action_columns=prep.constant_action,
        seconds=seconds,
        n_warnings=len(caught or ()),
        warning_messages=_distinct_messages(caught or ()),
    )


def _distinct_messages(caught: Iterable[warnings.WarningMessage], keep: int = 3) -> tuple[str, ...]:
    seen: list[str] = []
    for w in caught:
        text = f"{w.category.__name__}: {w.message}"[:200]
        if text not in seen:
            seen.append(text)
            if len(seen) == keep:
                break
    return tuple(seen)


@contextlib.contextmanager
def _blas_threads(threads: int | None) -> Iterator[None]:
    if threads is None:
        yield
        return
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - scikit-learn (a lingam dependency) brings it
        yield
        return
    with threadpool_limits(limits=int(threads)):
        yield


def fit_action_effects(
    states: ArrayLike,
    actions: ArrayLike,
    rewards: ArrayLike,
    method: str | Estimator = "reward-row",
    *,
    min_samples: int | None = None,
    threads: int | None = 1,
    **options: Any,
) -> ActionEffectsFit:
    """Estimate ``B_{a->r|s}`` (paper Eq. 1) with diagnostics about the data used.

    Args:
        states: ``(n, dim S)`` (``(n, 0)`` for none).
        actions: ``(n, dim A)``.
        rewards: ``(n,)`` or ``(n, 1)``.
        method: ``"reward-row"``, ``"reward-ols"``, ``"directlingam"``,
            ``"authors-lingam"``, ``"dagma"``, ``"dagma-mlp"`` or a callable (see the
            module docstring).
        min_samples: usable rows needed; default ``max(10, 2 * n_variables)`` over the
            non-constant variables.
        threads: BLAS / OpenMP threads during the fit (``threadpoolctl``); None keeps
            the libraries' default. One thread is the fastest on a busy machine: at
            n = 10,000, d = 24 the reward-row fit took 0.1 s with 1 thread and 0.4-0.65 s
            with 2 on a loaded 2-core machine.
        **options: passed to the estimator (e.g. ``random_state`` for DirectLiNGAM,
            ``lambda1`` / ``w_threshold`` for DAGMA, ``gamma`` for reward-row).

    Returns:
        :class:`ActionEffectsFit`. Warnings raised during the fit are not shown; they
        are counted in its ``n_warnings`` (``warning_messages`` names them).

    Raises:
        CausalFitError: constant reward or actions, too few samples, bad shapes, or an
            estimator returning None, non-finite values or the wrong shape.

    Example:
        >>> from ace_plug.synthetic import synthetic_transitions
        >>> s, a, r, true = synthetic_transitions(2000, state_dim=3, action_dim=3)
        >>> a[5, 1] = np.nan
        >>> fit = fit_action_effects(s, a, r)
        >>> fit.n_dropped, true.tolist()
        (1, [2.0, 0.5, 0.0])
        >>> np.round(fit.effects, 1).tolist()
        [2.0, 0.5, 0.0]
    """
    name = estimator_name(method)
    prep = prepare_data(states, actions, rewards, min_samples)
    start = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught, _blas_threads(threads):
        warnings.simplefilter("always")  # every warning is recorded (and counted), none shown
        kept = _run_estimator(method, prep, options)
    return _assemble(prep, kept, name, time.perf_counter() - start, caught)


def estimate_action_effects(
    states: ArrayLike,
    actions: ArrayLike,
    rewards: ArrayLike,
    method: str | Estimator = "reward-row",
    *,
    standardize: bool = False,
    min_samples: int | None = None,
    threads: int | None = 1,
    **options: Any,
) -> NDArray[np.float64]:
    """Causal effects ``B_{a->r|s}`` of each action dimension on the reward (Eq. 1).

    The reward's row of the fitted structural model at the action columns
    (Appendix D). See :func:`fit_action_effects` for the arguments and the handling of
    bad input; this returns only the effects.

    Args:
        states: ``(n, dim S)``.
        actions: ``(n, dim A)``.
        rewards: ``(n,)``.
        method: estimator name or callable; default ``"reward-row"``.
        standardize: return ``B_i * std(a_i) / std(r)`` instead of the raw coefficients.
        min_samples: usable rows needed (default ``max(10, 2 * n_variables)``).
        threads: BLAS / OpenMP threads during the fit (None: the libraries' default).
        **options: passed to the estimator.

    Returns:
        float64 array of shape ``(dim A,)``.

    Example:
        >>> from ace_plug.synthetic import synthetic_transitions
        >>> s, a, r, true = synthetic_transitions(3000, state_dim=4, action_dim=3)
        >>> np.round(estimate_action_effects(s, a, r), 1).tolist()
        [2.0, 0.5, 0.0]
    """
    fit = fit_action_effects(
        states, actions, rewards, method, min_samples=min_samples, threads=threads, **options
    )
    return fit.standardized_effects if standardize else fit.effects


def causal_weights(
    effects: ArrayLike, temperature: float = 1.0, magnitude: bool = False
) -> NDArray[np.float32]:
    """Causal weights ``w = softmax(B / temperature) * dim A`` (as in the authors' code).

    These are the ``w_i`` of the causality-aware entropy (Eq. 2); they sum to ``dim A``,
    so equal effects give all ones (plain SAC's entropy).

    Args:
        effects: ``B_{a->r|s}``, shape ``(dim A,)``.
        temperature: softmax temperature (> 0); larger is flatter.
        magnitude: use ``|B|`` (an effect's size, whatever its sign).

    Returns:
        float32 array of shape ``(dim A,)``.

    Any positive temperature gives finite weights: the softmax is taken of
    ``(B - max B) / temperature``, which cannot overflow, so as the temperature goes to 0
    all the mass goes to the largest effects (ties share it equally) and as it goes to
    infinity the weights go to all ones.

    Raises:
        ValueError: non-finite effects, a temperature that is not > 0 (NaN included) or
            a non-1-D input.
        TypeError: a temperature that is not a real number.

    Example:
        >>> causal_weights([0.0, 0.0, 0.0]).tolist()
        [1.0, 1.0, 1.0]
        >>> w = causal_weights([2.0, 0.0, -2.0])
        >>> round(float(w.sum()), 5), bool(w[0] > w[1] > w[2])
        (3.0, True)
        >>> [round(float(x), 3) for x in causal_weights([2.0, 0.0, -2.0], magnitude=True)]
        [1.405, 0.19, 1.405]
        >>> causal_weights([1.0, 3.0, 3.0], temperature=1e-310).tolist()  # ties share
        [0.0, 1.5, 1.5]
    """
    b = np.asarray(effects, dtype=np.float64)
    if b.ndim != 1 or b.size == 0:
        raise ValueError(f"effects must be a non-empty 1-D array, got shape {b.shape}")
    if not np.isfinite(b).all():
        raise ValueError(f"effects must be finite, got {b}")
    check_temperature(temperature)
    x = np.abs(b) if magnitude else b
    with np.errstate(over="ignore", under="ignore"):
        # x - max(x) is finite and <= 0 (or -inf); divided by any T > 0 it is <= 0 or
        # -inf, never NaN, and exp of it lies in [0, 1] with exactly 1 at the maxima.
        z = (x - x.max()) / float(temperature)
        e = np.exp(z)
    return cast(NDArray[np.float32], (e / e.sum() * b.size).astype(np.float32))


def check_temperature(temperature: object) -> None:
    """Raise unless ``temperature`` is a real number > 0 (``inf`` allowed: flat weights)."""
    if isinstance(temperature, bool) or not isinstance(temperature, (int, float, np.integer, np.floating)):
        raise TypeError(f"temperature must be a real number > 0, got {type(temperature).__name__} {temperature!r}")
    if not temperature > 0:
        raise ValueError(f"temperature must be > 0, got {temperature}")
