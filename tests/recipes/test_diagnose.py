"""recipes/diagnose.py: per-seed diagnostics read from a folder of runs (synthetic runs with known values)."""

import csv
import json
import sys
from pathlib import Path

import pytest
from scipy import stats

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "recipes"))

import diagnose  # noqa: E402


def _run(root: Path, seed: int, final_j: float, j_error: list[float], noise: list[float], psi: list[tuple]):
    d = root / "runs" / "fpo_ucb_a" / f"seed{seed}"
    d.mkdir(parents=True)
    (d / "summary.json").write_text(json.dumps({"env": "cliff_walker", "method": "fpo_ucb_a", "seed": seed,
                                                "final_J": final_j, "config": {}}))
    with open(d / "metrics.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["iteration", "J", "J_error", "gp_noise", "psi_alpha", "psi_beta", "bo_fit_failures"])
        for i, (e, n, p) in enumerate(zip(j_error, noise, psi), start=1):
            w.writerow([i, 0.0, e, n if n is not None else "", p[0], p[1], 1 if i == 2 else 0])


def test_diagnostics_are_medians_after_the_cut_and_the_modal_psi(tmp_path):
    psi = [(0.1, 0.1), (0.1, 0.1), (0.1, 0.1), (2.0, 3.0), (0.1, 0.1)]
    _run(tmp_path, 0, 470.0, [99.0, 99.0, 1.0, 2.0, 3.0], [5.0, None, 0.1, 0.3, 0.2], psi)
    _run(tmp_path, 1, 300.0, [0.0, 0.0, 40.0, 50.0, 60.0], [0.0, 0.0, 0.5, 0.6, 0.7], psi)
    _run(tmp_path, 2, 400.0, [0.0, 0.0, 20.0, 30.0, 10.0], [0.0, 0.0, 0.2, 0.4, 0.3], psi)
    diagnose.main([str(tmp_path), "--after", "2"])
    saved = json.loads((tmp_path / "diagnostics.json").read_text())
    by_seed = {d["seed"]: d for d in saved["runs"]}
    assert by_seed[0]["J error"] == 2.0 and by_seed[0]["GP noise"] == 0.2  # iterations 3-5 only
    assert by_seed[1]["J error"] == 50.0
    assert by_seed[0]["modal psi"] == [0.1, 0.1] and by_seed[0]["modal psi share"] == pytest.approx(2 / 3)
    assert by_seed[0]["fit failures"] == 1
    assert by_seed[0]["GP output scale"] is None  # no such column: absent, not zero
    rho = saved["correlations"]["fpo_ucb_a"]["J error"]
    assert rho == pytest.approx(stats.spearmanr([470, 300, 400], [2, 50, 20]).statistic) and rho == -1.0
    md = (tmp_path / "diagnostics.md").read_text()
    assert "python recipes/diagnose.py" in md and "| fpo_ucb_a | 1 | 300 |" in md


def test_spearman_matches_scipy_with_ties():
    x, y = [1.0, 2.0, 2.0, 5.0, 3.0], [4.0, 1.0, 1.0, 0.0, 2.0]
    assert diagnose.spearman(x, y) == pytest.approx(stats.spearmanr(x, y).statistic)
    assert diagnose.spearman([1.0, 2.0], [2.0, 1.0]) is None
    assert diagnose.spearman([1.0, 1.0, 1.0], [1.0, 2.0, 3.0]) is None


def test_bad_folder_is_named(tmp_path):
    with pytest.raises(SystemExit):
        diagnose.main([str(tmp_path)])
    (tmp_path / "runs").mkdir()
    with pytest.raises(SystemExit):
        diagnose.main([str(tmp_path)])
