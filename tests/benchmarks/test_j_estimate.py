"""benchmarks/j_estimate.py: one paired round on HalfCheetah SRE, its results file and its checks."""

import json

import pytest


@pytest.fixture(scope="module")
def bench(load_benchmark):
    return load_benchmark("j_estimate")


def test_one_round_writes_both_timings_and_finds_them_identical(bench, tmp_path):
    out = tmp_path / "j"
    bench.main(["--tasks", "half_cheetah_sre", "--rounds", "2", "--out", str(out)])
    data = json.loads(out.with_suffix(".json").read_text())
    assert data["command"] == f"python benchmarks/j_estimate.py --tasks half_cheetah_sre --rounds 2 --out {out}"
    (r,) = data["results"]
    assert r["identical_in_every_round"] is True
    assert r["rows"] == 10 and r["horizon"] == 500 and r["steps_per_estimate"] == 5000
    assert r["env_step_s"] > 0 and r["lean_s"] > 0
    assert r["ratio_min"] <= r["lean_over_env_step"] <= r["ratio_max"]
    assert r["physics_s"] > 0  # the bare physics of the same steps was measured (its size is the benchmark's)
    md = out.with_suffix(".md").read_text()
    assert "| half_cheetah_sre | 10 x 500 | 5,000 | 2 |" in md and md.rstrip().endswith("| yes |")


def test_a_differing_estimate_is_caught(bench):
    """The check compares every rollout entry: a result changed in one entry is not 'the same'."""
    from types import SimpleNamespace

    import torch
    from tensordict import TensorDict

    td = TensorDict({"a": torch.zeros(2, 3), "next": {"b": torch.ones(2, 3)}}, [2, 3])
    a = SimpleNamespace(value=1.0, error=0.1, num_steps=6, rollouts=td)
    b = SimpleNamespace(value=1.0, error=0.1, num_steps=6, rollouts=td.clone())
    assert bench._same(a, b)
    b.rollouts["next", "b"][1, 2] = 2.0
    assert not bench._same(a, b)
    c = SimpleNamespace(value=1.0, error=0.2, num_steps=6, rollouts=td)
    assert not bench._same(a, c)


def test_rounds_below_one_are_refused(bench):
    with pytest.raises(SystemExit):
        bench.main(["--rounds", "0"])
