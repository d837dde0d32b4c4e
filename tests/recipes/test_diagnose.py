"""recipes/diagnose.py: per-seed diagnostics read from a folder of runs (synthetic runs with known values)."""

import csv
import json
from pathlib import Path

import diagnose
import pytest
from scipy import stats

ROOT = Path(__file__).resolve().parents[2]


def _run(root: Path, seed: int, final_j: float, j_error: list[float], noise: list[float], psi: list[tuple]):
    d = root / "runs" / "fpo_ucb_a" / f"seed{seed}"
    d.mkdir(parents=True)
    (d / "summary.json").write_text(
        json.dumps({"env": "cliff_walker", "method": "fpo_ucb_a", "seed": seed, "final_J": final_j, "config": {}})
    )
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


def test_batch_terminated_is_a_diagnostic(tmp_path):
    d = tmp_path / "runs" / "naive" / "seed0"
    d.mkdir(parents=True)
    (d / "summary.json").write_text(
        json.dumps({"env": "cliff_walker", "method": "naive", "seed": 0, "final_J": 300.0, "config": {}})
    )
    (d / "metrics.csv").write_text("iteration,J,batch_terminated\n1,0,0.9\n2,0,0.1\n3,0,0.3\n4,0,0.2\n")
    diagnose.main([str(tmp_path), "--after", "1"])
    (run,) = json.loads((tmp_path / "diagnostics.json").read_text())["runs"]
    assert run["batch terminated"] == pytest.approx(0.2)  # the median of iterations 2-4
    assert "batch terminated" in (tmp_path / "diagnostics.md").read_text()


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


def _bo_run_with_gp_data(root: Path, seed: int, X, Y, own_noise: float, via: str = "checkpoint"):
    """A FITBO-like run folder with a BO schedule's data (cliff walker layout: ψ of 2, one iteration column,
    a 1-d fingerprint) in its newest checkpoint (``via="checkpoint"``) or, as a finished run keeps them, in its
    ``bo_data.pt`` only (``via="bo_data"``)."""
    import torch

    from torchrl_fpo.runs import RunCheckpointer, save_bo_data

    class Schedule:
        def state_dict(self):
            return {"X": X, "Y": Y, "layout": [2, 1]}

        def load_state_dict(self, state):
            pass

    d = root / "runs" / "fpo_fitbo_s" / f"seed{seed}"
    d.mkdir(parents=True)
    if via == "checkpoint":
        RunCheckpointer(d / "checkpoints", {"schedule": Schedule()}).save(X.shape[0])
    else:
        save_bo_data(d, Schedule().state_dict())
    (d / "summary.json").write_text(
        json.dumps(
            {
                "env": "cliff_walker",
                "method": "fpo_fitbo_s",
                "seed": seed,
                "final_J": 400.0 + seed,
                "config": {
                    "env": {"name": "cliff_walker", "options": {}},
                    "method": {
                        "name": "fpo_fitbo_s",
                        "schedule": {
                            "_target_": "torchrl_fpo.schedules.BOSchedule",
                            "surrogate": {"_target_": FITBO_TARGET, "likelihood": "warped"},
                        },
                    },
                },
            }
        )
    )
    with open(d / "metrics.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["iteration", "J", "fitbo_noise", "fitbo_ls_iteration", "psi_alpha", "psi_beta"])
        for i in range(1, X.shape[0] + 1):
            w.writerow([i, float(Y[i - 1]), own_noise, 0.01, 1.0, 1.0])
    return torch


FITBO_TARGET = "torchrl_fpo.bo.surrogates.FITBOSurrogate"


def test_ml_refit_reads_the_runs_gp_data_and_tells_noisy_from_smooth(tmp_path):
    """The refit reads X, Y from each run's checkpoint or bo_data.pt: on outputs that are a smooth function of the
    inputs
    it finds a small noise, on the same function plus noise of variance 1/4 of the signal's a large one."""
    import torch

    g = torch.Generator().manual_seed(0)
    n = 60
    X = torch.cat(
        [
            0.1 + 4.9 * torch.rand(n, 2, generator=g, dtype=torch.float64),
            torch.linspace(0, 1, n, dtype=torch.float64)[:, None],
            torch.zeros(n, 1, dtype=torch.float64),
            0.1 * torch.ones(n, 1, dtype=torch.float64),
        ],
        -1,
    )
    smooth = torch.sin(X[:, 0]) + torch.cos(0.7 * X[:, 1])
    noisy = smooth + 0.5 * smooth.std() * torch.randn(n, generator=g, dtype=torch.float64)
    _bo_run_with_gp_data(tmp_path, 0, X, smooth, own_noise=1e-3)
    _bo_run_with_gp_data(tmp_path, 1, X, noisy, own_noise=2e-3, via="bo_data")
    diagnose.main([str(tmp_path), "--ml-refit", "30"])
    saved = {d["seed"]: d["ml refit"] for d in json.loads((tmp_path / "diagnostics.json").read_text())["runs"]}
    assert saved[0]["windows"] == saved[1]["windows"] == 2
    assert saved[0]["run's noise"] == 1e-3 and saved[1]["run's noise"] == 2e-3
    assert saved[0]["ML noise"] < 0.01 < 0.03 < saved[1]["ML noise"], saved
    md = (tmp_path / "diagnostics.md").read_text()
    assert "Maximum-likelihood refit" in md and "| fpo_fitbo_s | 1 | 401 | 2 |" in md


def test_ml_refit_window_is_checked(tmp_path):
    with pytest.raises(SystemExit):
        diagnose.main([str(tmp_path), "--ml-refit", "2"])


@pytest.fixture(scope="module")
def trained_run(tmp_path_factory):
    """A folder with one one-iteration cliff walker run (60-step horizon), trained once for this module."""
    import sweep  # recipes/sweep.py

    root = tmp_path_factory.mktemp("trained")
    sweep.main(
        [
            "--env",
            "cliff_walker",
            "--methods",
            "naive",
            "--seeds",
            "0",
            "--iterations",
            "1",
            "--batch-size",
            "120",
            "--jobs",
            "1",
            "--out",
            str(root),
            "--extra",
            "num_envs=1",
            "env.horizon=60",
            "eval.max_nodes=15",
            "final_eval.rollouts_per_node=1",
            "final_eval.max_nodes=15",
        ]
    )
    return root


def _walking_run(trained: Path, root: Path, direction: float) -> Path:
    """A copy of ``trained`` whose final policy always steps in ``direction`` (+1: towards the cliff), its mean
    action 5 standard deviations from zero."""
    import shutil

    import torch

    shutil.copytree(trained, root, dirs_exist_ok=True)
    path = root / "runs" / "naive" / "seed0" / "final_policy.pt"
    state = torch.load(path, weights_only=True)
    linear = [k for k in state if k.endswith(".weight")]
    for k in linear:
        state[k] = torch.zeros_like(state[k])
    last_bias = linear[-1][: -len("weight")] + "bias"
    (scale_key,) = [k for k in state if k.endswith("state_independent_scale")]
    state[last_bias] = torch.full_like(state[last_bias], 5.0 * direction) * state[scale_key].exp()
    torch.save(state, path)
    return root


def test_final_theta_profile_matches_a_walk_computed_by_hand(trained_run, tmp_path):
    from torchrl_fpo.reporting import load_runs
    from torchrl_fpo.rollouts import final_theta_profile

    run = load_runs(_walking_run(trained_run, tmp_path, +1.0) / "runs")[0]
    low, high = final_theta_profile(run, [0.0, 1.0], episodes=8)
    # towards the cliff 0.025 a step from s0 in [-0.05, 0.05]: the cliff at 1 is reached after 38-42 steps, the
    # one at 2 not within 60 steps (the walk ends near 60 x 0.025 = 1.5, noise 0.005 a step)
    assert low["terminated"] == 1.0 and 38 <= low["length"] <= 43 and low["final_observation"] is None
    assert low["return"] == pytest.approx(0.025 * 40 * 39 / 2 - 5000.0, abs=5.0)
    assert high["terminated"] == 0.0 and high["length"] == 60
    assert high["final_observation"] == pytest.approx(1.5, abs=0.1)
    assert low["below_start"] == high["below_start"] == 0.0  # it walked towards the cliff in every episode
    assert high["return"] == pytest.approx(0.025 * 60 * 61 / 2, abs=4.0)
    assert final_theta_profile(run, [0.0, 1.0], episodes=8) == [low, high]  # seeded
    with pytest.raises(ValueError, match="thetas"):
        final_theta_profile(run, [])
    with pytest.raises(ValueError, match="episodes"):
        final_theta_profile(run, [0.5], episodes=0)


def test_per_theta_table_on_the_page(trained_run, tmp_path):
    root = _walking_run(trained_run, tmp_path, -1.0)  # away from the cliff: never falls, ends near -1.5
    diagnose.main([str(root), "--after", "0", "--per-theta", "0", "0.5", "--per-theta-episodes", "4"])
    saved = json.loads((root / "diagnostics.json").read_text())
    (d,) = saved["runs"]
    assert [e["terminated"] for e in d["per theta"]] == [0.0, 0.0]
    assert d["per theta"][-1]["final_observation"] == pytest.approx(-1.5, abs=0.1)
    assert [e["below_start"] for e in d["per theta"]] == [1.0, 1.0]  # every episode ended behind its start
    md = (root / "diagnostics.md").read_text()
    assert (
        "| method | seed | final J | final observation | below start | terminated, θ = 0 | terminated, θ = 0.5 |" in md
    )
    assert "| 1.00 | 0.00 | 0.00 |" in md  # below start, then terminated at each θ
    assert "4 fresh episodes" in md


def test_policy_at_is_the_mean_over_the_std(trained_run, tmp_path):
    import torch
    from tensordict import TensorDict

    from torchrl_fpo.reporting import load_runs
    from torchrl_fpo.rollouts import final_action_ratio
    from torchrl_fpo.runs import load_policy

    root = _walking_run(trained_run, tmp_path, -1.0)  # mean action -5 standard deviations everywhere
    run = load_runs(root / "runs")[0]
    assert final_action_ratio(run, [0.0, 1.2]) == pytest.approx([-5.0, -5.0], rel=1e-5)
    trained = load_runs(trained_run / "runs")[0]  # the trained policy: its own loc / scale, by its distribution
    obs = [0.2, 0.9]
    dist = load_policy(trained["path"]).get_dist(TensorDict({"observation": torch.tensor(obs)[:, None]}, [2]))
    assert final_action_ratio(trained, obs) == pytest.approx((dist.mean / dist.stddev).squeeze(-1).tolist(), rel=1e-5)
    diagnose.main([str(root), "--after", "0", "--policy-at", "0.5", "1"])
    (d,) = json.loads((root / "diagnostics.json").read_text())["runs"]
    assert d["policy at"] == [[0.5, pytest.approx(-5.0, rel=1e-5)], [1.0, pytest.approx(-5.0, rel=1e-5)]]
    assert "| method | seed | final J | observation 0.5 | observation 1 |" in (root / "diagnostics.md").read_text()


def test_per_theta_needs_the_final_policy(tmp_path):
    _run(tmp_path, 0, 470.0, [1.0], [0.1], [(0.1, 0.1)])
    with pytest.raises(SystemExit):
        diagnose.main([str(tmp_path), "--after", "0", "--per-theta", "0.5"])


def test_history_profiles_each_saved_policy(trained_run, tmp_path):
    """``--history`` rolls out every policy the run saved in the range: here one walking towards the cliff
    (saved after update 1, the run's only one) and one walking away from it (a policy file after update 2)."""
    import shutil

    from torchrl_fpo.reporting import load_runs
    from torchrl_fpo.runs import policy_file

    toward = _walking_run(trained_run, tmp_path / "toward", +1.0)
    root = _walking_run(trained_run, tmp_path / "away", -1.0)
    run = root / "runs" / "naive" / "seed0"
    (run / "policies").mkdir()
    shutil.copy(toward / "runs" / "naive" / "seed0" / "final_policy.pt", run / policy_file(1))
    shutil.copy(run / "final_policy.pt", run / policy_file(2))
    shutil.copy(run / "final_policy.pt", run / policy_file(7))  # outside the range: not profiled
    diagnose.main(
        [
            str(root),
            "--after",
            "0",
            "--per-theta",
            "0",
            "1",
            "--per-theta-episodes",
            "4",
            "--policy-at",
            "0.5",
            "--history",
            "1",
            "5",
        ]
    )
    (d,) = json.loads((root / "diagnostics.json").read_text())["runs"]
    one, two = d["history"]
    j = json.loads((run / "summary.json").read_text())
    assert one["iteration"] == 1 and two["iteration"] == 2
    assert one["J"] == pytest.approx(load_runs(root / "runs")[0]["metrics"][0]["J"])  # the run's J after update 1
    assert two["J"] is None  # the run logged one iteration
    assert [e["terminated"] for e in one["per theta"]] == [1.0, 0.0] and one["per theta"][-1]["below_start"] == 0.0
    assert [e["terminated"] for e in two["per theta"]] == [0.0, 0.0] and two["per theta"][-1]["below_start"] == 1.0
    assert one["policy at"] == [[0.5, pytest.approx(5.0, rel=1e-5)]]
    assert two["policy at"] == [[0.5, pytest.approx(-5.0, rel=1e-5)]]
    md = (root / "diagnostics.md").read_text()
    assert "## Saved policies, updates 1–5" in md and f"### naive, seed 0 (final J {j['final_J']:.4g})" in md
    assert "| iteration | J | ψ | below start | terminated, θ = 0 | terminated, θ = 1 | observation 0.5 |" in md
    assert "| 2 | – | – | 1.00 | 0.00 | 0.00 | -5.0 |" in md
    diagnose.main([str(root), "--after", "0", "--policy-at", "0.5", "--history", "1", "8", "--history-every", "7"])
    (d,) = json.loads((root / "diagnostics.json").read_text())["runs"]
    assert [e["iteration"] for e in d["history"]] == [7]
    assert "## Saved policies, updates 1–8, every 7 updates" in (root / "diagnostics.md").read_text()
    with pytest.raises(SystemExit):  # nothing to compute per policy
        diagnose.main([str(root), "--history", "1", "5"])
    with pytest.raises(SystemExit):
        diagnose.main([str(root), "--policy-at", "0.5", "--history", "5", "1"])
    with pytest.raises(SystemExit):
        diagnose.main([str(root), "--policy-at", "0.5", "--history", "1", "5", "--history-every", "0"])


def test_an_after_beyond_every_iteration_is_warned_about(tmp_path):
    psi = [(0.1, 0.1)] * 3
    _run(tmp_path, 0, 470.0, [1.0, 2.0, 3.0], [0.1, 0.2, 0.3], psi)
    with pytest.warns(RuntimeWarning, match=r"--after 50 leaves no iteration of 1 of 1 runs.*fpo_ucb_a seed 0 \(3"):
        diagnose.main([str(tmp_path), "--after", "50"])
