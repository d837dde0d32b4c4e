import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "recipes"))
import sweep  # noqa: E402


def test_sweep_runs_reports_and_resumes(tmp_path, capsys):
    args = ["--env", "cliff_walker", "--methods", "naive", "random", "--seeds", "0", "--iterations", "1",
            "--batch-size", "300", "--jobs", "2", "--out", str(tmp_path),
            "--extra", "num_envs=1", "env.horizon=60", "eval.max_nodes=15", "final_eval.rollouts_per_node=2",
            "final_eval.max_nodes=15"]
    sweep.main(args)
    for name in ("table.md", "results.json", "learning_curves.png", "psi_mean.png", "command.txt"):
        assert (tmp_path / name).exists(), name
    res = json.loads((tmp_path / "results.json").read_text())
    assert {r["method"] for r in res["table"]} == {"naive", "random"}
    assert "| naive | 1 |" in (tmp_path / "table.md").read_text()
    assert "recipes/sweep.py" in (tmp_path / "command.txt").read_text()
    capsys.readouterr()
    sweep.main(args)  # everything is there: nothing reruns
    assert capsys.readouterr().out.count("skip ") == 2


def test_sweep_on_a_discrete_mujoco_task(tmp_path):
    """The ψ plot of a discrete θ (q of the rare value) and the paper's column for the MuJoCo tasks."""
    args = ["--env", "half_cheetah_sre", "--methods", "naive", "enum", "--seeds", "0", "--iterations", "1",
            "--batch-size", "40", "--jobs", "2", "--out", str(tmp_path),
            "--extra", "num_envs=2", "env.horizon=20", "final_eval.rollouts_per_node=2"]
    sweep.main(args)
    table = (tmp_path / "table.md").read_text()
    assert "| enum | 1 |" in table and "2442.8 / 2796.0 / 3428.4" in table  # Enum's HalfCheetah row in the paper
    assert (tmp_path / "psi_mean.png").stat().st_size > 0
    rows = json.loads((tmp_path / "results.json").read_text())["runs"]
    assert {r["method"] for r in rows} == {"naive", "enum"}
