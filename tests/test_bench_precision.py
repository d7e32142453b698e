"""benchmarks/bench_precision.py: its FLOP count, its matmul shapes, a quick run's records and its targets."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pytest
import torch

BENCH = Path(__file__).resolve().parent.parent / "benchmarks"


@pytest.fixture()
def bench(monkeypatch):
    spec = importlib.util.spec_from_file_location("bench_precision", BENCH / "bench_precision.py")
    module = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, "bench_precision", module)  # its dataclass looks itself up there
    spec.loader.exec_module(module)
    monkeypatch.setattr(torch, "set_num_threads", lambda n: None)  # keep this process's threads
    return module


@pytest.mark.parametrize("agent", ["sac", "td3", "redq"])
@pytest.mark.parametrize("size", ["64x2/128", "512x2/512"])
def test_flops_are_bench_updates_count_at_its_depth_and_g(bench, agent, size):
    import bench_update

    s = bench.Size.parse(size)
    assert bench.update_flops(agent, s, utd_ratio=20) == bench_update.agent_flops(agent, s.hidden, s.batch)
    deeper = bench.update_flops(agent, bench.Size(s.hidden, 3, s.batch), utd_ratio=20)
    assert deeper > bench.update_flops(agent, s, utd_ratio=20)  # the third layer is counted
    if agent == "redq":  # G critic steps and one actor step
        one, two = (bench.update_flops("redq", s, utd_ratio=g) for g in (1, 2))
        assert bench.update_flops("redq", s, utd_ratio=20) == pytest.approx(one + 19 * (two - one))


def test_rate_shapes_add_the_further_hidden_layers_and_the_members(bench):
    import bench_update

    assert bench.rate_shapes("sac", bench.Size(64, 2, 128), 1) == sorted(
        bench_update.matmul_shapes(64, 128), key=lambda s: s[2] == s[3] == 64)
    shapes = bench.rate_shapes("redq", bench.Size(32, 3, 16), 4)
    assert shapes.count((4, 16, 32, 32)) == 2 and shapes.count((40, 16, 32, 32)) == 2
    assert (40, 16, 23, 32) in shapes and len(shapes) == 8
    assert not [s for s in bench.rate_shapes("sac", bench.Size(32, 1, 16), 1) if s[2] == s[3] == 32]


@pytest.mark.slow
def test_a_quick_run_with_a_population_records_every_variant_and_plan(bench, tmp_path):
    record = bench.main(["--quick", "--agents", "sac", "td3", "--population", "1", "2", "--out", str(tmp_path / "p")])
    saved = json.loads((tmp_path / "p.json").read_text())
    assert saved["results"] == json.loads(json.dumps(record["results"]))
    assert [(r["agent"], r["P"]) for r in saved["results"]] == [("sac", 1), ("sac", 2), ("td3", 1), ("td3", 2)]
    for row in saved["results"]:
        assert set(row["rounds"]) == set(bench.VARIANTS) and all(len(v) == 2 for v in row["rounds"].values())
        assert row["speedup"] == pytest.approx(row["bf16"] / row["fp32"])
        assert all(0 < share for share in row["of_limit"].values()) and row["matmul_gflops"]["bf16"] > 0
        plans = row["plans"]
        assert all(x.startswith("closed form (") for x in plans["fp32"].values())
        assert all(x.startswith("closed form, bf16 matmuls") for k, x in plans["bf16"].items() if k != "act")
        assert plans["bf16"].get("act", "closed form (").startswith("closed form (")  # acting (SAC's): float32
        assert all(x.startswith("autograd") for x in plans["bf16-autocast"].values())
    assert [t["size"] for t in saved["targets"]] == [t[1] for t in bench.TARGETS]
    text = (tmp_path / "p.md").read_text()
    assert "| sac | 32x2/32 | 2 | 1 |" in text and "## Targets" in text and "not measured in this run" in text
    assert "torch threads: 1" in text and saved["machine"]["threads"] == [1]


def test_targets_say_met_or_by_how_much_missed(bench):
    row = {"agent": "sac", "size": "512x2/512", "P": 1, "threads": 1, "speedup": 3.0, "paired": {"bf16": [2.8, 3.1]}}
    met = dict(row, size="256x2/256", speedup=2.6)
    out = bench.targets([row, met])
    assert out[0]["met"] is False and bench._verdict(out[0]) == "missed by 1.00x (25% short of the target)"
    assert out[1]["met"] is True and bench._verdict(out[1]) == "met"
    assert "ratio" not in out[2] and bench._verdict(out[3]) == "not measured in this run"
