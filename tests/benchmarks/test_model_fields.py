"""Smoke run of benchmarks/model_fields.py: both envs step, the table and JSON are written, bad flags named."""

import importlib.util
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
pytest.importorskip("mujoco")


def _load():
    spec = importlib.util.spec_from_file_location("model_fields", ROOT / "benchmarks" / "model_fields.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_tiny_run_writes_both_rates(tmp_path):
    bench = _load()
    out = tmp_path / "mf"
    results = bench.main(
        [
            "--tasks",
            "HalfCheetah-v5",
            "--rows",
            "2",
            "--episodes",
            "1",
            "--horizon",
            "20",
            "--rounds",
            "2",
            "--out",
            str(out),
        ]
    )
    (r,) = results
    assert r["plain_steps_per_s"] > 0 and r["fields_steps_per_s"] > 0 and r["ratio_min"] <= r["ratio"] <= r["ratio_max"]
    saved = json.loads(Path(f"{out}.json").read_text())
    assert saved["command"].startswith("python benchmarks/model_fields.py --tasks HalfCheetah-v5")
    assert "| HalfCheetah-v5 | direct | 2 |" in Path(f"{out}.md").read_text()
    with pytest.raises(SystemExit):
        bench.main(["--rounds", "0", "--out", str(out)])
