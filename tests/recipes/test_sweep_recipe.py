import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import sweep

ROOT = Path(__file__).resolve().parents[2]


def test_sweep_runs_reports_and_resumes(tmp_path, tmp_path_factory, capsys):
    args = [
        "--env",
        "cliff_walker",
        "--methods",
        "naive",
        "random",
        "--seeds",
        "0",
        "--iterations",
        "1",
        "--batch-size",
        "300",
        "--jobs",
        "2",
        "--out",
        str(tmp_path),
        "--extra",
        "num_envs=1",
        "env.horizon=60",
        "eval.max_nodes=15",
        "final_eval.rollouts_per_node=2",
        "final_eval.max_nodes=15",
    ]
    capsys.readouterr()
    sweep.main(args)
    lines = [line for line in capsys.readouterr().out.splitlines() if line.startswith("done ")]
    assert len(lines) == 2 and all(" seed 0: final J " in line for line in lines)  # a line per run, its J
    assert lines[-1].endswith("2 of 2 runs done, about 0 min left")
    for name in ("table.md", "results.json", "learning_curves.png", "psi_mean.png", "command.txt"):
        assert (tmp_path / name).exists(), name
    res = json.loads((tmp_path / "results.json").read_text())
    assert {r["method"] for r in res["table"]} == {"naive", "random"}
    assert "| naive | 1 |" in (tmp_path / "table.md").read_text()
    assert "recipes/sweep.py" in (tmp_path / "command.txt").read_text()
    page = (tmp_path / "README.md").read_text()  # the generated page: table, seeds, command, provenance
    assert "| naive | 1 |" in page and "Seeds per method: naive [0]; random [0]" in page
    assert (tmp_path / "command.txt").read_text().strip() in page and "Commits the runs were started at" in page
    assert "Unfinished" not in page
    capsys.readouterr()
    sweep.main(args)  # everything is there: nothing reruns
    assert capsys.readouterr().out.count("skip ") == 2
    # a page set beside another folder's runs, seed for seed (the same runs copied: differences zero)
    other = tmp_path_factory.mktemp("other")
    shutil.copytree(tmp_path / "runs", other / "runs")
    sweep.main(["--env", "cliff_walker", "--report-only", "--out", str(other), "--compare-with", str(tmp_path)])
    rel = os.path.relpath(tmp_path, other)
    assert (other / "compare.txt").read_text() == rel + "\n"
    page = (other / "README.md").read_text()
    assert f"against the runs of [`{rel}`]({rel}/README.md)" in page
    assert page.count("| +0.0 |") == 2  # naive and random, seed 0 each
    sweep.main(["--env", "cliff_walker", "--report-only", "--out", str(other)])  # compare.txt kept
    assert (other / "README.md").read_text() == page
    with pytest.raises(SystemExit):
        sweep.main(["--env", "cliff_walker", "--report-only", "--out", str(other), "--compare-with", str(other / "no")])
    assert "--compare-with must name experiment folders" in capsys.readouterr().err
    # rows of another folder's runs included in a page (here: random from the first folder beside naive)
    third = tmp_path_factory.mktemp("third")
    shutil.copytree(tmp_path / "runs" / "naive", third / "runs" / "naive")
    sweep.main(["--env", "cliff_walker", "--report-only", "--out", str(third), "--include", f"{tmp_path}:random"])
    rel = os.path.relpath(tmp_path, third)
    assert (third / "include.txt").read_text() == f"{rel} random\n"
    table = (third / "table.md").read_text()
    assert "| naive | 1 |" in table and "| random | 1 |" in table
    assert f"The rows of `random` are the runs of [`{rel}`]({rel}/README.md)" in table
    assert {r["method"] for r in json.loads((third / "results.json").read_text())["table"]} == {"naive", "random"}
    (third / "include.txt").write_text(f"{rel} naive\n")  # a method the folder has runs of itself
    with pytest.raises(ValueError, match=r"includes methods this folder has runs of too: \['naive'\]"):
        sweep.main(["--env", "cliff_walker", "--report-only", "--out", str(third)])
    (third / "include.txt").write_text(f"{rel} epopt\n")
    with pytest.raises(ValueError, match=r"holds no finished cliff_walker run of \['epopt'\]"):
        sweep.main(["--env", "cliff_walker", "--report-only", "--out", str(third)])
    with pytest.raises(SystemExit):
        sweep.main(["--env", "cliff_walker", "--report-only", "--out", str(third), "--include", str(third / "no")])
    assert "--include takes FOLDER:METHOD" in capsys.readouterr().err
    # a pooled row over two methods' runs together
    sweep.main(["--env", "cliff_walker", "--report-only", "--out", str(tmp_path), "--pool", "both=naive,random"])
    assert (tmp_path / "pool.txt").read_text() == "both naive random\n"
    res = json.loads((tmp_path / "results.json").read_text())
    finals = sorted(r["final_J"] for r in res["runs"])
    (pooled,) = res["pooled"]
    assert pooled["method"] == "both" and pooled["seeds"] == 2
    assert pooled["median"] == pytest.approx(sum(finals) / 2) and pooled["q1"] <= pooled["median"] <= pooled["q3"]
    table = (tmp_path / "table.md").read_text()
    assert "| both | 2 |" in table and "- `both`: `naive`, `random`" in table
    assert {r["method"] for r in res["table"]} == {"naive", "random"}  # the own rows stay as they were
    for bad, match in (
        ("naive naive random\n", "is a method of this table"),
        ("both naive epopt\n", r"no finished run of \['epopt'\]"),
        ("both naive\n", "fewer than two"),
    ):
        (tmp_path / "pool.txt").write_text(bad)
        with pytest.raises(ValueError, match=match):
            sweep.main(["--env", "cliff_walker", "--report-only", "--out", str(tmp_path)])
    with pytest.raises(SystemExit):
        sweep.main(["--env", "cliff_walker", "--report-only", "--out", str(tmp_path), "--pool", "both=naive"])
    assert "--pool takes LABEL=METHOD,METHOD" in capsys.readouterr().err


def test_sweep_on_a_discrete_mujoco_task(tmp_path):
    """The ψ plot of a discrete θ (q of the rare value) and the paper's column for the MuJoCo tasks."""
    args = [
        "--env",
        "half_cheetah_sre",
        "--methods",
        "naive",
        "enum",
        "--seeds",
        "0",
        "--iterations",
        "1",
        "--batch-size",
        "40",
        "--jobs",
        "2",
        "--out",
        str(tmp_path),
        "--extra",
        "num_envs=2",
        "env.horizon=20",
        "final_eval.rollouts_per_node=2",
    ]
    sweep.main(args)
    table = (tmp_path / "table.md").read_text()
    assert "| enum | 1 |" in table and "2442.8 / 2796.0 / 3428.4" in table  # Enum's HalfCheetah row in the paper
    assert (tmp_path / "psi_mean.png").stat().st_size > 0
    rows = json.loads((tmp_path / "results.json").read_text())["runs"]
    assert {r["method"] for r in rows} == {"naive", "enum"}
    assert (tmp_path / "velocities.png").stat().st_size > 0  # the final policies' velocity histograms
    readme = (tmp_path / "README.md").read_text()
    assert "velocities.png" in readme
    import mujoco

    # simulated with the release the runs were trained with: the caption names it and says nothing more
    assert f"(simulated with mujoco {mujoco.__version__})." in readme and "were trained with" not in readme


def test_final_velocities_are_the_steps_of_the_final_policy(tmp_path):
    from torchrl_fpo.reporting import load_runs
    from torchrl_fpo.rollouts import final_velocities

    sweep.main(
        [
            "--env",
            "half_cheetah_sre",
            "--methods",
            "naive",
            "--seeds",
            "0",
            "--iterations",
            "1",
            "--batch-size",
            "40",
            "--jobs",
            "1",
            "--out",
            str(tmp_path),
            "--extra",
            "num_envs=2",
            "env.horizon=20",
            "final_eval.rollouts_per_node=1",
        ]
    )
    run = load_runs(tmp_path / "runs")[0]
    v = final_velocities(run, theta=2.0, episodes=3)
    assert v.shape == (3 * 20,) and abs(v).max() < 20  # every step of three 20-step episodes, plausible speeds
    assert (final_velocities(run, theta=2.0, episodes=3) == v).all()  # seeded


def small(out, iterations, *extra):
    """A tiny one-run Naive sweep's arguments (``extra``: more overrides)."""
    return [
        "--env",
        "cliff_walker",
        "--methods",
        "naive",
        "--seeds",
        "0",
        "--batch-size",
        "300",
        "--jobs",
        "1",
        "--iterations",
        str(iterations),
        "--out",
        str(out),
        "--extra",
        "num_envs=1",
        "env.horizon=60",
        "eval.max_nodes=15",
        "final_eval.rollouts_per_node=2",
        "final_eval.max_nodes=15",
        "checkpoint_every=1",
        *extra,
    ]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie (exited, not yet reaped) counts as ended
    stat = Path(f"/proc/{pid}/stat")
    return not (stat.exists() and stat.read_text().split(")")[1].split()[0] == "Z")


def test_killing_a_sweep_ends_its_runs_and_a_locked_run_is_refused(tmp_path):
    args = small(tmp_path, 200)
    proc = subprocess.Popen(
        [sys.executable, str(ROOT / "recipes" / "sweep.py"), *args],
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    run_dir = tmp_path / "runs" / "naive" / "seed0"
    deadline = time.monotonic() + 120
    while not (run_dir / "checkpoints").is_dir():  # the run has started training
        assert proc.poll() is None and time.monotonic() < deadline
        time.sleep(0.05)
    child = int((run_dir / ".lock.owner").read_text())
    assert _alive(child)
    with pytest.raises(RuntimeError, match="is in use by another process"):  # a second sweep on the same runs
        sweep.main(args)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    deadline = time.monotonic() + 30
    while _alive(child):
        assert time.monotonic() < deadline, "the run outlived its sweep"
        time.sleep(0.05)


def test_a_sweep_refuses_runs_trained_with_other_settings(tmp_path, capsys):
    sweep.main(small(tmp_path, 1))
    with pytest.raises(ValueError, match=r"trained with other settings \(differing: eval.max_nodes\)"):
        sweep.main(small(tmp_path, 1, "eval.max_nodes=45"))
    capsys.readouterr()
    sweep.main(small(tmp_path, 2))  # more iterations: extended, not redone
    assert "resumed " in capsys.readouterr().out
    assert json.loads((tmp_path / "runs" / "naive" / "seed0" / "summary.json").read_text())["iterations"] == 2


def test_a_failed_run_shows_its_error_and_bad_arguments_are_named(tmp_path, capsys):
    with pytest.raises(RuntimeError, match="max_kl must be a finite number > 0"):
        sweep.main(small(tmp_path, 1, "optimizer.max_kl=-1"))
    for bad, message in (
        (["--methods", "nope"], "--methods must be among"),
        ([], "--methods needs at least one"),
        (["--methods", "naive", "--jobs", "0"], "--jobs must be >= 1"),
    ):
        with pytest.raises(SystemExit):
            sweep.main(["--out", str(tmp_path), *bad])
        assert message in capsys.readouterr().err


def test_a_relative_out_is_the_callers_folder_wherever_the_sweep_is_started(tmp_path, monkeypatch):
    """The runs land in ``<cwd>/<out>`` (the folder the sweep checks and reports), not under the checkout the
    training processes start in; command.txt keeps the argument as given."""
    name = f"sweep_out_{os.getpid()}"
    monkeypatch.chdir(tmp_path)
    sweep.main(small(name, 1))
    assert (tmp_path / name / "runs" / "naive" / "seed0" / "summary.json").exists()
    assert not (ROOT / name).exists()
    assert f"--out {name} " in (tmp_path / name / "command.txt").read_text()
    assert json.loads((tmp_path / name / "results.json").read_text())["table"][0]["seeds"] == 1


def test_psi_plot_leaves_out_the_methods_without_psi(tmp_path):
    """ALOQ searches the policy's parameters, not ψ: its metrics have no ψ columns, and the ψ plot draws the other
    methods (or nothing, when no method has ψ) instead of failing on them."""
    from torchrl_fpo import reporting as report

    fpo = {"method": "fpo_ucb_s", "config": {}, "metrics": [{"psi_alpha": 2.0, "psi_beta": 1.0 + i} for i in range(3)]}
    aloq = {"method": "aloq", "config": {}, "metrics": [{"aloq_theta": 0.5, "J": 1.0}] * 3}
    report.plot_psi_schedule("cliff_walker", [aloq, fpo], tmp_path / "psi.png")
    assert (tmp_path / "psi.png").read_bytes()[:4] == b"\x89PNG"
    report.plot_psi_schedule("cliff_walker", [aloq], tmp_path / "none.png")
    assert not (tmp_path / "none.png").exists()


def test_the_fixed_grid_is_plotted_apart_with_the_fpo_runs(tmp_path, fake_run):
    """Fixed(x) runs beside other methods: the main plot keeps the others, a second plot (the paper's Figure 5)
    draws the grid with the FPO runs; once no Fixed(x) run is left, that plot goes."""
    from torchrl_fpo import reporting as report

    targets = {
        "fixed_0.3": "torchrl_fpo.schedules.FixedSchedule",
        "fixed_0.5": "torchrl_fpo.schedules.FixedSchedule",
        "fpo_ucb_s": "torchrl_fpo.schedules.BOSchedule",
        "naive": None,
    }
    for method, target in targets.items():
        config = {"method": {"name": method, "schedule": {"_target_": target} if target else None}}
        fake_run(tmp_path / "runs", method, 0, [1.0, 2.0], wall_s=1.0, config=config)
    runs = report.load_runs(tmp_path)
    main, grid = report.learning_curve_groups(runs)
    assert sorted(r["method"] for r in main) == ["fpo_ucb_s", "naive"]
    assert sorted(r["method"] for r in grid) == ["fixed_0.3", "fixed_0.5", "fpo_ucb_s"]
    report.write_report(tmp_path, "cliff_walker")
    page = (tmp_path / "README.md").read_text()
    assert (tmp_path / "learning_curves_fixed.png").read_bytes()[:4] == b"\x89PNG"
    assert "learning_curves.png" in page and "learning_curves_fixed.png" in page
    # only Fixed(x) runs, or none: one plot of every run
    assert report.learning_curve_groups([r for r in runs if r["method"].startswith("fixed")])[1] == []
    for method in ("fixed_0.3", "fixed_0.5"):
        shutil.rmtree(tmp_path / "runs" / method)
    report.write_report(tmp_path, "cliff_walker")
    assert not (tmp_path / "learning_curves_fixed.png").exists()
    assert "learning_curves_fixed.png" not in (tmp_path / "README.md").read_text()
