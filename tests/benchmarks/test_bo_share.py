"""benchmarks/bo_share.py: the medians and the per-iteration BO share it reports, and its flags (the measurement
itself, a HalfCheetah run at the paper's batch, runs only in the benchmark)."""

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def bench(load_benchmark):
    return load_benchmark("bo_share")


def _row(i, fit, acq, it):
    return {
        "iteration": i,
        "bo_points": i,
        "collect_s": 1.0,
        "update_s": 2.0,
        "eval_s": 0.5,
        "bo_fit_s": fit,
        "bo_acq_s": acq,
        "iteration_s": it,
    }


def test_share_is_the_median_of_each_iteration_s_share(bench):
    rows = [_row(901, 0.3, 0.1, 4.0), _row(902, 0.1, 0.1, 4.0), _row(903, 0.5, 0.3, 8.0)]
    s = bench.summarise(rows)
    assert s["bo_share"] == pytest.approx(0.1)  # shares 0.1, 0.05, 0.1
    assert s["bo_s"] == pytest.approx(0.3 + 0.1) and s["iteration_s"] == 4.0
    # the mean share: mean BO seconds (0.3 + 0.1 + 0.5 + 0.3 + 0.1 + 0.1) / 3 over the mean iteration 16 / 3
    assert s["bo_share_mean"] == pytest.approx(1.4 / 16)
    assert s["bo_points"] == [901, 903] and s["first_iteration"] == 901 and s["iterations"] == 3
    md = bench.to_markdown(
        {"prefill": 900, "source": "x", **dict.fromkeys(bench.VARIANTS, s)},
        "python benchmarks/bo_share.py",
        {"versions": {}, "cpu_count": 2},
        (0.0, 0.0),
    )
    assert "| 8.8 % | 10.0 % |" in md and "iterations 901–903" in md
    assert all(label in md for label in bench.LABELS.values())


def test_bad_flags_are_named(bench, capsys):
    with pytest.raises(SystemExit):
        bench.main(["--iterations", "1"])
    assert "--iterations must be >= 2" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        bench.main(["--prefill", "0"])
    assert "--prefill must be between 1" in capsys.readouterr().err
