"""Loop-agnostic causal weights: the local buffer D_c and its periodic refits.

ACE (paper Algorithm 1, Appendix D) keeps a local buffer ``D_c`` of the ``N_c`` most
recent transitions and, every ``I`` environment steps, refits the causal model on all
of it to update ``B_{a->r|s}`` and the weights ``w = softmax(B) * dim A`` of the
causality-aware entropy (Eq. 2). :class:`CausalWeights` is that piece, fed from any loop.
"""

from __future__ import annotations

import dataclasses
import logging
import pickle
from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ace_plug.causal.estimators import (
    DATA_REASONS,
    ESTIMATORS,
    ActionEffectsFit,
    CausalFitError,
    Estimator,
    causal_weights,
    check_temperature,
    estimator_name,
    fit_action_effects,
    is_slow_estimator,
    preload_estimator,
    prepare_data,
    require_estimator,
)
from ace_plug.causal.worker import FitWorker, WorkerOutcome

__all__ = ["UNIFORM_ATOL", "CausalWeights", "FitRecord", "is_uniform", "weight_spread"]

_log = logging.getLogger("ace_plug.causal")

#: Estimators that run in the background worker unless ``background=False``.
SLOW_METHODS = frozenset(name for name, spec in ESTIMATORS.items() if spec.slow)

#: Weights within this of 1 everywhere are uniform: ``w = softmax(B) * dim A`` is all ones
#: exactly when every effect is equal (typically: the lasso pruned every action to 0),
#: and then the causality-aware entropy (Eq. 2) is plain SAC's. 1e-6 is a few float32
#: roundings of 1; effects whose differences move no weight by more are uniform too.
UNIFORM_ATOL = 1e-6

#: The once-per-run WARNING when ACE's entropy is plain SAC's (see :class:`CausalWeights`).
SAC_WARNING = "ACE's entropy is plain SAC's until a fit finds an effect"
#: What a fit of a one-dimensional action says: ``w = dim A * softmax(B)`` is 1 for any effect.
ONE_DIMENSION = ("the action has one dimension, so its causal weight is 1 whatever a fit finds "
                 "(w = dim A * softmax(B)): ACE's entropy is plain SAC's; the effects are still fitted and recorded")


def is_uniform(weights: ArrayLike) -> bool:
    """Whether causal weights are all 1 (to :data:`UNIFORM_ATOL`): ACE's entropy is SAC's.

    Example:
        >>> is_uniform([1.0, 1.0, 1.0]), is_uniform([0.9, 1.1, 1.0])
        (True, False)
    """
    w = np.asarray(weights, dtype=np.float64)
    return bool(w.size > 0 and np.all(np.abs(w - 1.0) <= UNIFORM_ATOL))


def weight_spread(weights: ArrayLike) -> float:
    """``max(w) / min(w)``: 1.0 for uniform weights, ``inf`` when a weight is 0 (or below).

    Softmax weights are > 0 unless a tiny temperature underflows one to 0.

    Raises:
        ValueError: empty or non-finite weights.

    Example:
        >>> weight_spread([1.0, 1.0]), round(weight_spread([0.8, 1.2]), 3)
        (1.0, 1.5)
    """
    w = np.asarray(weights, dtype=np.float64)
    if w.size == 0 or not np.isfinite(w).all():
        raise ValueError(f"weights must be a non-empty array of finite values, got {w}")
    if is_uniform(w):
        return 1.0
    lo = float(w.min())
    return float(w.max()) / lo if lo > 0 else float("inf")


@dataclasses.dataclass(frozen=True)
class FitRecord:
    """One successful fit, as kept in :attr:`CausalWeights.history`.

    Attributes:
        step: transitions added when D_c was snapshotted: the data the weights came from.
        applied_step: transitions added when the weights were swapped in (equals
            ``step`` for synchronous fits; later for background ones).
        weights: the causal weights (float32) computed from this fit.
        effects: raw ``B_{a->r|s}``.
        standardized_effects: ``B_i * std(a_i) / std(r)``.
        seconds: the estimator's wall time.
        samples: rows used; ``dropped``: rows dropped for NaN / inf.
        constant_state_columns / constant_action_columns: columns excluded as constant.
        method: estimator name; ``background``: fitted in the worker process.
        warnings: warnings the estimator raised (counted, not shown; e.g.
            scikit-learn's ``ConvergenceWarning`` on 0/1 rewards).

    :attr:`uniform` tells whether the fit gave all-ones weights (every effect pruned).
    """

    step: int
    applied_step: int
    weights: NDArray[np.float32]
    effects: NDArray[np.float64]
    standardized_effects: NDArray[np.float64]
    seconds: float
    samples: int
    dropped: int
    constant_state_columns: tuple[int, ...]
    constant_action_columns: tuple[int, ...]
    method: str
    background: bool
    warnings: int = 0

    @property
    def uniform(self) -> bool:
        """The fit gave weights all 1 (:func:`is_uniform`): plain SAC's entropy."""
        return is_uniform(self.weights)

    def to_dict(self) -> dict[str, Any]:
        """Plain types (lists, ints, floats), for checkpoints and logs."""
        d = dataclasses.asdict(self)
        for key in ("weights", "effects", "standardized_effects"):
            d[key] = np.asarray(d[key]).tolist()
        for key in ("step", "applied_step", "samples", "dropped", "warnings"):
            d[key] = int(d[key])
        d["seconds"] = float(d["seconds"])
        d["background"] = bool(d["background"])
        d["constant_state_columns"] = [int(j) for j in self.constant_state_columns]
        d["constant_action_columns"] = [int(j) for j in self.constant_action_columns]
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> FitRecord:
        """Inverse of :meth:`to_dict`."""
        d = dict(d)
        d["weights"] = np.asarray(d["weights"], dtype=np.float32)
        d["effects"] = np.asarray(d["effects"], dtype=np.float64)
        d["standardized_effects"] = np.asarray(d["standardized_effects"], dtype=np.float64)
        d["constant_state_columns"] = tuple(d["constant_state_columns"])
        d["constant_action_columns"] = tuple(d["constant_action_columns"])
        return cls(**d)


def _one_reward(reward: ArrayLike) -> float:
    """The reward of one transition: a scalar or any array of exactly one value."""
    r = np.asarray(reward, dtype=np.float64)
    if r.size != 1:
        raise ValueError(
            f"the reward of one transition must be a scalar or of shape (1,) or (1, 1), "
            f"got shape {r.shape}"
        )
    return float(r.reshape(()))


def _check_sendable(method: str | Estimator, name: str, options: Mapping[str, Any]) -> None:
    """Raise TypeError unless the worker process can receive ``method`` and its options."""
    hint = "define it at module level (importable by the worker process) or pass background=False"
    if not isinstance(method, str):
        if getattr(method, "__module__", None) == "__main__":
            raise TypeError(
                f"estimator {name} is defined in __main__, which the background worker process "
                f"cannot import; {hint}"
            )
        try:
            pickle.dumps(method, protocol=pickle.HIGHEST_PROTOCOL)
        except Exception as exc:
            raise TypeError(
                f"estimator {name} cannot be sent to the background worker process (a lambda or a "
                f"local function cannot be pickled: {exc}); {hint}"
            ) from None
    for key, value in options.items():
        try:
            pickle.dumps(value, protocol=pickle.HIGHEST_PROTOCOL)
        except Exception as exc:
            raise TypeError(
                f"method option {key}={value!r} cannot be sent to the background worker process "
                f"({exc}); pass picklable options or background=False"
            ) from None


class CausalWeights:
    """Causal weights of the action dimensions on the reward, refitted on a rolling buffer.

    Holds D_c, the ``sample_size`` most recent transitions ``(s_t, a_t, r_t)``, and every
    ``interval`` added transitions refits ``B_{a->r|s}`` (paper Eq. 1, Algorithm 1) and
    the weights ``w = softmax(B / temperature) * dim A`` (Eq. 2's ``w_i``; see
    :func:`~ace_plug.causal.causal_weights`). The first fit happens once D_c holds
    ``warmup`` transitions (default: full, as in the paper).

    Slow estimators (``"directlingam"``, ``"authors-lingam"``, ``"dagma"``, ``"dagma-mlp"``) run by default in
    a background worker process on a snapshot of D_c: :meth:`maybe_refit` returns at
    once and a later call swaps the new weights in (:attr:`history` records the step of
    the data they came from). A fit that fails, crashes, hangs past ``fit_timeout`` or is
    refused by the data (constant reward, too few samples) leaves the weights as they
    were; :attr:`diagnostics` says why. Refusals by the data are ``"skipped"`` (INFO
    log); an estimator that raises or returns None, NaN / inf or the wrong shape, a
    crash and a timeout are ``"failed"`` (WARNING log, logger ``"ace_plug.causal"``), in
    the foreground and the background alike.

    Staleness and reproducibility. A background fit on a loaded machine can land long
    after its snapshot. When a pending fit's data are more than ``interval`` steps old,
    :attr:`diagnostics` says so (``"late": True``, ``"steps_late"``) and one WARNING is
    logged for that fit. ``max_lag=n`` bounds the staleness: once the pending fit's data
    are more than ``n`` steps old, :meth:`maybe_refit` blocks until it lands.
    ``background=False`` fits every method in the foreground, at exactly the step it is
    due: the reproducible mode (same seed, same weights at the same steps), also for
    ``"directlingam"``, at the price of a pause of the fit's length every ``interval``.

    When ACE is SAC. A fit that prunes every effect to 0 gives weights all 1 (uniform,
    :func:`is_uniform`), and a skipped fit before any effect was found leaves them so;
    either way the causality-aware entropy is plain SAC's. :attr:`diagnostics` counts
    the uniform fits (``uniform_fits``) and the skipped ones (``skips``), and the first
    time per run that a fit is uniform, or is skipped while the weights are uniform, one
    WARNING is logged on the ``"ace_plug.causal"`` logger ("ACE's entropy is plain
    SAC's until a fit finds an effect"). A logging WARNING, not ``warnings.warn``: fit
    failures and late fits already report there; a warning filter such as ``-W error``
    would turn ``warnings.warn`` into an exception that stops a training run; and the
    warnings module's once-per-location registry would also silence the next run in the
    same process, where "once" here is per :class:`CausalWeights` (and survives
    :meth:`state_dict` / :meth:`load_state_dict`, so a resumed run does not repeat it).
    :meth:`summary_line` gives the end-of-run line "k of n fits gave uniform weights
    (s skipped)".

    Copies. ``copy.deepcopy`` and ``pickle`` work at any time: the worker process is
    not copied (the copy starts its own when it next needs one) and a fit pending in
    the original is dropped in the copy, whose :attr:`diagnostics` say so
    (``reason="dropped-on-copy"``).

    Args:
        action_dim: ``dim A``.
        sample_size: ``N_c``, the capacity of D_c (paper: 10,000).
        interval: ``I``, transitions between refits (paper: 10,000).
        warmup: transitions in D_c before the first fit (default ``sample_size``).
        method: estimator name (``"reward-row"``, ``"reward-ols"``, ``"directlingam"``,
            ``"authors-lingam"``, ``"dagma"``, ``"dagma-mlp"``) or a module-level callable, see
            :func:`~ace_plug.causal.estimate_action_effects`.
        method_options: keyword options for the estimator.
        temperature: softmax temperature of the weights (any value > 0).
        magnitude: weights from ``|B|`` instead of ``B``.
        standardize: weights from ``B_i * std(a_i) / std(r)`` instead of raw ``B``.
        background: fit in a worker process; default (None): True for the slow methods.
            ``False`` is the reproducible mode (every fit in the foreground, when due).
        fit_timeout: seconds a background fit may take before the worker is killed.
        min_samples: usable rows a fit needs (default ``max(10, 2 * n_variables)``).
        fit_threads: BLAS / OpenMP threads of a fit (in the worker or in this process).
        max_lag: with a background worker, the most steps a pending fit's data may lag
            behind: past it :meth:`maybe_refit` waits for the fit to land (at most
            ``fit_timeout``). None (default): never wait; lateness is only reported.

    Raises:
        ValueError: sizes out of range, a temperature that is not > 0.
        TypeError: with ``background`` on, an estimator or option that the worker
            process cannot receive (a lambda, a local function, one defined in
            ``__main__``): define it at module level, or pass ``background=False``.

    Example:
        >>> import numpy as np
        >>> from ace_plug.synthetic import synthetic_transitions
        >>> cw = CausalWeights(action_dim=3, sample_size=2000, interval=2000)
        >>> cw.weights.tolist()
        [1.0, 1.0, 1.0]
        >>> s, a, r, true = synthetic_transitions(2000, state_dim=4, action_dim=3)
        >>> cw.add(s, a, r)
        2000
        >>> cw.maybe_refit()
        True
        >>> np.round(cw.effects, 1).tolist(), true.tolist()
        ([2.0, 0.5, 0.0], [2.0, 0.5, 0.0])
        >>> np.argsort(-cw.weights).tolist()
        [0, 1, 2]
        >>> cw.history[-1].step, cw.diagnostics["status"]
        (2000, 'fitted')
    """

    def __init__(
        self,
        action_dim: int,
        *,
        sample_size: int = 10_000,
        interval: int = 10_000,
        warmup: int | None = None,
        method: str | Estimator = "reward-row",
        method_options: Mapping[str, Any] | None = None,
        temperature: float = 1.0,
        magnitude: bool = False,
        standardize: bool = False,
        background: bool | None = None,
        fit_timeout: float = 600.0,
        min_samples: int | None = None,
        fit_threads: int = 1,
        max_lag: int | None = None,
    ) -> None:
        if action_dim < 1:
            raise ValueError(f"action_dim must be >= 1, got {action_dim}")
        if sample_size < 1 or interval < 1:
            raise ValueError("sample_size and interval must be >= 1")
        warmup = sample_size if warmup is None else int(warmup)
        if not 1 <= warmup <= sample_size:
            raise ValueError(f"warmup must be in [1, sample_size={sample_size}], got {warmup}")
        check_temperature(temperature)
        if max_lag is not None and not (isinstance(max_lag, (int, np.integer)) and max_lag >= 0):
            raise ValueError(f"max_lag must be None or an int >= 0, got {max_lag!r}")
        self.action_dim = int(action_dim)
        self.sample_size = int(sample_size)
        self.interval = int(interval)
        self.warmup = warmup
        self.method = method
        self.method_name = estimator_name(method)
        self.method_options = dict(method_options or {})
        self.temperature = float(temperature)
        self.magnitude = bool(magnitude)
        self.standardize = bool(standardize)
        self.background = is_slow_estimator(method) if background is None else bool(background)
        self.fit_timeout = float(fit_timeout)
        self.min_samples = min_samples
        self.fit_threads = int(fit_threads)
        self.max_lag = None if max_lag is None else int(max_lag)
        require_estimator(method)  # a missing library: an error naming the extra now, not at the first fit
        if self.background:
            _check_sendable(method, self.method_name, self.method_options)
        else:
            preload_estimator(method)  # the import would otherwise stall the step of the first fit

        self._obs: NDArray[np.float64] | None = None
        self._act = np.zeros((self.sample_size, self.action_dim))
        self._rew = np.zeros(self.sample_size)
        self._pos = 0
        self._size = 0
        self._steps = 0
        self._last_trigger: int | None = None
        self._weights: NDArray[np.float32] = np.ones(self.action_dim, dtype=np.float32)
        self._effects: NDArray[np.float64] = np.zeros(self.action_dim)
        self._standardized: NDArray[np.float64] = np.zeros(self.action_dim)
        self.history: list[FitRecord] = []
        self._worker: FitWorker | None = None
        self._last_job = 0
        self._pending: tuple[int, int] | None = None  # (job id, data step)
        self._late_warned = False  # the pending fit's lateness was logged
        self._diag: dict[str, Any] = {
            "status": "waiting",
            "reason": "not-enough-data",
            "message": f"first fit once D_c holds {self.warmup} transitions",
            "attempt_step": None,
            "dropped_nonfinite": 0,
            "constant_state_columns": (),
            "constant_action_columns": (),
            "fit_warnings": 0,
            "fit_warning_messages": (),
        }
        self._counts = {"fits": 0, "skips": 0, "failures": 0, "late_fits": 0, "uniform_fits": 0}
        self._sac_warned = False  # the once-per-run "ACE is SAC" warning was logged

    # ------------------------------------------------------------------ data in

    def add(self, obs: ArrayLike, action: ArrayLike, reward: ArrayLike) -> int:
        """Add one transition (``action`` of shape ``(A,)``) or a batch (``(n, A)``).

        ``obs`` is the observation the action was taken in (flattened per row; its
        values are copied). One transition takes a reward that is a scalar or of shape
        ``(1,)`` / ``(1, 1)``; a batch of ``n`` takes observations with ``n`` rows and
        ``n`` rewards (shape ``(n,)``, ``(n, 1)`` or ``(1, n)``). Rows with NaN / inf are
        kept here and dropped (and counted) at fit time.

        Returns:
            The number of transitions added.

        Raises:
            ValueError: naming the shapes, when the action has the wrong size, the
                observation the wrong size, or the row counts of observations, actions
                and rewards differ.
        """
        a = np.asarray(action, dtype=np.float64)
        if a.ndim <= 1:  # one transition: every environment step goes through here
            if a.size != self.action_dim:
                raise ValueError(
                    f"action has {a.size} values (shape {a.shape}), expected {self.action_dim}"
                )
            o: NDArray[Any] = np.ravel(obs)
            buf = self._obs
            if buf is None:
                buf = self._obs = np.zeros((self.sample_size, o.size))
            elif o.size != buf.shape[1]:
                raise ValueError(f"observation has {o.size} values, expected {buf.shape[1]}")
            r1 = reward if type(reward) is float else _one_reward(reward)
            p = self._pos
            buf[p] = o
            self._act[p] = a
            self._rew[p] = r1
            self._pos = p + 1 if p + 1 < self.sample_size else 0
            if self._size < self.sample_size:
                self._size += 1
            self._steps += 1
            return 1
        if a.ndim != 2:
            raise ValueError(f"action must be (A,) or (n, A), got shape {a.shape}")
        n = a.shape[0]
        if a.shape[1] != self.action_dim:
            raise ValueError(f"action has {a.shape[1]} dimensions, expected {self.action_dim}")
        o = np.asarray(obs, dtype=np.float64)
        if o.ndim >= 2 and o.shape[0] == n:
            o = o.reshape(n, -1)
        elif o.ndim == 1 and n == 1:
            o = o.reshape(1, -1)  # one observation for one action row
        elif o.ndim == 1 and o.shape[0] == n:
            o = o.reshape(n, 1)  # n scalar observations
        else:
            raise ValueError(
                f"observations of shape {o.shape} for {n} actions (shape {a.shape}): "
                f"the row counts must match ({o.shape[0] if o.ndim else 0} != {n})"
            )
        r = np.asarray(reward, dtype=np.float64)
        if r.size != n or r.ndim > 2 or (r.ndim == 2 and 1 not in r.shape):
            raise ValueError(
                f"rewards of shape {r.shape} for {n} actions: expected shape ({n},) or ({n}, 1)"
            )
        r = r.reshape(n)
        if n == 0:
            return 0
        if self._obs is None:
            self._obs = np.zeros((self.sample_size, o.shape[1]))
        elif o.shape[1] != self._obs.shape[1]:
            raise ValueError(f"observation has {o.shape[1]} values, expected {self._obs.shape[1]}")
        if n == 1:
            p = self._pos
            self._obs[p], self._act[p], self._rew[p] = o[0], a[0], r[0]
        else:
            if n > self.sample_size:
                o, a, r = o[-self.sample_size :], a[-self.sample_size :], r[-self.sample_size :]
            idx = (self._pos + np.arange(len(r))) % self.sample_size
            self._obs[idx], self._act[idx], self._rew[idx] = o, a, r
        self._pos = (self._pos + min(n, self.sample_size)) % self.sample_size
        self._size = min(self._size + n, self.sample_size)
        self._steps += n
        return n

    def _add_rows(self, obs: NDArray[np.float64], action: NDArray[np.float64], reward: NDArray[np.float64]) -> int:
        """:meth:`add` for arrays the caller built: ``(n, S)``, ``(n, A)``, ``(n,)`` float64.

        The vector wrapper's per-step path: one row (a vector env of one, as in CleanRL)
        is written directly; anything else, or any mismatch, goes through :meth:`add`
        and its checks.
        """
        buf = self._obs
        if (
            len(reward) != 1 or buf is None or obs.shape != (1, buf.shape[1])
            or action.shape != (1, self.action_dim)
        ):
            return self.add(obs, action, reward)
        p = self._pos
        buf[p] = obs[0]
        self._act[p] = action[0]
        self._rew[p] = reward[0]
        self._pos = p + 1 if p + 1 < self.sample_size else 0
        if self._size < self.sample_size:
            self._size += 1
        self._steps += 1
        return 1

    def __len__(self) -> int:
        """Transitions currently in D_c."""
        return self._size

    @property
    def steps(self) -> int:
        """Transitions added since creation (environment steps of the feeding loop)."""
        return self._steps

    def buffer(self) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Copies of D_c ``(obs, actions, rewards)``, oldest first."""
        n, N = self._size, self.sample_size
        idx = np.arange(n) if n < N else (self._pos + np.arange(N)) % N
        obs = self._obs[idx] if self._obs is not None else np.zeros((0, 0))
        return obs, self._act[idx], self._rew[idx]

    # ------------------------------------------------------------------ results out

    @property
    def weights(self) -> NDArray[np.float32]:
        """Current causal weights, float32 ``(dim A,)``; all ones before the first fit."""
        return self._weights.copy()

    @property
    def effects(self) -> NDArray[np.float64]:
        """Raw ``B_{a->r|s}`` of the last fit; zeros before the first fit."""
        return self._effects.copy()

    @property
    def standardized_effects(self) -> NDArray[np.float64]:
        """``B_i * std(a_i) / std(r)`` of the last fit; zeros before the first fit."""
        return self._standardized.copy()

    @property
    def pending(self) -> bool:
        """A background fit is running."""
        return self._pending is not None

    @property
    def diagnostics(self) -> dict[str, Any]:
        """Why the last fit did or did not happen, plus counters.

        Keys: ``status`` (``"waiting"``, ``"pending"``, ``"fitted"``, ``"skipped"``,
        ``"failed"``), ``reason`` (None after a fit; else e.g. ``"constant-reward"``,
        ``"too-few-samples"``, ``"estimator-failed"``, ``"worker-crashed"``,
        ``"timeout"``, ``"dropped-on-copy"``), ``message``, ``attempt_step``,
        ``dropped_nonfinite`` and ``constant_*_columns`` of the last attempt,
        ``fit_warnings`` / ``fit_warning_messages`` (warnings the last fit raised,
        counted instead of shown), ``fits`` / ``skips`` / ``failures`` /
        ``late_fits`` / ``uniform_fits`` counts (``uniform_fits``: fits whose weights
        came out all 1, so ACE's entropy was SAC's; ``skips``: fits the data refused),
        ``weight_spread`` (``max(w) / min(w)`` of the current weights, 1.0 when
        uniform), ``steps``, ``buffer_size``, ``worker_pid``, and for a
        pending background fit: ``pending_steps`` (steps since its data snapshot),
        ``late`` (``pending_steps > interval``: the next fit is already due) and
        ``steps_late`` (``pending_steps - interval``, 0 when not late).
        """
        d = dict(self._diag)
        d.update(self._counts)
        pending_steps = self._steps - self._pending[1] if self._pending is not None else 0
        d.update(
            weight_spread=weight_spread(self._weights),
            steps=self._steps,
            buffer_size=self._size,
            worker_pid=self._worker.pid if self._worker is not None else None,
            pending_steps=pending_steps,
            late=pending_steps > self.interval,
            steps_late=max(0, pending_steps - self.interval),
        )
        return d

    # ------------------------------------------------------------------ fitting

    def maybe_refit(self) -> bool:
        """Collect a finished background fit, and start / run a fit when one is due.

        A fit is due when D_c holds ``warmup`` transitions and ``interval`` transitions
        were added since the previous attempt (the first attempt needs only the warmup).
        Call it once per environment step (the wrappers do). A pending background fit
        whose data are more than ``interval`` steps old is reported as late (one
        WARNING per fit, ``diagnostics["late"]``); past ``max_lag`` steps this call
        waits for it to land.

        Returns:
            True when the weights changed during this call.
        """
        if self._pending is None and self._size < self.warmup:
            return False
        changed = self._poll()
        if self._pending is not None:
            lag = self._steps - self._pending[1]
            if lag > self.interval and not self._late_warned:
                self._late(lag)
            if self.max_lag is None or lag <= self.max_lag:
                return changed
            changed = self.wait() or changed
            if self._pending is not None:  # pragma: no cover - wait() always collects
                return changed
        if self._size < self.warmup:
            return changed
        if self._last_trigger is not None and self._steps - self._last_trigger < self.interval:
            return changed
        return self._start_fit(self.background) or changed

    def refit(self) -> bool:
        """Fit now, synchronously, on the current D_c (a pending background fit is dropped).

        Returns:
            True when the weights were updated.
        """
        if self._pending is not None and self._worker is not None:
            self._worker.close()
            self._pending = None
        return self._start_fit(background=False)

    def wait(self, timeout: float | None = None) -> bool:
        """Block until a pending background fit lands (or ``timeout`` seconds pass).

        Without ``timeout`` it waits at most the worker's ``fit_timeout``: a fit that
        runs longer is killed and reported as ``"timeout"``.

        Returns:
            True when the weights changed.
        """
        if self._pending is None or self._worker is None:
            return False
        outcome = self._worker.wait(timeout)
        return self._handle(outcome) if outcome is not None else False

    def _poll(self) -> bool:
        if self._pending is None or self._worker is None:
            return False
        outcome = self._worker.poll()
        return self._handle(outcome) if outcome is not None else False

    def _start_fit(self, background: bool) -> bool:
        self._last_trigger = self._steps
        obs, act, rew = self.buffer()
        self._diag.update(attempt_step=self._steps)
        payload = dict(
            states=obs, actions=act, rewards=rew, method=self.method,
            min_samples=self.min_samples, threads=self.fit_threads, **self.method_options,
        )
        if background:
            try:  # cheap checks here, so that hopeless data never reach the worker
                prep = prepare_data(obs, act, rew, self.min_samples)
            except CausalFitError as exc:
                self._skip(exc.reason, str(exc))
                return False
            self._diag.update(
                dropped_nonfinite=prep.n_dropped,
                constant_state_columns=prep.constant_state,
                constant_action_columns=prep.constant_action,
            )
            if self._worker is None:
                self._worker = FitWorker(timeout=self.fit_timeout, threads=self.fit_threads)
            self._last_job += 1
            job_id = self._last_job
            try:
                self._worker.submit(job_id, payload)
            except Exception as exc:  # cannot start a process: report, keep training
                self._fail("worker-crashed", f"could not start the worker: {exc}")
                return False
            self._pending = (job_id, self._steps)
            self._late_warned = False
            self._diag.update(status="pending", reason=None, message="background fit running")
            return False
        try:
            fit = fit_action_effects(**payload)
        except CausalFitError as exc:
            self._refused(exc.reason, str(exc))
            return False
        except Exception as exc:
            self._fail("estimator-failed", f"{type(exc).__name__}: {exc}")
            return False
        self._apply(fit, self._steps, background=False)
        return True

    def _handle(self, outcome: WorkerOutcome) -> bool:
        assert self._pending is not None
        data_step = self._pending[1]
        self._pending = None
        if outcome.fit is not None:
            self._apply(outcome.fit, data_step, background=True)
            return True
        self._refused(outcome.reason or "estimator-failed", outcome.message)
        return False

    def _refused(self, reason: str, message: str) -> None:
        """One classification for both modes: data refusals skip, the rest fail."""
        if reason in DATA_REASONS:
            self._skip(reason, message)
        else:
            self._fail(reason, message)

    def _late(self, lag: int) -> None:
        self._late_warned = True
        self._counts["late_fits"] += 1
        assert self._pending is not None
        _log.warning(
            "background causal fit of the data at step %d is late: %d steps since its snapshot, "
            "more than interval=%d; the weights are stale until it lands (max_lag=N makes "
            "maybe_refit() wait, background=False fits in the foreground)",
            self._pending[1], lag, self.interval,
        )

    def _apply(self, fit: ActionEffectsFit, data_step: int, background: bool) -> None:
        source = fit.standardized_effects if self.standardize else fit.effects
        weights = causal_weights(source, self.temperature, self.magnitude)
        self._weights = weights
        self._effects = fit.effects.copy()
        self._standardized = fit.standardized_effects.copy()
        self.history.append(
            FitRecord(
                step=data_step, applied_step=self._steps, weights=weights.copy(),
                effects=fit.effects.copy(), standardized_effects=fit.standardized_effects.copy(),
                seconds=fit.seconds, samples=fit.n_samples, dropped=fit.n_dropped,
                constant_state_columns=fit.constant_state_columns,
                constant_action_columns=fit.constant_action_columns,
                method=fit.method, background=background, warnings=int(fit.n_warnings),
            )
        )
        self._counts["fits"] += 1
        if self.history[-1].uniform:
            self._counts["uniform_fits"] += 1
            if self.action_dim == 1:
                self._warn_sac(ONE_DIMENSION)
            else:
                self._warn_sac(
                    f"the causal fit of the data at step {data_step} ({fit.method} on {fit.n_samples} "
                    "samples) found no effect of any action on the reward: the weights are all 1"
                )
        self._diag.update(
            status="fitted", reason=None,
            message=f"{fit.method} on {fit.n_samples} samples in {fit.seconds:.3g} s",
            dropped_nonfinite=fit.n_dropped,
            constant_state_columns=fit.constant_state_columns,
            constant_action_columns=fit.constant_action_columns,
            fit_warnings=int(fit.n_warnings),
            fit_warning_messages=tuple(fit.warning_messages),
        )

    def _skip(self, reason: str, message: str) -> None:
        self._counts["skips"] += 1
        self._diag.update(status="skipped", reason=reason, message=message + "; weights kept")
        _log.info("causal fit skipped at step %d (%s): %s", self._steps, reason, message)
        if is_uniform(self._weights):
            self._warn_sac(f"the causal fit at step {self._steps} was skipped ({reason}) and the weights are all 1")

    def _warn_sac(self, what: str) -> None:
        """One WARNING per run: the weights are uniform, so ACE's entropy is SAC's."""
        if self._sac_warned:
            return
        self._sac_warned = True
        if what == ONE_DIMENSION:
            _log.warning("%s (logged once per run)", what)
            return
        _log.warning(
            "%s; %s (logged once per run; diagnostics['uniform_fits'] and ['skips'] count them)",
            what, SAC_WARNING,
        )

    def summary_line(self) -> str:
        """The end-of-run line: ``"k of n fits gave uniform weights (s skipped)"``.

        ``n`` counts the fits that produced weights, ``k`` those whose weights were all 1
        (every effect pruned), ``s`` the fits the data refused (e.g. a constant reward);
        failures are added when there were any. The reason the line gives when ACE's
        entropy was plain SAC's for the whole run is the true one: no fit ran at all
        (D_c never filled), no fit produced weights (all skipped or failed), or every fit
        found no effect.

        Example:
            >>> CausalWeights(2, sample_size=10, interval=10).summary_line()
            "0 of 0 fits gave uniform weights (0 skipped): no causal fit ran (D_c held 0 of the 10 transitions a fit needs), so the weights stayed 1 and ACE's entropy was plain SAC's throughout"
        """
        c = self._counts
        n, k = c["fits"], c["uniform_fits"]
        line = f"{k} of {n} fits gave uniform weights ({c['skips']} skipped"
        line += f", {c['failures']} failed)" if c["failures"] else ")"
        if n + c["skips"] + c["failures"] == 0 and self._pending is None:
            line += (f": no causal fit ran (D_c held {self._size} of the {self.warmup} transitions a fit "
                     "needs), so the weights stayed 1 and ACE's entropy was plain SAC's throughout")
        elif n == 0:
            line += ": no fit produced weights, so ACE's entropy was plain SAC's throughout"
        elif k == n and self.action_dim == 1:
            line += ": one action dimension, whose weight is 1 whatever a fit finds, so ACE's entropy was plain SAC's"
        elif k == n:
            line += ": no fit found an effect, so ACE's entropy was plain SAC's throughout"
        return line

    def _fail(self, reason: str, message: str) -> None:
        self._counts["failures"] += 1
        self._diag.update(status="failed", reason=reason, message=message)
        _log.warning(
            "causal fit failed at step %d (%s), keeping the last weights: %s",
            self._steps, reason, message,
        )

    # ------------------------------------------------------------------ lifecycle

    def close(self) -> None:
        """Stop the background worker (a pending fit is dropped). Safe to call twice."""
        if self._worker is not None:
            self._worker.close()
        self._pending = None

    def __enter__(self) -> CausalWeights:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:
            pass

    def __getstate__(self) -> dict[str, Any]:
        """Pickle / deepcopy state: everything but the worker process (made anew lazily).

        A fit pending in this object is dropped in the copy, whose diagnostics say so.
        """
        state = self.__dict__.copy()
        state["_worker"] = None
        if self._pending is not None:
            state["_pending"] = None
            state["_late_warned"] = False
            diag = dict(self._diag)
            diag.update(
                status="waiting", reason="dropped-on-copy",
                message=f"the background fit of the data at step {self._pending[1]} was running "
                "when this copy was made and is not part of it; the next fit is at the next due step",
            )
            state["_diag"] = diag
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)

    # ------------------------------------------------------------------ checkpoints

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume: D_c (oldest first), counters, weights, history.

        A background fit still running is not saved (it is redone at the next interval).
        """
        obs, act, rew = self.buffer()
        return {
            "version": 1,
            "action_dim": self.action_dim,
            "sample_size": self.sample_size,
            "obs": obs,
            "actions": act,
            "rewards": rew,
            "steps": self._steps,
            "last_trigger": self._last_trigger,
            "weights": self._weights.copy(),
            "effects": self._effects.copy(),
            "standardized_effects": self._standardized.copy(),
            "history": [rec.to_dict() for rec in self.history],
            "counts": dict(self._counts),
            "diagnostics": dict(self._diag),
            "sac_warned": self._sac_warned,
        }

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore what :meth:`state_dict` saved (a pending background fit is dropped).

        A state saved before the uniform-fit counter existed gets it from its history
        (the fits whose weights were all 1), and the once-per-run warning not yet given.

        Raises:
            ValueError: if the action dimension differs.
        """
        if int(state["action_dim"]) != self.action_dim:
            raise ValueError(
                f"state has action_dim {state['action_dim']}, this tracker {self.action_dim}"
            )
        self.close()
        obs = np.asarray(state["obs"], dtype=np.float64)
        act = np.asarray(state["actions"], dtype=np.float64)
        rew = np.asarray(state["rewards"], dtype=np.float64)
        self._obs, self._pos, self._size = None, 0, 0
        self._act[:] = 0.0
        self._rew[:] = 0.0
        if len(rew):
            self.add(obs.reshape(len(rew), -1), act.reshape(len(rew), -1), rew)
        elif obs.ndim == 2 and obs.shape[1] > 0:
            self._obs = np.zeros((self.sample_size, obs.shape[1]))
        self._steps = int(state["steps"])
        lt = state.get("last_trigger")
        self._last_trigger = None if lt is None else int(lt)
        self._weights = np.asarray(state["weights"], dtype=np.float32).copy()
        self._effects = np.asarray(state["effects"], dtype=np.float64).copy()
        self._standardized = np.asarray(state["standardized_effects"], dtype=np.float64).copy()
        self.history = [FitRecord.from_dict(d) for d in state["history"]]
        self._counts = {k: int(v) for k, v in state["counts"].items()}
        self._diag = dict(state["diagnostics"])
        self._sac_warned = bool(state["sac_warned"])
        if self._diag.get("status") == "pending":
            self._diag.update(status="waiting", reason="restored", message="pending fit dropped on load")
