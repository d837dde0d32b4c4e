"""benchmarks/torchrl_versions.py and mujoco_versions.py: one tiny paired round with this interpreter as both
sides (the same release: equal hashes), and their refusals."""

import json
import sys

import pytest


def test_torchrl_versions_runs_both_sides_and_finds_the_same_numbers(load_benchmark, tmp_path):
    bench = load_benchmark("torchrl_versions")
    out = tmp_path / "tv"
    args = ["--python-b", sys.executable, "--rounds", "1", "--steps", "500", "--iterations", "1"]
    bench.main([*args, "--out", str(out)])
    saved = json.loads(out.with_suffix(".json").read_text())
    (a,), (b,) = saved["runs"]["A"], saved["runs"]["B"]
    assert a["params"] == b["params"] and a["collection"] > 0 and b["iteration_s"] > 0
    assert saved["versions"]["A"] == saved["versions"]["B"]
    md = out.with_suffix(".md").read_text()
    assert "Same parameters after the iterations: yes" in md and "| collection |" in md and "| iteration_s |" in md


def test_torchrl_versions_names_a_differing_run(load_benchmark):
    bench = load_benchmark("torchrl_versions")
    run = {"torchrl": "x", "tensordict": "y", "mujoco": "z", "collection": 100.0, "iteration_s": 2.0, "params": "a"}
    saved = {
        "command": "c",
        "provenance": {"git_commit": "abc", "cpu": "cpu"},
        "rounds": 2,
        "steps": 10,
        "rows": 2,
        "iterations": 1,
        "versions": {"A": run, "B": run},
        "runs": {"A": [run, run], "B": [dict(run, collection=150.0, iteration_s=1.0, params="b"), run]},
    }
    md = bench.render(saved)
    assert "| collection | 100 | 125 | 1.250 (1.000–1.500) |" in md
    assert "| iteration_s | 2.000 | 1.500 | 0.750 (0.500–1.000) |" in md
    assert "Same parameters after the iterations: no (A a; B a, b)" in md


@pytest.mark.parametrize("script", ["torchrl_versions", "mujoco_versions"])
def test_a_round_count_below_one_is_refused(load_benchmark, script):
    with pytest.raises(SystemExit):
        load_benchmark(script).main(["--python-b", sys.executable, "--rounds", "0"])
