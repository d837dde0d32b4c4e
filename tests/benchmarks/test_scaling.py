"""benchmarks/scaling.py: the schedule, the growth factor, the per-run costs read from committed runs, the
estimate's arithmetic and the page (the measured parts themselves run only in the benchmark)."""

import itertools
import json
import random
import statistics
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def bench(load_benchmark):
    return load_benchmark("scaling")


def _optimal_makespan(costs, slots):
    best = float("inf")
    for assign in itertools.product(range(slots), repeat=len(costs)):
        loads = [0.0] * slots
        for c, s in zip(costs, assign):
            loads[s] += c
        best = min(best, max(loads))
    return best


def test_longest_first_schedule_is_within_grahams_bound_of_the_optimum(bench):
    assert bench.lpt([5, 4, 3, 3, 3], 2) == 10  # worked by hand: {5, 3}, {4, 3} then the last 3 on the 4 + 3 slot
    assert bench.lpt([2.0, 1.0], 100) == 2.0  # more slots than runs: the longest run
    rng = random.Random(0)
    for _ in range(30):
        costs = [rng.uniform(0.1, 5.0) for _ in range(rng.randint(2, 7))]
        slots = rng.randint(1, 3)
        opt = _optimal_makespan(costs, slots)
        span = bench.lpt(costs, slots)
        assert opt - 1e-9 <= span <= (4 / 3 - 1 / (3 * slots)) * opt + 1e-9
        assert span >= max(max(costs), sum(costs) / slots) - 1e-9


def test_growth_factor_and_iteration_times(bench, tmp_path):
    assert bench._growth([1.0, 1.0, 2.0, 2.0], 2, 4) == pytest.approx(6 / 4)
    # a run shorter than the budget continues at its last `tail` iterations' mean: (6 + 2 × 2) / (6 × 1)
    assert bench._growth([1.0, 1.0, 2.0, 2.0], 2, 6, tail=2) == pytest.approx(10 / 6)
    csv = tmp_path / "metrics.csv"
    csv.write_text("iteration,wall_s\n1,1.5\n2,4.0\n3,4.5\n")  # wall_s counts from the start of training
    assert bench._iteration_times(csv) == pytest.approx([1.5, 2.5, 0.5])


def test_committed_costs_are_read_from_the_runs(bench):
    folder = ROOT / "experiments" / "cliff_walker" / "runs"
    if not folder.exists():
        pytest.skip("no committed cliff walker runs")
    summaries = [json.loads(p.read_text()) for m in ("naive", "random") for p in folder.glob(f"{m}/seed*/summary.json")]
    c = bench.committed("cliff_walker", bench.BASELINE, 10)
    assert c["runs"] == len(summaries) > 0 and c["methods"] == ["naive", "random"]
    assert c["train_wall_s"] == pytest.approx(statistics.median(s["train_wall_s"] for s in summaries))
    assert c["growth"] > 0


def test_estimate_arithmetic_and_page(bench, monkeypatch, tmp_path):
    t10 = {
        ("half_cheetah_sre", bench.FPO): 3.0,
        ("half_cheetah_sre", bench.BASELINE): 2.0,
        ("ant_sre", bench.FPO): 8.0,
        ("ant_sre", bench.BASELINE): 6.0,
    }
    monkeypatch.setattr(bench, "first_iterations", lambda task, cls, k, workdir: {"t10_s": t10[task, cls]})
    growth = {}

    def committed(task, cls, k):
        growth[task, cls] = 1.0 + 0.1 * len(growth)
        it, batch = bench.PAPER[task]
        return {
            "folder": f"experiments/{task}",
            "runs": 3,
            "methods": ["x"],
            "iterations": it,
            "batch_size": batch,
            "growth": growth[task, cls],
            "train_wall_s": 900.0 + len(growth),
        }

    monkeypatch.setattr(bench, "committed", committed)
    e = bench.estimate(10, seeds=10, cores=100, workdir=tmp_path)
    cost = {(d["task"], d["class"]): d["run_s"] for d in e["per_run"]}
    for key, t in t10.items():
        assert cost[key] == pytest.approx(1000 * t * growth[key])
    assert cost["cliff_walker", bench.FPO] == 901.0  # the committed median, as it is
    counts = {t: sum(10 for _ in methods) for t, methods in bench.GRID.items()}
    assert e["runs_per_task"] == counts and e["runs"] == sum(counts.values())
    total = sum(cost[t, cls] * 10 for t, methods in bench.GRID.items() for cls in methods.values())
    assert e["core_hours"] == pytest.approx(total / 3600)
    assert e["wall_h"] >= e["lower_bound_h"] - 1e-12
    md = bench.to_markdown(
        {"estimate": e}, "python benchmarks/scaling.py", {"versions": {}, "cpu_count": 2}, (0.0, 0.0)
    )
    assert f"**{e['core_hours']:.0f} core-hours**" in md and "| ant_sre | fpo | 1000 × 12,500 | 8.00 |" in md


def test_bad_flags_are_named(bench, capsys):
    with pytest.raises(SystemExit):
        bench.main(["--cores", "0"])
    assert "--cores must be >= 1" in capsys.readouterr().err
