"""Numbers of tiny seeded runs of every agent variant, to prove that a refactor changes none.

Each entry of :data:`VARIANTS` trains one agent variant for a few hundred steps with a
fixed seed and returns a *fingerprint*: for every tensor of the agent's final state (the
``agent`` part of its last checkpoint, or the SB3 policy's ``state_dict``) its sum and its
sum of absolute values in float64, and the last logged training metrics. The recorded
fingerprints live in ``tests/data/agent_fingerprints.json``; ``tests/test_numbers_unchanged.py``
recomputes them and compares.

Our agents run them with ``--precision fp64`` on ``SyntheticCausal-v0`` (DrM on its states,
CQL on a small random dataset of it), so that the numbers depend neither on the CPU's float
kernels (issue 27) nor on MuJoCo's release: a float32 run, or one on a chaotic task such as
HalfCheetah, amplifies the kernels' last-bit differences to percent-level ones within a few
hundred steps. The stable-baselines3 variant (``acesac``) stays float32 (SB3 casts
observations to float32), with its own tolerance (:data:`REL_TOL`).

Regenerate (only when a change of the numbers is intended, and say why in the commit):

    python -m tests.fingerprints --write            # all variants
    python -m tests.fingerprints --write sac ace    # some
    python -m tests.fingerprints --spread           # re-measure tests/data/fingerprint_spread.json

``--spread`` reruns every variant under each instruction set of :data:`KERNELS` (in
subprocesses: the variables must be set before torch loads) and records the largest relative
difference from the record, the margin that :data:`REL_TOL` must stay above.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import subprocess
import sys
import tempfile
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ace_plug.synthetic import SYNTHETIC_ENV_ID  # registers the gymnasium id

ROOT = Path(__file__).resolve().parent.parent
DATA = ROOT / "tests" / "data" / "agent_fingerprints.json"

# Tiny but complete: random steps, updates, at least one causal fit and one soft reset, on
# tasks with several action dimensions (with one, every causal weight is 1). The causal
# variants use "reward-ols": deterministic, and unaffected by work on the lasso estimator,
# so the fingerprints isolate the agents' wiring (what a refactor must keep).
_CAUSAL = dict(causal_method="reward-ols")
_SAC_TINY = dict(
    env=SYNTHETIC_ENV_ID, total_steps=500, learning_starts=200, hidden=32, batch_size=32, buffer_size=10_000,
    causal_sample_size=200, causal_interval=200, reset_interval=150, reset_start=50, eval_every=500,
    eval_episodes=1, checkpoint_every=500, log_every=100, progress=False, device="cpu", threads=1, precision="fp64",
)


SPREAD = ROOT / "tests" / "data" / "fingerprint_spread.json"

#: Relative tolerance per variant (``"*"``: every other one), with an absolute floor of
#: :data:`ABS_TOL` for sums near zero. The float64 variants' spread over the instruction sets
#: of :data:`KERNELS` is below 1e-12; ``acesac`` (float32) spreads to ~5e-5 with scalar
#: kernels. The smallest wiring mutation tested moves a float64 fingerprint by > 1e-4.
REL_TOL: dict[str, float] = {"*": 1e-6, "acesac": 2e-3}
ABS_TOL = 1e-9

#: Environment variables that make torch (ATen's dispatch), MKL, oneDNN and OpenBLAS take the
#: code paths of another instruction set on this machine: what another CPU family computes.
KERNELS: dict[str, dict[str, str]] = {
    "this CPU": {},
    "AVX2": {"ATEN_CPU_CAPABILITY": "avx2", "MKL_CBWR": "AVX2", "ONEDNN_MAX_CPU_ISA": "AVX2",
             "OPENBLAS_CORETYPE": "Haswell"},
    "no AVX (scalar ATen, SSE2 MKL)": {"ATEN_CPU_CAPABILITY": "default", "MKL_CBWR": "COMPATIBLE",
                                       "ONEDNN_MAX_CPU_ISA": "SSE41", "OPENBLAS_CORETYPE": "Prescott"},
}


def rel_tol(name: str) -> float:
    """The relative tolerance of variant ``name``."""
    return REL_TOL.get(name, REL_TOL["*"])


def close(a: float, b: float, tol: float) -> bool:
    """Equal within relative ``tol`` (absolute floor :data:`ABS_TOL`; nan only equals nan)."""
    if math.isnan(a) or math.isnan(b):
        return math.isnan(a) and math.isnan(b)
    return math.isclose(a, b, rel_tol=tol, abs_tol=ABS_TOL)


def differences(got: Mapping[str, Any], recorded: Mapping[str, Any], tol: float,
                renamed: Callable[[str], str] = str, renamed_metric: Callable[[str], str] = str) -> list[str]:
    """What differs between fingerprint ``got`` and ``recorded`` at relative ``tol``:
    empty when they agree. ``renamed`` maps a recorded state path to today's,
    ``renamed_metric`` a recorded logged metric's name to today's."""
    want_state = {renamed(p): v for p, v in recorded["state"].items()}
    if sorted(got["state"]) != sorted(want_state):
        return [f"the agent's state has other tensors than recorded: {sorted(set(got['state']) ^ set(want_state))}"]
    out = [f"{path}: now {got['state'][path]}, recorded {ref}" for path, ref in want_state.items()
           if not all(close(x, y, tol) for x, y in zip(got["state"][path], ref, strict=True))]
    want_train = {renamed_metric(k): v for k, v in recorded["train"].items()}
    if sorted(got["train"]) != sorted(want_train):
        out.append(f"logged metrics: now {sorted(got['train'])}, recorded {sorted(want_train)}")
    else:
        out += [f"metric {k}: now {got['train'][k]}, recorded {v}" for k, v in want_train.items()
                if not close(got["train"][k], v, tol)]
    return out


def largest_relative_difference(got: Mapping[str, Any], recorded: Mapping[str, Any], floor: float = 1e-3) -> float:
    """The largest ``|now - recorded| / max(|recorded|, floor)`` over every number of two
    fingerprints with the same paths (nan pairs count as equal)."""
    pairs = [(x, y) for path, ref in recorded["state"].items() for x, y in zip(got["state"][path], ref, strict=True)]
    pairs += [(got["train"][k], v) for k, v in recorded["train"].items() if k in got["train"]]
    return max((abs(x - y) / max(abs(y), floor) for x, y in pairs if not (math.isnan(x) and math.isnan(y))),
               default=0.0)


def in_subprocess(names: list[str], env: Mapping[str, str]) -> dict[str, Any]:
    """Fingerprints of ``names`` computed by a fresh interpreter with ``env`` added."""
    out = subprocess.run([sys.executable, "-m", "tests.fingerprints", *names], cwd=ROOT,
                         env={**os.environ, **env}, capture_output=True, text=True, timeout=900, check=False)
    if out.returncode != 0:
        raise RuntimeError(f"fingerprint subprocess failed ({out.returncode}): {out.stderr[-3000:]}")
    variants: dict[str, Any] = json.loads(out.stdout)["variants"]
    return {name: variants[name] for name in names}


def _tensors(tree: Any, prefix: str = "") -> Iterator[tuple[str, torch.Tensor]]:
    """Every tensor (and float ndarray) in a nested state dict, with a dotted path."""
    if isinstance(tree, torch.Tensor):
        if tree.is_floating_point():
            yield prefix, tree
    elif isinstance(tree, np.ndarray):
        if np.issubdtype(tree.dtype, np.floating):
            yield prefix, torch.from_numpy(np.ascontiguousarray(tree))
    elif isinstance(tree, Mapping):
        for key in sorted(tree, key=str):
            yield from _tensors(tree[key], f"{prefix}.{key}" if prefix else str(key))
    elif isinstance(tree, (list, tuple)):
        for i, item in enumerate(tree):
            yield from _tensors(item, f"{prefix}.{i}")


def fingerprint_state(state: Mapping[str, Any]) -> dict[str, list[float]]:
    """``{path: [sum, sum of |x|]}`` in float64 for every floating tensor of ``state``."""
    out: dict[str, list[float]] = {}
    for path, t in _tensors(state):
        t64 = t.detach().to("cpu", torch.float64)
        out[path] = [float(t64.sum()), float(t64.abs().sum())]
    return out


def _last_row(csv_path: Path) -> dict[str, float]:
    from integrations.common.runlog import read_csv

    rows = read_csv(csv_path)
    if not rows:
        return {}
    # wall-clock rates are not numbers of the run
    return {k: float(v) for k, v in rows[-1].items()
            if isinstance(v, (int, float)) and "per_second" not in k and "seconds" not in k}


def _load_agent_state(run: Path) -> Mapping[str, Any]:
    from integrations.common.checkpoint import load_checkpoint

    return load_checkpoint(run / "checkpoint.pt")["agent"]


def _run_script(train: Callable[[Any], Any], cfg_cls: type, tmp: Path, **kw: Any) -> dict[str, Any]:
    cfg = cfg_cls(out=str(tmp / "run"), **kw)
    train(cfg)
    run = tmp / "run"
    return {"state": fingerprint_state(_load_agent_state(run)), "train": _last_row(run / "train.csv")}


def _sac(algo: str) -> Callable[[Path], dict[str, Any]]:
    def run(tmp: Path) -> dict[str, Any]:
        from integrations.sac_ace import SACConfig, train

        return _run_script(train, SACConfig, tmp, algo=algo, **_SAC_TINY, **_CAUSAL)

    return run


def _redq(algo: str) -> Callable[[Path], dict[str, Any]]:
    def run(tmp: Path) -> dict[str, Any]:
        from integrations.redq_ace import REDQConfig, train

        kw = {**_SAC_TINY, "total_steps": 300, "utd_ratio": 4, "reset_interval": 100, "eval_every": 300,
              "checkpoint_every": 300}
        return _run_script(train, REDQConfig, tmp, algo=algo, **kw, **_CAUSAL)

    return run


def _bac(algo: str) -> Callable[[Path], dict[str, Any]]:
    def run(tmp: Path) -> dict[str, Any]:
        from integrations.bac_ace import BACConfig, train

        return _run_script(train, BACConfig, tmp, algo=algo, **_SAC_TINY, **_CAUSAL)

    return run


def _drm(algo: str) -> Callable[[Path], dict[str, Any]]:
    def run(tmp: Path) -> dict[str, Any]:
        from integrations.drm_ace import DrMConfig, train

        kw = dict(
            env=SYNTHETIC_ENV_ID, obs="state", total_steps=150, learning_starts=24, hidden=32, feature_dim=8,
            batch_size=16, buffer_size=1_000, causal_sample_size=72, causal_interval=72, eval_every=150,
            eval_episodes=1, checkpoint_every=150, log_every=16, max_episode_steps=20, perturb_interval=40,
            std_duration=100, progress=False, device="cpu", threads=1, precision="fp64",
        )
        return _run_script(train, DrMConfig, tmp, algo=algo, **kw, **_CAUSAL)

    return run


def _cql(algo: str) -> Callable[[Path], dict[str, Any]]:
    def run(tmp: Path) -> dict[str, Any]:
        from integrations.cql_ace import CQLConfig, train
        from integrations.make_dataset import MakeDatasetConfig, make_dataset

        data = tmp / "data.npz"
        make_dataset(MakeDatasetConfig(env=SYNTHETIC_ENV_ID, kind="random", steps=400, seed=1, minari_id="none",
                                       d4rl_path=str(data), ref_min=-100.0, ref_max=100.0, progress=False))
        kw = dict(env=str(data), total_steps=40, hidden=16, layers=2, batch_size=16, eval_every=40,
                  eval_episodes=1, checkpoint_every=40, log_every=10, progress=False, device="cpu", threads=1,
                  causal_sample_size=300, reset_interval=15, reset_start=10, precision="fp64")
        return _run_script(train, CQLConfig, tmp, algo=algo, **kw, **_CAUSAL)

    return run


def _acesac(tmp: Path) -> dict[str, Any]:
    from ace_plug.sb3 import ACESAC
    from ace_plug.synthetic import SyntheticCausalEnv

    model = ACESAC(
        "MlpPolicy", SyntheticCausalEnv(state_dim=4, action_dim=3, episode_length=30), seed=3,
        learning_starts=50, batch_size=32, policy_kwargs={"net_arch": [32, 32]}, device="cpu",
        causal_sample_size=100, causal_interval=100, reset_interval=60, reset_start=20,
        causal_method="reward-ols",
    )
    model.learn(300)
    state = {"policy": model.policy.state_dict(), "log_ent_coef": model.log_ent_coef.detach()}
    weights = model.causal_tracker.weights if model.causal_tracker is not None else np.ones(3)
    model.close() if hasattr(model, "close") else None
    return {"state": fingerprint_state(state), "train": {f"causal_weight_{i}": float(w) for i, w in enumerate(weights)}}


VARIANTS: dict[str, Callable[[Path], dict[str, Any]]] = {
    **{algo: _sac(algo) for algo in ("sac", "ace", "causal-sac", "sac-reset")},
    **{algo: _redq(algo) for algo in ("redq", "ace-redq")},
    **{algo: _bac(algo) for algo in ("bac", "ace-bac")},
    **{algo: _drm(algo) for algo in ("drm", "ace-drm")},
    **{algo: _cql(algo) for algo in ("cql", "cql-ace")},
    "acesac": _acesac,
}


def machine() -> dict[str, str]:
    """What decides the float kernels: torch build and the CPU's vector extensions."""
    flags = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("flags"):
                have = set(line.split(":", 1)[1].split())
                flags = " ".join(sorted(f for f in have if f.startswith(("avx", "amx", "fma"))))
                break
    except OSError:
        pass
    return {"torch": torch.__version__, "machine": platform.machine(), "cpu_flags": flags}


def compute(name: str) -> dict[str, Any]:
    """Run variant ``name`` in a fresh temporary directory, one torch thread."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        with tempfile.TemporaryDirectory() as tmp:
            return VARIANTS[name](Path(tmp))
    finally:
        torch.set_num_threads(threads)


def spread(names: list[str]) -> dict[str, Any]:
    """Every variant of ``names`` under each of :data:`KERNELS`: the largest relative
    difference from the record (floor 1e-3 for sums near zero), next to its tolerance."""
    record = json.loads(DATA.read_text())["variants"]
    runs = {kernel: in_subprocess(names, env) for kernel, env in KERNELS.items()}
    return {
        "machine": machine(), "kernels": KERNELS,
        "variants": {name: {"rel_tol": rel_tol(name),
                            **{kernel: largest_relative_difference(runs[kernel][name], record[name]) for kernel in KERNELS}}
                     for name in names},
    }


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("names", nargs="*", help=f"variants (default all): {', '.join(VARIANTS)}")
    p.add_argument("--write", action="store_true", help=f"write {DATA.name} (else print)")
    p.add_argument("--spread", action="store_true", help=f"measure {SPREAD.name} against the record and write it")
    args = p.parse_args(argv)
    names = args.names or list(VARIANTS)
    if args.spread:
        SPREAD.write_text(json.dumps(spread(names), indent=1, sort_keys=True) + "\n")
        print(f"wrote {SPREAD}", file=sys.stderr)
        return
    record = json.loads(DATA.read_text()) if DATA.is_file() else {"variants": {}}
    for name in names:
        print(f"fingerprinting {name} ...", file=sys.stderr, flush=True)
        record["variants"][name] = compute(name)
    record["machine"] = machine()
    text = json.dumps(record, indent=1, sort_keys=True)
    if args.write:
        DATA.parent.mkdir(parents=True, exist_ok=True)
        DATA.write_text(text + "\n")
        print(f"wrote {DATA}", file=sys.stderr)
    else:
        print(text)


if __name__ == "__main__":
    main()
