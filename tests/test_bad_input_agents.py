"""Bad input to the agents' configs and command lines (issue 17, items 7 and 12).

Guarantees held here:

1. Every numeric field of every agent config (``RunConfig``, ``OnlineConfig``, SAC, REDQ, BAC, DrM, CQL)
   declares its range on its ``flag(...)``, or is explicitly marked unbounded with a reason
   (a new field without either fails :func:`test_every_numeric_field_declares_a_range`).
2. A config built in Python with a value outside its range, a nan / inf float, or a value of
   the wrong type is refused at construction (``ValueError`` / ``TypeError`` naming the
   field), also through ``dataclasses.replace``: every agent config inherits
   ``RunConfig.__post_init__``. The bound itself is accepted where it is inclusive.
3. The real ``main(argv)`` of every agent refuses an out-of-range, non-finite or
   cross-field-inconsistent flag with argparse's exit status 2 and the flag's name on
   stderr, before any environment, network or run directory is made.
4. Valid command lines give the same config as before (the dataclass defaults; boundary
   values such as ``--learning-starts 0``, ``--gamma 1``, ``--alpha-lr none`` pass).
5. ``--causal-sync`` makes every agent's ``CausalWeights`` fit in the foreground
   (``background is False``; otherwise the method's default), and two seeded runs with
   ``--causal-sync --causal-method directlingam`` give identical causal-weight histories.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch

from integrations import bac_ace, cql_ace, drm_ace, redq_ace, sac_ace
from integrations.bac_ace import BACAgent, BACConfig
from integrations.common.config import Bounds, build_parser, field_bounds, numeric_fields, parse_config
from integrations.common.datasets import OfflineDataset
from integrations.common.loop import OnlineConfig, RunConfig
from integrations.cql_ace import CQLAgent, CQLConfig
from integrations.drm_ace import DrMAgent, DrMConfig
from integrations.make_dataset import MakeDatasetConfig
from integrations.redq_ace import REDQAgent, REDQConfig
from integrations.sac_ace import SACAgent, SACConfig
from integrations.td3_ace import TD3Config

pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tiny networks (tests/conftest.py)

CONFIGS = (RunConfig, OnlineConfig, SACConfig, REDQConfig, BACConfig, DrMConfig, CQLConfig, MakeDatasetConfig, TD3Config)
CPU = torch.device("cpu")


def _cases(with_bounds: bool = False) -> list[Any]:
    cases = []
    for cls in CONFIGS:
        for name in numeric_fields(cls):
            b = field_bounds(cls, name)
            if with_bounds and (b is None or b.unbounded is not None):
                continue
            cases.append(pytest.param(cls, name, id=f"{cls.__name__}.{name}"))
    return cases


def _is_int(cls: type, name: str) -> bool:
    return isinstance(getattr(cls(), name), int)


def _consistent(cls: type, name: str, value: Any) -> dict[str, Any]:
    """``{name: value}`` plus the partner of an ``at_most`` pair moved so the pair stays ordered."""
    kw = {name: value}
    b = field_bounds(cls, name)
    default = cls()
    if b is not None and b.at_most is not None and value > getattr(default, b.at_most):
        kw[b.at_most] = value
    for other in numeric_fields(cls):
        ob = field_bounds(cls, other)
        if ob is not None and ob.at_most == name and getattr(default, other) > value:
            kw[other] = value
    return kw


# ----------------------------------------------------------------------- 1. declarations


def test_numeric_fields_are_found():
    assert {"batch_size", "gamma", "init_alpha", "eta_min", "threads"} <= set(numeric_fields(SACConfig))
    assert "alpha_lr" in numeric_fields(CQLConfig)  # optional floats count
    assert not {"resume", "causal_sync", "algo", "env"} & set(numeric_fields(SACConfig))


@pytest.mark.parametrize(("cls", "name"), _cases())
def test_every_numeric_field_declares_a_range(cls, name):
    bounds = field_bounds(cls, name)
    assert isinstance(bounds, Bounds), f"{cls.__name__}.{name} has no flag(..., low=/high=) and is not marked unbounded"
    assert bounds.bounded or bounds.unbounded, f"{cls.__name__}.{name}: declare a range or unbounded='why'"
    if bounds.at_most is not None:
        assert bounds.at_most in numeric_fields(cls)


def test_every_agent_config_inherits_the_check():
    for cls in CONFIGS:
        if cls is MakeDatasetConfig:  # not an agent: calls validate itself
            with pytest.raises(ValueError, match="steps must be >= 1"):
                cls(steps=0)
            continue
        assert cls.__post_init__ is RunConfig.__post_init__, cls.__name__


def test_the_ranges_that_matter():
    """The bounds the issue names, spot-checked against their declarations."""
    assert field_bounds(SACConfig, "batch_size") == Bounds(low=1)
    assert field_bounds(SACConfig, "gamma") == Bounds(low=0.0, high=1.0)
    assert field_bounds(SACConfig, "init_alpha") == Bounds(low=0.0, low_exclusive=True)
    assert field_bounds(SACConfig, "lr") == Bounds(low=0.0, low_exclusive=True)
    assert field_bounds(SACConfig, "polyak") == Bounds(low=0.0, high=1.0, low_exclusive=True)
    assert field_bounds(SACConfig, "eta_min").at_most == "eta_max"
    assert field_bounds(REDQConfig, "target_critics").at_most == "critics"
    assert field_bounds(OnlineConfig, "learning_starts").low == 0  # 0 is a valid setting
    assert field_bounds(RunConfig, "threads").low == 0  # 0: torch's default
    assert field_bounds(DrMConfig, "max_episode_steps").low == 0  # 0: the suite's limit
    assert field_bounds(CQLConfig, "causal_refit_every").low == 0  # 0: fit once
    assert field_bounds(CQLConfig, "cql_target_action_gap").unbounded


def test_flag_declarations_are_checked():
    from integrations.common.config import flag

    with pytest.raises(ValueError, match="outside its own range"):
        flag(0, "x", low=1)
    with pytest.raises(ValueError, match="empty range"):
        flag(0.5, "x", low=1.0, high=0.0)
    with pytest.raises(ValueError, match="exclusive"):
        flag(0.5, "x", low_exclusive=True)
    with pytest.raises(ValueError, match="unbounded"):
        flag(0.5, "x", low=0.0, unbounded="why")


# ----------------------------------------------------------------------- 2. Python construction


def test_python_construction_refuses_out_of_range_values_naming_the_field():
    with pytest.raises(ValueError, match=r"SACConfig: batch_size must be >= 1, got 0"):
        SACConfig(batch_size=0)
    with pytest.raises(ValueError, match=r"utd_ratio must be >= 1, got 0"):
        REDQConfig(utd_ratio=0)
    with pytest.raises(ValueError, match=r"target_critics must be <= critics \(3\), got 4"):
        REDQConfig(critics=3, target_critics=4)
    with pytest.raises(ValueError, match=r"eta_min must be <= eta_max \(0.5\), got 0.9"):
        dataclasses.replace(BACConfig(), eta_min=0.9, eta_max=0.5)
    with pytest.raises(ValueError, match=r"gamma must be in \[0, 1\], got 1.5"):
        dataclasses.replace(DrMConfig(), gamma=1.5)
    with pytest.raises(TypeError, match="updates_per_step"):  # an online field: offline CQL has none
        CQLConfig(updates_per_step=2)
    with pytest.raises(ValueError) as err:  # every problem is listed, not just the first
        SACConfig(hidden=0, total_steps=-1, polyak=0.0)
    assert all(n in str(err.value) for n in ("hidden", "total_steps", "polyak"))


@pytest.mark.parametrize(("cls", "name"), _cases(with_bounds=True))
def test_each_bound_is_enforced_where_declared(cls, name):
    b = field_bounds(cls, name)
    is_int = _is_int(cls, name)
    outside, edges = [], []
    for bound, exclusive, away in ((b.low, b.low_exclusive, -math.inf), (b.high, b.high_exclusive, math.inf)):
        if bound is None:
            continue
        if is_int:
            outside.append(int(bound) + (1 if away > 0 else -1) * (0 if exclusive else 1))
        else:
            outside.append(float(bound) if exclusive else math.nextafter(float(bound), away))
        if not exclusive:
            edges.append(int(bound) if is_int else float(bound))
    for value in outside:
        with pytest.raises(ValueError, match=rf"^{cls.__name__}: (.*; )?{name} must be"):
            cls(**{name: value})
    for value in edges:
        assert getattr(cls(**_consistent(cls, name, value)), name) == value
    if b.at_most is not None:
        other = getattr(cls(), b.at_most)
        above = other + 1 if is_int else math.nextafter(float(other), math.inf)
        with pytest.raises(ValueError, match=rf"{name} must be <= {b.at_most}"):
            cls(**{name: above})


@pytest.mark.parametrize(("cls", "name"), [c for c in _cases() if not _is_int(*c.values)])
def test_float_fields_refuse_nan_and_inf(cls, name):
    for bad in (math.nan, math.inf, -math.inf):
        with pytest.raises(ValueError, match=rf"{name} must be finite"):
            cls(**{name: bad})


def test_wrong_types_are_a_type_error_naming_the_field():
    with pytest.raises(TypeError, match="hidden must be an int, got '256'"):
        SACConfig(hidden="256")
    with pytest.raises(TypeError, match="batch_size must be an int, got 8.0"):
        REDQConfig(batch_size=8.0)
    with pytest.raises(TypeError, match="gamma must be a number, got True"):
        DrMConfig(gamma=True)
    cfg = SACConfig(seed=np.int64(3), gamma=np.float32(0.5), lr=1)  # numpy scalars and ints for floats are numbers
    assert cfg.seed == 3 and cfg.lr == 1
    assert CQLConfig(alpha_lr=None).alpha_lr is None  # optional: None means "the policy's"


# ----------------------------------------------------------------------- 3. command lines

# Valid tiny settings first, so that, were a bad flag accepted, the run would end in seconds
# (and the test fail on "no SystemExit") rather than train for a million steps.
_TINY = ["--total-steps", "30", "--learning-starts", "10", "--eval-every", "30", "--eval-episodes", "1",
         "--log-every", "10", "--checkpoint-every", "30", "--causal-sample-size", "20", "--causal-interval", "20",
         "--no-progress", "--device", "cpu", "--threads", "1"]
_NETS = ["--hidden", "8", "--batch-size", "8"]

_AGENTS = {
    "sac": (sac_ace.main, ["--env", "Pendulum-v1", *_TINY, *_NETS, "--buffer-size", "100"]),
    "redq": (redq_ace.main, ["--env", "Pendulum-v1", *_TINY, *_NETS, "--buffer-size", "100", "--utd-ratio", "2"]),
    "bac": (bac_ace.main, ["--env", "Pendulum-v1", *_TINY, *_NETS, "--buffer-size", "100"]),
    "drm": (drm_ace.main, ["--env", "Pendulum-v1", "--obs", "state", *_TINY, *_NETS, "--feature-dim", "4",
                           "--buffer-size", "100"]),
    "cql": (cql_ace.main, ["--env", "missing-dataset.npz", "--total-steps", "2", "--no-progress", "--device", "cpu"]),
}

_BAD = {
    "sac": [
        (["--batch-size", "0"], "--batch-size must be >= 1, got 0"),
        (["--total-steps", "0"], "--total-steps must be >= 1, got 0"),
        (["--eval-episodes", "0"], "--eval-episodes must be >= 1"),
        (["--updates-per-step", "0"], "--updates-per-step must be >= 1"),
        (["--gamma", "1.5"], "--gamma must be in [0, 1], got 1.5"),
        (["--gamma", "-0.1"], "--gamma must be in [0, 1]"),
        (["--gamma", "nan"], "--gamma must be finite, got nan"),
        (["--hidden", "0"], "--hidden must be >= 1"),
        (["--eval-every", "0"], "--eval-every must be >= 1"),
        (["--checkpoint-every", "0"], "--checkpoint-every must be >= 1"),
        (["--log-every", "0"], "--log-every must be >= 1"),
        (["--init-alpha", "0"], "--init-alpha must be > 0, got 0.0"),
        (["--lr", "inf"], "--lr must be finite, got inf"),
        (["--polyak", "0"], "--polyak must be in (0, 1]"),
        (["--eta-min", "0.9", "--eta-max", "0.5"], "--eta-min must be <= --eta-max (0.5), got 0.9"),
        (["--seed", "-1"], "--seed must be in [0, 2147483647], got -1"),
        (["--threads", "-1"], "--threads must be >= 0"),
        (["--causal-sample-size", "5"], "--causal-sample-size must be >= 10"),
        (["--reset-interval", "0"], "--reset-interval must be >= 1"),
    ],
    "redq": [
        (["--batch-size", "0"], "--batch-size must be >= 1, got 0"),
        (["--utd-ratio", "0"], "--utd-ratio must be >= 1"),
        (["--critics", "3", "--target-critics", "4"], "--target-critics must be <= --critics (3), got 4"),
        (["--target-update-interval", "0"], "--target-update-interval must be >= 1"),
        (["--total-steps", "-5"], "--total-steps must be >= 1"),
    ],
    "bac": [
        (["--bee-lambda", "1.5"], "--bee-lambda must be in [0, 1]"),
        (["--expectile", "1"], "--expectile must be in (0, 1), got 1.0"),
        (["--learning-starts", "-1"], "--learning-starts must be >= 0"),
        (["--dormancy-tau", "-0.1"], "--dormancy-tau must be >= 0"),
    ],
    "drm": [
        (["--batch-size", "0"], "--batch-size must be >= 1, got 0"),
        (["--nstep", "0"], "--nstep must be >= 1"),
        (["--update-every", "0"], "--update-every must be >= 1"),
        (["--std-duration", "0"], "--std-duration must be >= 1"),
        (["--image-size", "8"], "--image-size must be >= 15"),
        (["--perturb-min", "0.95"], "--perturb-min must be <= --perturb-max (0.9), got 0.95"),
        (["--noise-min-std", "2"], "--noise-min-std must be <= --noise-max-std (1.0), got 2.0"),
        (["--gamma", "inf"], "--gamma must be finite"),
    ],
    "cql": [
        (["--cql-n-actions", "0"], "--cql-n-actions must be >= 1"),
        (["--cql-temp", "0"], "--cql-temp must be > 0"),
        (["--alpha-lr", "0"], "--alpha-lr must be > 0"),
        (["--policy-lr", "-0.0001"], "--policy-lr must be > 0"),
        (["--updates-per-step", "2"], "unrecognized arguments: --updates-per-step 2"),  # no online fields offline
        (["--cql-target-action-gap", "nan"], "--cql-target-action-gap must be finite"),
        (["--causal-refit-every", "-1"], "--causal-refit-every must be >= 0"),
    ],
}


@pytest.mark.parametrize(("agent", "bad", "message"),
                         [pytest.param(a, b, m, id=f"{a} {' '.join(b)}") for a, cases in _BAD.items() for b, m in cases])
def test_main_refuses_bad_flags_with_exit_2_naming_the_flag(tmp_path, capsys, agent, bad, message):
    main, base = _AGENTS[agent]
    out = tmp_path / "run"
    with pytest.raises(SystemExit) as exit_:
        main([*base, "--out", str(out), *bad])
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert message in err, err
    assert "usage:" in err  # argparse's error format
    assert not out.exists()  # refused before anything was built


def test_cli_error_lists_every_problem(capsys):
    with pytest.raises(SystemExit):
        build_parser(SACConfig).parse_args(["--batch-size", "0", "--gamma", "2"])
    err = capsys.readouterr().err
    assert "--batch-size must be >= 1" in err and "--gamma must be in [0, 1]" in err


def test_help_shows_each_range(capsys):
    with pytest.raises(SystemExit):
        sac_ace.main(["--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "minibatch size (sampled with replacement: may exceed the buffer's fill); must be >= 1" in text
    assert "must be in (0, 1]" in text  # polyak
    assert "must be in [0, 1], <= --eta-max" in text  # eta_min
    assert "--causal-sync" in text and "--resume-override" in text


# ----------------------------------------------------------------------- 4. valid input unchanged


@pytest.mark.parametrize("cls", CONFIGS[1:])
def test_no_flags_give_the_dataclass_defaults(cls):
    assert parse_config(cls, []) == cls()


def test_boundary_values_parse():
    cfg = parse_config(SACConfig, ["--learning-starts", "0", "--gamma", "1", "--polyak", "1", "--eta-min", "0.8",
                                   "--threads", "0", "--reset-start", "0", "--layers", "0", "--dormancy-tau", "0"])
    assert (cfg.learning_starts, cfg.gamma, cfg.polyak, cfg.eta_min, cfg.layers) == (0, 1.0, 1.0, 0.8, 0)
    cql = parse_config(CQLConfig, ["--alpha-lr", "none", "--cql-alpha", "0", "--cql-target-action-gap", "-1000"])
    assert cql.alpha_lr is None and cql.cql_alpha == 0.0 and cql.cql_target_action_gap == -1000.0
    drm = parse_config(DrMConfig, ["--max-episode-steps", "0", "--aug-pad", "0", "--std-clip", "0", "--image-size", "15"])
    assert (drm.max_episode_steps, drm.aug_pad, drm.std_clip, drm.image_size) == (0, 0, 0.0, 15)


def test_new_flags_default_off():
    cfg = parse_config(SACConfig, [])
    assert cfg.causal_sync is False and cfg.resume_override is False
    cfg = parse_config(REDQConfig, ["--causal-sync", "--resume-override"])
    assert cfg.causal_sync is True and cfg.resume_override is True


# ----------------------------------------------------------------------- 5. --causal-sync


def _agents(tmp_path: Path, **kw: Any) -> dict[str, Any]:
    """One agent of every kind with causal weights, built from configs with ``kw``."""
    space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    small = dict(hidden=8, batch_size=8, causal_sample_size=20, out=str(tmp_path), **kw)
    online = dict(small, causal_interval=20)
    rng = np.random.default_rng(0)
    dataset = OfflineDataset(rng.normal(size=(100, 3)), rng.uniform(-1, 1, (100, 2)), rng.normal(size=100),
                             rng.normal(size=(100, 3)), np.zeros(100), np.zeros(100), name="toy")
    agents = {
        "sac": SACAgent(3, space, SACConfig(algo="ace", **online), CPU),
        "redq": REDQAgent(3, space, REDQConfig(algo="ace-redq", critics=3, **online), CPU),
        "bac": BACAgent(3, space, BACConfig(algo="ace-bac", **online), CPU),
        "cql": CQLAgent(dataset, space, CQLConfig(algo="cql-ace", **small), CPU),
        "drm": DrMAgent((3,), space, DrMConfig(algo="ace-drm", obs="state", feature_dim=4, **online), CPU),
    }
    return agents


@pytest.mark.parametrize(("method", "sync", "background"), [
    ("directlingam", True, False), ("directlingam", False, True), ("reward-row", True, False), ("reward-row", False, False),
])
def test_causal_sync_fits_every_agents_weights_in_the_foreground(tmp_path, monkeypatch, method, sync, background):
    from ace_plug.causal import tracker

    # a foreground slow estimator is imported at construction (seconds for lingam); not what is tested here
    monkeypatch.setattr(tracker, "preload_estimator", lambda method: None)
    agents = _agents(tmp_path, causal_method=method, causal_sync=sync)
    try:
        for name, agent in agents.items():
            assert agent.ace.causal_tracker is not None, name
            assert agent.ace.causal_tracker.background is background, name
    finally:
        for agent in agents.values():
            agent.close()


class LinearRewardEnv(gym.Env):
    """``r = 2 a_0 + 0.5 a_1 + 0 a_2 + 0.3 s_0 + U(-0.1, 0.1)``, fresh uniform states, 50-step
    episodes: every action dimension has a known linear effect (Pendulum-like tasks have one
    action dimension or effects the lasso prunes to 0, which leave all weights at 1)."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self._t = 0
        self._s = self.np_random.uniform(-1.0, 1.0, 2).astype(np.float32)
        return self._s, {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        a = np.asarray(action, dtype=np.float64)
        reward = 2.0 * a[0] + 0.5 * a[1] + 0.3 * float(self._s[0]) + 0.1 * self.np_random.uniform(-1.0, 1.0)
        self._s = self.np_random.uniform(-1.0, 1.0, 2).astype(np.float32)
        self._t += 1
        return self._s, float(reward), False, self._t >= 50, {}


LINEAR_ENV = "AcePlugTest/LinearReward-v0"
if LINEAR_ENV not in gym.registry:
    gym.register(id=LINEAR_ENV, entry_point=LinearRewardEnv)


@pytest.mark.slow  # ~15 s on 2 busy cores: importing lingam, 6 fits, 2 runs with their plots
def test_causal_sync_directlingam_runs_are_reproducible(tmp_path):
    """Foreground DirectLiNGAM fits land at their trigger steps, so two seeded runs agree exactly."""
    argv = ["--env", LINEAR_ENV, "--algo", "causal-sac", "--total-steps", "200", "--learning-starts", "100",
            "--hidden", "16", "--batch-size", "16", "--buffer-size", "1000", "--causal-sample-size", "100",
            "--causal-interval", "50", "--eval-every", "200", "--eval-episodes", "1", "--checkpoint-every", "200",
            "--log-every", "100", "--no-progress", "--device", "cpu", "--threads", "1", "--seed", "3",
            "--causal-method", "directlingam", "--causal-sync"]
    runs = [sac_ace.main([*argv, "--out", str(tmp_path / f"run{i}")]) for i in range(2)]
    histories = []
    for summary in runs:
        causal = summary["agent"].ace.causal_tracker
        assert causal.background is False and causal.method_name == "directlingam"
        histories.append([(h.step, np.asarray(h.weights).tolist()) for h in causal.history])
    assert [step for step, _ in histories[0]] == [100, 150, 200]  # every fit at its trigger step
    assert histories[0] == histories[1]
    w = np.asarray(histories[0][-1][1])
    assert w[0] > w[1] > w[2] and w.sum() == pytest.approx(3.0, rel=1e-5)  # effects 2 > 0.5 > 0 found
