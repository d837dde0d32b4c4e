"""benchmarks/time_split.py: the per-part means of an iteration window, "other", the median over seeds and the
whole-run ratio, checked on hand-made runs."""

import json

import pytest


@pytest.fixture(scope="module")
def bench(load_benchmark):
    return load_benchmark("time_split")


def _rows(n, eval_every, collect, update, eval_s, sched, gap, bo=None):
    rows, wall = [], 0.0
    for i in range(1, n + 1):
        e = eval_s if i % eval_every == 0 else 0.0
        wall += collect + update + e + sched + gap
        row = {
            "iteration": i,
            "collect_s": collect,
            "update_s": update,
            "eval_s": e,
            "schedule_s": sched,
            "wall_s": wall,
        }
        if bo:
            row.update(bo_fit_s=bo[0], bo_acq_s=bo[1])
        rows.append(row)
    return rows


def test_window_means_count_a_sparse_estimate_at_its_rate(bench):
    s = bench.window_split(_rows(20, 10, 1.0, 0.5, 2.0, 0.0, 0.1), (1, 20))
    assert s["eval_s"] == pytest.approx(0.2)  # 2 s every 10th iteration
    assert s["iteration_s"] == pytest.approx(1.0 + 0.5 + 0.2 + 0.1)
    assert s["other_s"] == pytest.approx(0.1) and s["iterations"] == 20
    assert bench.window_split(_rows(5, 1, 1, 1, 1, 0, 0), (6, 9)) is None


def test_per_iteration_bo_share_is_the_median_over_iterations(bench):
    rows = _rows(8, 1, 1.0, 0.5, 0.5, 0.0, 0.0)
    for i, r in enumerate(rows):  # a refit every 4th iteration: BO 1.0 s there, 0.2 s otherwise
        r["schedule_s"] = 1.0 if i % 4 == 0 else 0.2
    s = bench.window_split(rows, (1, 8))
    assert s["bo_share_median"] == pytest.approx(0.2 / 2.2)  # the median iteration has no refit
    assert s["schedule_s"] == pytest.approx((2 * 1.0 + 6 * 0.2) / 8)  # the mean counts the refits at their rate


def test_split_medians_over_seeds_and_ratio(bench, tmp_path):
    def run(method, seed, collect, wall):
        bo = (0.2, 0.1) if method == "fpo" else None
        d = tmp_path / "runs" / method / f"seed{seed}"
        d.mkdir(parents=True)
        rows = _rows(10, 1, collect, 0.5, 0.3, 0.3 if bo else 0.0, 0.0, bo)
        cols = sorted({k for r in rows for k in r})
        (d / "metrics.csv").write_text(
            ",".join(cols) + "\n" + "".join(",".join(str(r[c]) for c in cols) + "\n" for r in rows)
        )
        (d / "summary.json").write_text(
            json.dumps({"env": "cliff_walker", "method": method, "seed": seed, "train_wall_s": wall, "config": {}})
        )

    run("naive", 0, 1.0, 100.0)
    run("naive", 1, 3.0, 300.0)
    run("fpo", 0, 1.0, 400.0)
    md = bench.main([str(tmp_path), "--windows", "1-10", "--out", str(tmp_path / "ts")])
    table = json.loads((tmp_path / "ts.json").read_text())["table"]
    assert table["naive"]["windows"]["1-10"]["collect_s"] == pytest.approx(2.0)  # median of 1 and 3
    assert table["naive"]["train_wall_s"] == 200.0 and table["fpo"]["train_wall_s"] == 400.0
    assert "| fpo | 1 | 400 | 2.00× |" in md
    assert "0.300 (0.200 + 0.100)" in md
    assert "| 14.3 % | 14.3 % |" in md  # fpo: 0.3 of 2.1 s, every iteration alike


def test_bad_arguments_are_named(bench, tmp_path, capsys):
    with pytest.raises(SystemExit):
        bench.main([str(tmp_path)])
    assert "folder must be an experiment folder" in capsys.readouterr().err
    with pytest.raises(ValueError, match="first-last"):
        bench.parse_window("10")
    with pytest.raises(ValueError, match="1 <= first <= last"):
        bench.parse_window("5-2")
