"""benchmarks/bo_refit.py on the recorded HalfCheetah SRE run, a few iterations: the reference against itself
agrees everywhere; stale hyperparameters are reported; bad flags named."""

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def bench(load_benchmark):
    return load_benchmark("bo_refit")


def test_tiny_replay_writes_the_table(bench, tmp_path):
    out = tmp_path / "refit"
    (r,) = bench.main(["--starts", "950", "--span", "3", "--ks", "3", "--out", str(out)])
    v = r["k"][3]
    assert v["of"] == 3 and 1 <= v["same_psi"] <= 3  # iteration 951 is a refit in both: the same ψ
    assert v["max_lost"] >= v["median_lost"] >= 0 and r["refit_s"] > 0
    assert "| 951–953 | 3 |" in Path(f"{out}.md").read_text()


def test_bad_flags_are_named(bench, capsys):
    with pytest.raises(SystemExit):
        bench.main(["--starts", "990", "--span", "40"])
    assert "--starts must leave --span" in capsys.readouterr().err
