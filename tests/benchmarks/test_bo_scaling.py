"""benchmarks/bo_scaling.py at a tiny size: the UCB variants and both FITBO likelihoods are timed and tabled,
the ratio column against the warped likelihood (FITBO's default)."""

import json
from pathlib import Path

import pytest


@pytest.fixture(scope="module")
def bench(load_benchmark):
    return load_benchmark("bo_scaling")


def test_tiny_run_times_both_fitbo_likelihoods(bench, tmp_path):
    out = tmp_path / "scaling"
    bench.main(["--sizes", "12", "--repeats", "1", "--fitbo-burn-in", "20", "--out", str(out)])
    (row,) = json.loads(Path(f"{out}.json").read_text())["rows"]
    assert row["n"] == 12 and set(row["fitbo"]) == {"warped", "linearised"}
    for v in row["fitbo"].values():
        assert v["sample_s"] > 0 and v["proposal_s"] > 0
        assert v["bo_step_s"] == pytest.approx(v["sample_s"] + v["proposal_s"])
    assert set(row["ucb"]) == {"all points", "all points, no H² reuse", "most recent 200"}
    md = Path(f"{out}.md").read_text()
    assert "| 12 | warped |" in md and md.split("| 12 | warped |")[1].splitlines()[0].endswith("| 1.00 |")
    ratio = row["fitbo"]["linearised"]["bo_step_s"] / row["fitbo"]["warped"]["bo_step_s"]
    assert "| 12 | linearised |" in md and md.split("| 12 | linearised |")[1].splitlines()[0].endswith(
        f"| {ratio:.2f} |"
    )


def test_ucb_only_has_no_fitbo_table(bench, tmp_path):
    out = tmp_path / "ucb"
    bench.main(["--sizes", "12", "--repeats", "1", "--no-fitbo", "--out", str(out)])
    (row,) = json.loads(Path(f"{out}.json").read_text())["rows"]
    assert "fitbo" not in row and "FITBO likelihood" not in Path(f"{out}.md").read_text()


def test_bad_burn_in_is_named(bench, capsys):
    with pytest.raises(SystemExit):
        bench.main(["--fitbo-burn-in", "0"])
    assert "--fitbo-burn-in must be >= 1" in capsys.readouterr().err
