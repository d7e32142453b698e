"""The study spec: a TOML file of the grid (algorithms, environments, seeds, budgets) and the
agent flags of every run, with per-environment budgets and flags (``--spec file.toml``; see
``benchmarks/specs/paper_grid.toml``)."""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any


@dataclass(frozen=True)
class EnvSettings:
    """Per-environment settings of a study spec: a step budget and extra agent flags."""

    total_steps: int | None = None
    flags: tuple[str, ...] = ()


#: Study options a spec file may set (its top-level keys), with their command-line defaults.
SPEC_KEYS: dict[str, Any] = {"algos": ["ace", "sac"], "envs": ["HalfCheetah-v5"], "seeds": [0, 1, 2],
                             "total_steps": 20_000, "eval_every": 2_000, "flags": []}


def load_spec(path: Path) -> tuple[dict[str, Any], dict[str, EnvSettings]]:
    """Read a study spec (TOML): top-level ``algos``, ``envs``, ``seeds``, ``total_steps``,
    ``eval_every``, ``flags`` (agent flags for every run), and per-env tables
    ``[env."<name>"]`` with ``total_steps`` and ``flags``.

    Raises:
        SystemExit: the file is missing, not TOML, or has an unknown key or a wrong type.
    """
    try:
        data = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise SystemExit(f"--spec {path}: {exc}") from None
    env_tables = data.pop("env", {})
    unknown = sorted(set(data) - set(SPEC_KEYS))
    if unknown:
        raise SystemExit(f"--spec {path}: unknown keys {unknown}; known: {sorted(SPEC_KEYS)} and [env.\"<name>\"]")
    for key, value in data.items():
        expected = type(SPEC_KEYS[key])
        if not isinstance(value, expected) or (expected is list and key == "seeds" and
                                               not all(isinstance(s, int) for s in value)):
            raise SystemExit(f"--spec {path}: {key} must be a {expected.__name__}, got {value!r}")
    envs: dict[str, EnvSettings] = {}
    for name, table in env_tables.items():
        bad = sorted(set(table) - {"total_steps", "flags"})
        if bad:
            raise SystemExit(f"--spec {path}: [env.{name!r}] has unknown keys {bad}; known: total_steps, flags")
        envs[name] = EnvSettings(table.get("total_steps"), tuple(str(f) for f in table.get("flags", ())))
    data["flags"] = [str(f) for f in data.get("flags", [])]
    return data, envs
