"""``--threads auto`` (the default): one torch thread for networks small enough that threads
cost more than they save (the README's main job: 82.6 s with torch's default against 15.1 s
with one thread on a busy 2-core machine), more for wide networks; said at start and
recorded in ``config.json``. ``--threads 0`` stays torch's default, a count is taken as it is."""

from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path

import pytest
import torch

from integrations.common.config import parse_config
from integrations.common.loop import AUTO_THREADS_MAX, RunConfig, choose_threads, cpu_cores, threads_of
from integrations.drm_ace import DrMConfig
from integrations.sac_ace import SACConfig, main

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.mark.parametrize(("kw", "threads"), [
    (dict(width=64, batch=128), 1),
    (dict(width=128, batch=128), 1),  # the README's main job
    (dict(width=256, batch=256), 1),  # the largest product that stays at one thread: 256^3
    (dict(width=257, batch=256), 4),
    (dict(width=512, batch=512), 4),  # the paper's table
    (dict(width=512, batch=512, cores=2), 2),  # never more than the cores
    (dict(width=512, batch=512, cores=64), AUTO_THREADS_MAX),
    (dict(width=64, batch=128, population=16), 1),  # 16 x 128 x 64^2 < 256^3
    (dict(width=64, batch=128, population=64), 4),
    (dict(width=64, batch=64, pixels=True), 4),  # a pixel encoder's convolutions
    (dict(width=1024, batch=1024, device="cuda"), 1),  # the networks are on the GPU
    (dict(), 1),  # sizes unknown
])
def test_auto_chooses_one_thread_for_small_products_and_more_for_large(kw, threads) -> None:
    choice = choose_threads("auto", **{"cores": 8, **kw})
    assert (choice.threads, choice.auto) == (threads, True)


def test_a_count_is_taken_as_it_is_and_zero_is_torchs_default() -> None:
    assert choose_threads(3, width=512, batch=512) == choose_threads(3)
    assert (choose_threads(3).threads, choose_threads(3).auto) == (3, False)
    assert (choose_threads(0).threads, choose_threads(0).why) == (0, "torch's default (--threads 0)")
    assert choose_threads(0).line() == f"threads: torch's default ({torch.get_num_threads()}) (torch's default (--threads 0))"
    for bad in (-1, 2.5, "four", True):
        with pytest.raises(ValueError, match="threads must be 'auto' or an integer >= 0"):
            choose_threads(bad)


def test_the_default_is_auto_and_reads_the_configs_sizes() -> None:
    assert RunConfig().threads == "auto"
    assert threads_of(SACConfig(device="cpu")).threads == min(cpu_cores(), AUTO_THREADS_MAX)  # 512 x 512: threads pay
    small = threads_of(SACConfig(device="cpu", hidden=128, batch_size=128))
    assert (small.threads, small.why) == (1, "networks 128 wide, batch 128 on cpu: one thread is fastest for networks "
                                             "this small")
    assert "population 16" in threads_of(SACConfig(device="cpu", hidden=64, batch_size=128, population=16)).why
    assert "pixel encoder" in threads_of(DrMConfig(device="cpu", hidden=64, batch_size=64)).why
    assert threads_of(DrMConfig(device="cpu", obs="state", hidden=64, batch_size=64)).threads == 1


def test_the_command_line_takes_auto_zero_or_a_count(capsys: pytest.CaptureFixture[str]) -> None:
    assert [parse_config(SACConfig, ["--threads", t]).threads for t in ("auto", "0", "3")] == ["auto", 0, 3]
    for bad, message in (("x", "--threads: must be 'auto' or an integer, got 'x'"), ("-1", "--threads must be >= 0")):
        with pytest.raises(SystemExit):
            parse_config(SACConfig, ["--threads", bad])
        assert message in capsys.readouterr().err


def _train(tmp_path: Path, *flags: str) -> tuple[str, dict]:
    out, err = tmp_path / "run", io.StringIO()
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
        main(["--env", "Pendulum-v1", "--total-steps", "60", "--learning-starts", "30", "--eval-every", "60",
              "--eval-episodes", "1", "--max-episode-steps", "30", "--hidden", "16", "--batch-size", "16",
              "--causal-sample-size", "30", "--causal-interval", "30", "--buffer-size", "100", "--no-progress",
              "--device", "cpu", "--out", str(out), *flags])
    return err.getvalue(), json.loads((out / "config.json").read_text())


def test_an_auto_choice_is_said_at_start_and_recorded_in_config_json(tmp_path: Path) -> None:
    torch.set_num_threads(2)  # (the fixture restores the count)
    err, config = _train(tmp_path)
    why = "networks 16 wide, batch 16 on cpu: one thread is fastest for networks this small"
    assert f"threads: 1 (auto: {why})" in err
    assert torch.get_num_threads() == 1
    assert config["threads"] == "auto"
    assert {k: config["resolved"][k] for k in ("threads", "threads_why")} == {"threads": 1, "threads_why": why}


def test_a_count_given_is_not_announced_and_config_json_holds_only_the_fields(tmp_path: Path) -> None:
    torch.set_num_threads(1)
    err, config = _train(tmp_path, "--threads", "2")
    assert "threads:" not in err and torch.get_num_threads() == 2
    assert config["threads"] == 2 and set(config["resolved"]) == {"gradients"}  # the threads are the field's
