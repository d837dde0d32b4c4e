"""The MuJoCo learning benchmarks' own systems run end to end at a tiny budget (their recipe overrides compose)."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("script, system", [("trpo_mujoco", "ours_rllab"), ("ppo_mujoco", "ours")])
def test_our_system_trains_evaluates_and_reports(tmp_path, script, system):
    out = tmp_path / "bench"
    res = subprocess.run(
        [
            sys.executable,
            str(ROOT / "benchmarks" / f"{script}.py"),
            "--tasks",
            "HalfCheetah-v5",
            "--systems",
            system,
            "--seeds",
            "0",
            "--steps",
            "8000",
            "--eval-every",
            "4000",
            "--jobs",
            "1",
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=600,
    )
    assert res.returncode == 0, res.stderr[-3000:]
    run = json.loads((out / "HalfCheetah-v5" / system / "seed0.json").read_text())
    assert run["env_steps"] >= 8000 and len(run["curve"]) >= 2 and run["wall_s"] > 0
    optimizer = run["config"]["optimizer"]["_target_"]
    assert optimizer == (
        "torchrl_fpo.objectives.PPOLoss" if script == "ppo_mujoco" else "torchrl_fpo.objectives.TRPOLoss"
    )
    assert f"| HalfCheetah-v5 | {system} | 1 |" in (tmp_path / "bench.md").read_text()
