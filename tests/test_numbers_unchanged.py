"""The same seed gives the same numbers: tiny runs of every agent variant against a record.

``tests/data/agent_fingerprints.json`` holds, for each variant (sac, ace, causal-sac,
sac-reset, redq, ace-redq, bac, ace-bac, drm, ace-drm on states, cql, cql-ace, ACESAC), the
sum and absolute sum of every floating tensor of the agent's final state after a tiny seeded
run, and its last logged training metrics (see ``tests/fingerprints.py``). Recorded on the
code before the ``ace_plug.ACE`` refactor (issue 11); a change that keeps the order of
operations must reproduce them exactly.

On the machine kind that recorded them (same torch build, same CPU vector extensions) the
comparison is exact. On another CPU family float kernels may round differently, and the
comparison falls back to a relative tolerance of 1e-3 (a wiring change, such as a random
draw moved or a weight missing from one loss, moves these numbers by far more).
"""

from __future__ import annotations

import json
import math

import pytest

from tests.fingerprints import DATA, VARIANTS, compute, machine

RECORD = json.loads(DATA.read_text())
SAME_MACHINE = RECORD["machine"] == machine()

#: State paths renamed since the record, ``{recorded prefix: current prefix}`` (longest
#: prefix wins). A refactor that moves a tensor in the agent's state dict says so here
#: instead of re-recording, so that the values are still compared with the old code's.
RENAMED: dict[str, str] = {
    # the agents' causal weights and D_c now live in their ACE object, saved as "ace" (issue 11.1)
    "weights": "ace.weights",
    "causal": "ace.causal",
}


#: Logged training metrics added since the record: a run may log these beyond the recorded
#: ones (the recorded ones still compare exactly). Issue 13: the counts that say when ACE's
#: entropy is plain SAC's (``ACE.progress()``).
ADDED_METRICS = frozenset({"causal/fits", "causal/uniform_fits", "causal/skipped_fits", "causal/weight_spread",
                           # issue 18: the reset count and last eta, where the plots mark resets
                           "resets", "reset/last_eta"})


def _renamed(path: str) -> str:
    for old in sorted(RENAMED, key=len, reverse=True):
        if path == old or path.startswith(old + "."):
            return RENAMED[old] + path[len(old):]
    return path


def _close(a: float, b: float) -> bool:
    if math.isnan(a) or math.isnan(b):
        return math.isnan(a) and math.isnan(b)
    if SAME_MACHINE:
        return a == b
    return math.isclose(a, b, rel_tol=1e-3, abs_tol=1e-6)


def test_every_variant_is_recorded() -> None:
    assert sorted(RECORD["variants"]) == sorted(VARIANTS)


@pytest.mark.slow
@pytest.mark.parametrize("name", list(VARIANTS))
def test_same_seed_same_numbers(name: str) -> None:
    recorded = RECORD["variants"][name]
    want = {**recorded, "state": {_renamed(p): v for p, v in recorded["state"].items()}}
    got = compute(name)
    assert sorted(got["state"]) == sorted(want["state"]), "the agent's state has other tensors than recorded"
    bad = [(path, got["state"][path], ref) for path, ref in want["state"].items()
           if not all(_close(x, y) for x, y in zip(got["state"][path], ref, strict=True))]
    assert not bad, f"{len(bad)} tensors differ from the record (path, now, recorded): {bad[:4]}"
    assert sorted(set(got["train"]) - ADDED_METRICS) == sorted(want["train"])
    bad_metrics = {k: (got["train"][k], v) for k, v in want["train"].items() if not _close(got["train"][k], v)}
    assert not bad_metrics, f"logged metrics differ (now, recorded): {bad_metrics}"
