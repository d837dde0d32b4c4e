"""Run folders written by an earlier release resume with today's code and end exactly as they would have.

``tests/data/legacy_runs/<method>/`` holds a cliff walker run stopped after its
second of three iterations, as the release before the policy-optimiser seam wrote
it (its ``config.yaml``, ``metrics.csv`` and newest checkpoint), beside the
metrics and summary of the same run finished uninterrupted by that release.
Naive runs on the paper's TRPO preset (``trpo=rllab``), FPO-UCB(S) on the default
one (observation normalisation, the critic's time feature, a GP schedule).
"""

from __future__ import annotations

import csv
import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "tests" / "data" / "legacy_runs"
WALL_CLOCK = {"collect_s", "update_s", "eval_s", "schedule_s", "wall_s", "bo_fit_s", "bo_acq_s"}
COMMON = [
    "env=cliff_walker",
    "iterations=3",
    "batch_size=200",
    "num_envs=2",
    "env.horizon=40",
    "eval.max_nodes=15",
    "final_eval.max_nodes=15",
    "final_eval.rollouts_per_node=2",
    "checkpoint_every=1",
    "progress=false",
    "threads=1",
]
CASES = {
    "naive": ["method=naive"],
    "fpo_ucb_s": ["method=fpo_ucb_s", "optimizer=trpo", "model=default"],
}  # trpo=default then


def _rows(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return [{k: v for k, v in r.items() if k not in WALL_CLOCK} for r in csv.DictReader(f)]


@pytest.mark.parametrize("method", sorted(CASES))
def test_a_run_folder_of_the_earlier_release_resumes_and_ends_as_it_would_have(tmp_path, method):
    out = tmp_path / method
    shutil.copytree(DATA / method, out)
    expected_metrics = out / "expected_metrics.csv"
    expected_summary = json.loads((out / "expected_summary.json").read_text())
    res = subprocess.run(
        [sys.executable, str(ROOT / "recipes" / "train.py"), *COMMON, *CASES[method], f"output_dir={out}"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=600,
    )
    assert res.returncode == 0, res.stderr[-4000:]
    resumes = [json.loads(line) for line in (out / "resume_log.jsonl").read_text().splitlines()]
    assert [r["from_iteration"] for r in resumes] == [2]  # resumed from the old checkpoint, not started over
    assert _rows(out / "metrics.csv") == _rows(expected_metrics)
    summary = json.loads((out / "summary.json").read_text())
    for key in ("final_J", "final_J_mean_action", "env_steps", "eval_steps", "policy_parameters"):
        assert summary[key] == expected_summary[key], key
