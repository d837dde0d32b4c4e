"""Smoke run of benchmarks/fitbo_test_functions.py with a tiny budget, and its resume cache."""

import importlib.util
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _load():
    spec = importlib.util.spec_from_file_location(
        "fitbo_test_functions", ROOT / "benchmarks" / "fitbo_test_functions.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


TINY = [
    "--problems",
    "forrester",
    "--seeds",
    "1",
    "--evaluations",
    "5",
    "--fitbo-samples",
    "3",
    "--fitbo-burn-in",
    "10",
    "--fitbo-warm-burn-in",
    "2",
    "--restarts",
    "2",
    "--raw-samples",
    "16",
]


def test_tiny_run_writes_table_and_resumes(tmp_path, capsys):
    bench = _load()
    out = tmp_path / "fitbo"
    bench.main([*TINY, "--out", str(out)])
    rows = json.loads(Path(f"{out}.json").read_text())["rows"]
    assert {r["method"] for r in rows} == {"fitbo", "fitbo-warped", "ucb", "ei"}
    for r in rows:
        assert r["regret"] >= r["best_true_regret"] >= -1e-9  # regrets are measured against the true optimum
        assert r["recommended_regret"] >= -1e-9
        assert r["seconds_per_proposal"] > 0
    table = Path(f"{out}.md").read_text()
    assert (
        "| forrester | fitbo |" in table
        and "regret of the recommendation" in table
        and "Command: `python benchmarks/fitbo_test_functions.py" in table
    )
    assert len(Path(f"{out}.runs.jsonl").read_text().splitlines()) == 4
    capsys.readouterr()
    bench.main([*TINY, "--out", str(out)])  # same settings: every run comes from the cache
    assert "4 of 4 runs already" in capsys.readouterr().out
    assert json.loads(Path(f"{out}.json").read_text())["rows"] == rows
    bench.main([*TINY, "--evaluations", "6", "--methods", "ucb", "--out", str(out)])  # new settings: rerun
    assert len(Path(f"{out}.runs.jsonl").read_text().splitlines()) == 5


@pytest.mark.parametrize(
    "bad, msg",
    [
        (["--problems", "rosenbrock"], "--problems"),
        (["--methods", "pi"], "--methods"),
        (["--evaluations", "3"], "--evaluations"),
        (["--jobs", "0"], "--jobs"),
    ],
)
def test_bad_arguments_name_the_flag(tmp_path, capsys, bad, msg):
    with pytest.raises(SystemExit):
        _load().main([*bad, "--out", str(tmp_path / "x")])
    assert msg in capsys.readouterr().err
