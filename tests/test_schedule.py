"""The schedule a run took, read from its logs (integrations/analysis/schedule.py), by hand."""

from __future__ import annotations

import json
from pathlib import Path

from integrations.analysis.logs import find_runs
from integrations.analysis.schedule import describe_fits, describe_resets, run_schedule, schedule_rows


def _run(root: Path, algo: str, seed: int, files: dict[str, str]) -> None:
    folder = root / "HalfCheetah-v5" / algo / f"seed_{seed}"
    folder.mkdir(parents=True)
    (folder / "config.json").write_text(json.dumps({"env": "HalfCheetah-v5", "algo": algo, "seed": seed}))
    (folder / "eval.csv").write_text("step,return_mean,success_rate\n5000,0.0,\n10000,1.0,\n")
    for name, text in files.items():
        (folder / name).write_text(text)


def test_resets_and_fits_from_their_files_and_from_train_counters(tmp_path: Path) -> None:
    resets = "step,update,eta,dormancy\n25000,20000.0,0.1,0.1\n45000,40000.0,0.0,0.0\n"
    fits = "step,data_step,uniform\n" + "".join(f"{s},{s},0\n" for s in range(5000, 10001, 1000))
    train = "step,reset/count,causal/fits\n6000,0,1\n26000,1,2\n46000,2,3\n"
    for seed in (0, 1):
        _run(tmp_path, "ace", seed, {"resets.csv": resets, "fits.csv": fits, "train.csv": train})
    _run(tmp_path, "old-ace", 0, {"train.csv": train})  # logs without resets.csv / fits.csv
    _run(tmp_path, "sac", 0, {"train.csv": "step,dormancy\n6000,0.1\n"})
    runs = {(r.algo, r.seed): r for r in find_runs(tmp_path)}
    s = run_schedule(runs[("ace", 0)])
    assert s.resets == ((25000, 20000), (45000, 40000)) and s.reset_source == "resets.csv"
    assert s.fit_steps == tuple(range(5000, 10001, 1000)) and s.fits == 6 and s.last_step == 46000
    old = run_schedule(runs[("old-ace", 0)])
    assert old.resets == ((26000, -1), (46000, -1)) and old.reset_source == "train.csv"
    assert old.fits == 3 and old.fit_steps == () and old.fit_source == "train.csv"
    sac = run_schedule(runs[("sac", 0)])
    assert sac.resets == () and sac.reset_source == "none" and sac.fits == 0 and sac.fit_source == "none"
    both = [run_schedule(runs[("ace", k)]) for k in (0, 1)]
    assert describe_resets(both) == ("2 per run, at updates 20,000 and 40,000 (environment steps 25,000 and "
                                     "45,000), the same in every seed")
    assert describe_fits(both) == "6 per run, at environment steps 5,000 to 10,000 (every 1,000)"
    assert describe_resets([old]) == "2 per run, logged at environment steps 26,000 and 46,000, the same in every seed"
    assert describe_fits([old]) == "3 per run (counter of train.csv; steps not logged)"
    assert describe_resets([sac]) == "none" and describe_fits([sac]) == "none"
    rows = {r["algo"]: r for r in schedule_rows(list(runs.values()))}
    assert (rows["ace"]["seeds"], rows["ace"]["resets_max"], rows["ace"]["fits_min"]) == (2, 2, 6)


def test_seeds_that_differ_are_given_as_ranges(tmp_path: Path) -> None:
    _run(tmp_path, "ace", 0, {"resets.csv": "step,update\n25000,20000\n45000,40000\n", "train.csv": "step\n1\n"})
    _run(tmp_path, "ace", 1, {"resets.csv": "step,update\n26000,21000\n", "train.csv": "step\n1\n"})
    text = describe_resets([run_schedule(r) for r in sorted(find_runs(tmp_path), key=lambda r: r.seed)])
    assert text == "1-2 per run; the first at update 20,000-21,000, the last at update 21,000-40,000 (seeds differ)"
