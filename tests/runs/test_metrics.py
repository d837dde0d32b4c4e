"""torchrl_fpo.runs.metrics: metrics.csv's rounding, and appending equal to a whole rewrite."""

import csv

from torchrl_fpo.runs import MetricsFile, write_metrics


def test_metrics_csv_is_rounded(tmp_path):
    """Floats to 7 significant digits, wall-clock seconds to 4, ints and NaN as they are."""
    path = tmp_path / "metrics.csv"
    write_metrics(
        path,
        [
            {
                "iteration": 1,
                "J": 10.903887152671814,
                "kl": 0.009995079599320889,
                "collect_s": 0.2830820389999644,
                "bo_acq_value": float("nan"),
            },
            {"iteration": 2, "J": -1234567.891, "extra": 3},
        ],
    )
    with open(path) as f:
        rows = list(csv.DictReader(f))
    assert rows[0] == {
        "iteration": "1",
        "J": "10.90389",
        "kl": "0.00999508",
        "collect_s": "0.2831",
        "bo_acq_value": "nan",
        "extra": "",
    }
    assert rows[1]["J"] == "-1234568" and rows[1]["extra"] == "3"


def test_metrics_file_appends_and_equals_a_whole_rewrite(tmp_path):
    """Row by row, with a row that brings a new column (a rewrite) and rows appended around it: the file equals
    write_metrics of all rows after every step."""
    rows, f = [], MetricsFile(tmp_path / "metrics.csv")
    stream = [{"iteration": i, "J": 1.5 * i, "kl": float("nan") if i % 3 else 0.01} for i in range(1, 5)]
    stream.insert(2, {"iteration": 9, "J": 2.0, "kl": 0.5, "bo_acq_s": 0.123456})
    for row in stream:
        rows.append(row)
        f.write(rows)
        write_metrics(tmp_path / "whole.csv", rows)
        assert (tmp_path / "metrics.csv").read_text() == (tmp_path / "whole.csv").read_text()
    rows = rows[:2]  # other rows than those written (a restore): rewritten whole
    f.write(rows)
    write_metrics(tmp_path / "whole.csv", rows)
    assert (tmp_path / "metrics.csv").read_text() == (tmp_path / "whole.csv").read_text()
