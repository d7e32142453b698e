"""The same seed gives the same numbers: tiny runs of every agent variant against a record.

``tests/data/agent_fingerprints.json`` holds, for each variant (sac, ace, causal-sac,
sac-reset, redq, ace-redq, bac, ace-bac, drm, ace-drm on states, cql, cql-ace, ACESAC), the
sum and absolute sum of every floating tensor of the agent's final state after a tiny seeded
run, and its last logged training metrics (see ``tests/fingerprints.py``). A change that keeps
the order of operations must reproduce them.

Why the verdict does not depend on the CPU (issue 27): our agents run these fingerprints
with ``--precision fp64`` on ``SyntheticCausal-v0`` (no MuJoCo, whose releases may change its
numerics), whose linear dynamics do not amplify rounding; numpy and stable-baselines3, whose
releases may change the recorded streams, are pinned in the ``test`` extra. Float kernels of different CPU families (AVX2, AVX-512, AMX; Intel's and AMD's)
sum in different orders; the old float32 record on HalfCheetah failed 8 variants on an AMD
AVX2 machine, and even in float64 HalfCheetah's contact dynamics grew last-bit differences
to O(1) within 300 policy steps (measured while making this change). On the synthetic task
in float64 the spread over three instruction sets is below 1e-12, and the tolerance
(``tests.fingerprints.REL_TOL``: 1e-6) sits far above it: measured in
``tests/data/fingerprint_spread.json`` (``python -m tests.fingerprints --spread``), checked
against the tolerances by :func:`test_tolerances_stay_far_above_the_measured_spread`, and
re-measured in every run by :func:`test_another_cpus_kernels_stay_within_the_tolerance`,
which reruns variants with the vector ISA forced down to scalar/SSE (torch's
``ATEN_CPU_CAPABILITY``, MKL's ``MKL_CBWR=COMPATIBLE``). The stable-baselines3 variant
(``acesac``) stays float32 (SB3 casts observations to float32 itself) with a tolerance of
2e-3, 40x its measured spread.

And the test can fail: :func:`test_wiring_mutations_fail_the_fingerprint` applies the
wiring mistakes a refactor could make (the causal weights dropped from the actor loss, one
random draw moved, the reset's eta off by 1%, the target network updated one step late) and
requires each to miss the record by over 100x the tolerance.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import pytest
import torch

from tests.fingerprints import (
    DATA,
    KERNELS,
    SPREAD,
    VARIANTS,
    compute,
    differences,
    in_subprocess,
    largest_relative_difference,
    rel_tol,
)

RECORD = json.loads(DATA.read_text())

#: State paths renamed since the record, ``{recorded prefix: current prefix}`` (longest
#: prefix wins). A refactor that moves a tensor in the agent's state dict says so here
#: instead of re-recording, so that the values are still compared with the old code's.
RENAMED: dict[str, str] = {}
#: Logged metrics renamed since the record (issue 31: one vocabulary of ACE's keys,
#: ``integrations.common.agent.LOGGED_KEYS``), recorded name -> today's.
METRICS_RENAMED: dict[str, str] = {
    "dorm": "dormancy", "resets": "reset/count", "reset_eta": "reset/eta", "reset_dormancy": "reset/dormancy",
    "causal_fits": "causal/fits", "causal_skips": "causal/skipped_fits",
}


#: Logged metrics added since the record (no recorded value to compare).
METRICS_ADDED: frozenset[str] = frozenset({"causal/failures"})


def _metric(name: str) -> str:
    return METRICS_RENAMED.get(name, name)


def _recorded_part(fingerprint: dict[str, Any]) -> dict[str, Any]:
    """``fingerprint`` without the metrics added since the record."""
    return {**fingerprint, "train": {k: v for k, v in fingerprint["train"].items() if k not in METRICS_ADDED}}


def _renamed(path: str) -> str:
    for old in sorted(RENAMED, key=len, reverse=True):
        if path == old or path.startswith(old + "."):
            return RENAMED[old] + path[len(old):]
    return path


def test_every_variant_is_recorded() -> None:
    assert sorted(RECORD["variants"]) == sorted(VARIANTS)


def test_the_comparison_can_tell() -> None:
    """The helpers themselves: equal passes, a 1e-5 change of one number fails at 1e-6,
    a renamed tensor fails, a difference below the tolerance passes."""
    rec = {"state": {"a": [1.0, 2.0], "b": [0.0, 3.0]}, "train": {"loss": 0.5}}
    assert differences(rec, rec, 1e-6) == []
    moved = {"state": {"a": [1.0, 2.0 * (1 + 1e-5)], "b": [0.0, 3.0]}, "train": {"loss": 0.5}}
    assert len(differences(moved, rec, 1e-6)) == 1 and differences(moved, rec, 1e-4) == []
    assert largest_relative_difference(moved, rec) == pytest.approx(1e-5)
    assert differences({"state": {"a": [1.0, 2.0], "c": [0.0, 3.0]}, "train": {"loss": 0.5}}, rec, 1e-6)
    assert differences({"state": {"a": [1.0, 2.0 * (1 + 1e-8)], "b": [1e-12, 3.0]}, "train": {"loss": 0.5}},
                       rec, 1e-6) == []
    assert differences({"state": rec["state"], "train": {"loss": 0.5, "new": 1.0}}, rec, 1e-6)


def test_tolerances_stay_far_above_the_measured_spread() -> None:
    """The committed spread (``python -m tests.fingerprints --spread``) covers every variant
    under every instruction set of ``KERNELS``, and each variant's tolerance is at least 10x
    its largest measured difference."""
    measured = json.loads(SPREAD.read_text())
    assert sorted(measured["variants"]) == sorted(VARIANTS) and sorted(measured["kernels"]) == sorted(KERNELS)
    for name, row in measured["variants"].items():
        worst = max(row[kernel] for kernel in KERNELS)
        assert row["rel_tol"] == rel_tol(name) and 10 * worst <= rel_tol(name), (name, row)


@pytest.mark.slow
@pytest.mark.parametrize("name", list(VARIANTS))
def test_same_seed_same_numbers(name: str) -> None:
    bad = differences(_recorded_part(compute(name)), RECORD["variants"][name], rel_tol(name), _renamed, _metric)
    assert not bad, f"{len(bad)} numbers differ from the record (rel tol {rel_tol(name)}): {bad[:4]}"


@pytest.mark.slow
def test_another_cpus_kernels_stay_within_the_tolerance() -> None:
    """(a) of issue 27, in every CI run: the record holds with another instruction set's
    kernels. The subprocess forces scalar ATen kernels and MKL's SSE2 branch; its numbers
    differ from this machine's default kernels (so the check is not vacuous) and still match
    the record."""
    names = ["ace", "ace-redq", "acesac"]
    other = in_subprocess(names, KERNELS["no AVX (scalar ATen, SSE2 MKL)"])
    kernels_differ = False
    for name in names:
        bad = differences(_recorded_part(other[name]), RECORD["variants"][name], rel_tol(name), _renamed, _metric)
        assert not bad, (name, bad[:4])
        kernels_differ |= other[name] != compute(name)
    assert kernels_differ, "the forced kernels gave bit-identical numbers: the environment variables did nothing"


# -- mutations: the wiring mistakes a refactor could make must fail the test -------------------

@contextmanager
def _patched(owner: Any, name: str, make: Callable[[Any], Any]) -> Iterator[None]:
    """``owner.name`` replaced by ``make(original)`` for the block, then exactly as before: an
    attribute that ``owner`` inherited is deleted again, not left as ``owner``'s own (so later
    tests see the class as it was)."""
    original = getattr(owner, name)
    own = name in vars(owner)
    setattr(owner, name, make(original))
    try:
        yield
    finally:
        if own:
            setattr(owner, name, original)
        else:
            delattr(owner, name)


def _weights_dropped_from_actor_loss() -> Any:
    from integrations.sac_ace import SACAgent

    def make(actor_step: Callable[..., Any]) -> Callable[..., Any]:
        def mutated(self: Any, batch: Any) -> Any:
            weighted = self.ace.log_prob
            self.ace.log_prob = lambda lp, keepdim=False: lp.sum(dim=-1, keepdim=keepdim)
            try:
                return actor_step(self, batch)
            finally:
                del self.ace.log_prob
                assert self.ace.log_prob == weighted
        return mutated

    return _patched(SACAgent, "actor_step", make)


def _one_random_draw_moved() -> Any:
    from integrations.sac_ace import SACAgent

    def make(learn: Callable[..., Any]) -> Callable[..., Any]:
        calls = [0]

        def mutated(self: Any, batch: Any) -> Any:
            calls[0] += 1
            if calls[0] == 50:
                torch.randn(())  # one extra draw from the global generator: every later sample shifts
            return learn(self, batch)
        return mutated

    return _patched(SACAgent, "learn", make)


def _reset_eta_off_by_one_percent() -> Any:
    import ace_plug.dormancy as dormancy

    def make(soft_reset: Callable[..., Any]) -> Callable[..., Any]:
        def mutated(model: Any, optim: Any = None, eta: float | None = None, *args: Any, **kw: Any) -> Any:
            return soft_reset(model, optim, None if eta is None else eta * 1.01, *args, **kw)
        return mutated

    return _patched(dormancy, "soft_reset", make)


def _target_one_step_late() -> Any:
    import integrations.sac_ace as sac

    def make(soft_update: Callable[..., Any]) -> Callable[..., Any]:
        previous: dict[int, torch.nn.Module] = {}

        def mutated(target: torch.nn.Module, source: torch.nn.Module, tau: float) -> None:
            import copy

            last = previous.get(id(target))
            previous[id(target)] = copy.deepcopy(source)
            if last is not None:  # Polyak toward the source of the previous update
                soft_update(target, last, tau)
        return mutated

    return _patched(sac, "soft_update", make)


MUTATIONS: dict[str, Callable[[], Any]] = {
    "causal weights dropped from the actor loss": _weights_dropped_from_actor_loss,
    "one random draw moved": _one_random_draw_moved,
    "the reset's eta changed by 1%": _reset_eta_off_by_one_percent,
    "a target network updated one step late": _target_one_step_late,
}


@pytest.mark.slow
@pytest.mark.parametrize("mutation", list(MUTATIONS))
def test_wiring_mutations_fail_the_fingerprint(mutation: str) -> None:
    """(b) of issue 27: each mutation of ACE's SAC (``ace``: causal entropy, reset and Polyak
    targets all at work) misses the record by more than 100x the tolerance."""
    with MUTATIONS[mutation]():
        got = _recorded_part(compute("ace"))
    recorded = RECORD["variants"]["ace"]
    assert differences(got, recorded, rel_tol("ace"), _renamed, _metric), f"{mutation}: the fingerprint did not notice"
    assert largest_relative_difference(got, recorded) > 100 * rel_tol("ace"), mutation
