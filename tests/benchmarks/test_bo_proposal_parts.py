"""benchmarks/bo_proposal_parts.py on a tiny budget: the parts are measured on the proposal they describe."""

import json

import pytest


@pytest.fixture(scope="module")
def bench(load_benchmark):
    return load_benchmark("bo_proposal_parts")


@pytest.mark.parametrize("posterior", ["dense", "gpytorch"])
def test_parts_are_positive_and_the_whole_proposal_holds_them(bench, posterior):
    from torchrl_fpo.bo import proposal

    supports = proposal._DensePosterior.supports
    r = bench.measure(30, seed=0, points=16, posterior=posterior)
    assert proposal._DensePosterior.supports is supports  # restored after a gpytorch measurement
    assert all(r[k] > 0 for k in ("caches_s", "grid_s", "refine_s", "whole_s"))
    # the whole proposal runs the same three parts (and their Python around them): not far below their sum
    assert r["whole_s"] > 0.5 * (r["caches_s"] + r["grid_s"] + r["refine_s"])
    with pytest.raises(ValueError, match="posterior must be one of"):
        bench.measure(30, seed=0, posterior="exact")


def test_iteration_time_is_the_mean_over_the_window(bench, tmp_path):
    rows = ["iteration,wall_s"] + [f"{i},{2.5 * i:.4g}" for i in range(0, 1001)]
    (tmp_path / "metrics.csv").write_text("\n".join(rows) + "\n")
    assert bench.mean_iteration_s(tmp_path) == pytest.approx(2.5, rel=1e-3)
    (tmp_path / "metrics.csv").write_text("\n".join(rows[:500]) + "\n")
    with pytest.raises(ValueError, match="iteration 900 or 1000"):
        bench.mean_iteration_s(tmp_path)
    with pytest.raises(FileNotFoundError, match="no metrics.csv"):
        bench.mean_iteration_s(tmp_path / "missing")


def test_main_writes_the_table_with_command_and_provenance(bench, tmp_path):
    out = tmp_path / "parts"
    bench.main(["--sizes", "20", "--repeats", "1", "--out", str(out)])
    saved = json.loads(out.with_suffix(".json").read_text())
    assert [(r["n"], r["posterior"]) for r in saved["rows"]] == [(20, "dense"), (20, "gpytorch")]
    assert saved["iteration_s"] is None
    md = out.with_suffix(".md").read_text()
    assert saved["command"] in md and f"Commit {saved['provenance']['git_commit']}" in md
