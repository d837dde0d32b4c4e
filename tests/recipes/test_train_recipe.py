"""Smoke runs of recipes/train.py with a tiny budget: every env and method config, and the exact CLI."""

import csv
import json
import math
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from torchrl_fpo.runs import compose_train_config, lifecycle, load_bo_data, read_component_state
from torchrl_fpo.runs.build import build
from torchrl_fpo.runs.loggers import close_logger, make_logger

ROOT = Path(__file__).resolve().parents[2]

TINY = [
    "iterations=2",
    "batch_size=600",
    "num_envs=2",
    "env.horizon=100",
    "progress=false",
    "eval.max_nodes=15",
    "final_eval.rollouts_per_node=2",
    "final_eval.max_nodes=15",
]
REQUIRED_METRICS = ["iteration", "env_steps", "eval_steps", "J", "J_error", "kl", "step_fraction", "wall_s"]
REQUIRED_SUMMARY = [
    "env",
    "method",
    "seed",
    "iterations",
    "env_steps",
    "final_J",
    "final_J_error",
    "final_J_mean_action",
    "wall_s",
    "config",
]


def _compose(overrides):
    return compose_train_config(ROOT / "recipes" / "config", overrides)


def _check_run(run_dir: Path, env: str, method: str, psi_cols, iterations=2):
    with open(run_dir / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == iterations
    for key in REQUIRED_METRICS + psi_cols:
        assert key in rows[0], key
        float(rows[0][key])
    summary = json.loads((run_dir / "summary.json").read_text())
    for key in REQUIRED_SUMMARY:
        assert key in summary, key
    assert summary["env"] == env and summary["method"] == method and summary["iterations"] == iterations
    assert summary["env_steps"] == int(rows[-1]["env_steps"]) >= iterations * 600
    assert summary["config"]["env"]["horizon"] == 100
    assert (run_dir / "logs" / "scalars" / "J.csv").exists()  # TorchRL's CSV logger
    return rows, summary


@pytest.mark.parametrize("env", ["cliff_walker", "cliff_walker_nosre"])
@pytest.mark.parametrize("method,extra", [("naive", []), ("random", []), ("fixed", ["method.schedule.psi=[0.5,3.0]"])])
def test_recipe_runs(tmp_path, env, method, extra):
    cfg = _compose([f"env={env}", f"method={method}", f"output_dir={tmp_path}", *TINY, *extra])
    summary = lifecycle.run(cfg, tmp_path)
    rows, _ = _check_run(tmp_path, env, method, ["psi_alpha", "psi_beta"])
    if method == "naive":
        assert all(float(r["psi_alpha"]) == 2.0 and float(r["psi_beta"]) == 1.0 for r in rows)
    if method == "fixed":
        assert all(float(r["psi_alpha"]) == 0.5 and float(r["psi_beta"]) == 3.0 for r in rows)
    if method == "random":
        assert rows[0]["psi_alpha"] != rows[1]["psi_alpha"]
    assert summary["policy_parameters"] == 47
    assert not (tmp_path / "bo_data.pt").exists()  # no GP data without BO


@pytest.mark.parametrize(
    "method",
    [
        "fpo_ucb_s",
        "fpo_ucb_a",
        "fpo_ucb_s_bilog",
        "fpo_ucb_a_bilog",
        "fpo_fitbo_s",
        "fpo_fitbo_a",
        "fpo_fitbo_s_linearised",
        "fpo_fitbo_a_linearised",
        "fpo_fitbo_s_broad",
    ],
)
def test_fpo_recipes_run(tmp_path, method):
    extra = (
        ["method.schedule.surrogate.num_samples=4", "method.schedule.surrogate.burn_in=10"] if "fitbo" in method else []
    )
    cfg = _compose(
        [
            "env=cliff_walker",
            f"method={method}",
            f"output_dir={tmp_path}",
            *TINY,
            "iterations=3",
            "method.schedule.raw_samples=32",
            "method.schedule.num_restarts=2",
            *extra,
        ]
    )
    lifecycle.run(cfg, tmp_path)
    with open(tmp_path / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 3
    prefix = "fitbo" if "fitbo" in method else "gp"
    for key in (
        "bo_fit_s",
        "bo_acq_s",
        "schedule_s",
        f"{prefix}_ls_psi_alpha",
        f"{prefix}_ls_iteration",
        f"{prefix}_ls_fingerprint",
        f"{prefix}_outputscale",
        f"{prefix}_noise",
    ):
        assert key in rows[0], key
    assert rows[-1][f"{prefix}_noise"] != ""  # the GP exists from the first observation on
    # the GP data are kept beside the policy: those of the final checkpoint, whatever becomes of it
    _, state = read_component_state(tmp_path, "schedule")
    data = load_bo_data(tmp_path)
    shutil.rmtree(tmp_path / "checkpoints")
    assert load_bo_data(tmp_path)["X"].shape[0] == len(rows)
    assert torch.equal(data["X"], state["X"]) and torch.equal(data["Y"], state["Y"])
    assert data["layout"] == list(state["layout"])
    summary = json.loads((tmp_path / "summary.json").read_text())
    surrogate = summary["config"]["method"]["schedule"]["surrogate"]
    if "fitbo" in method:
        assert surrogate["likelihood"] == ("linearised" if method.endswith("_linearised") else "warped")
        assert surrogate["noise_prior_median"] == (0.1 if method.endswith("_broad") else 1e-3)
    else:
        assert surrogate["output_warp"] == ("bilog" if method.endswith("_bilog") else "none")


@pytest.mark.parametrize(
    "env,method,workers",
    [
        ("half_cheetah_sre", "naive", 1),
        ("half_cheetah_sre", "enum", 2),
        ("ant_sre", "random", 1),
        ("ant_sre", "fpo_ucb_s", 1),
        ("half_cheetah_sre", "epopt", 1),
        ("half_cheetah_sre", "offer", 1),
        ("ant_sre", "fixed_0.3", 1),
    ],
)
def test_mujoco_recipes_run(tmp_path, env, method, workers):
    cfg = _compose(
        [
            f"env={env}",
            f"method={method}",
            f"output_dir={tmp_path}",
            "iterations=2",
            "batch_size=80",
            "num_envs=4",
            "env.horizon=20",
            f"env.options.num_workers={workers}",
            "progress=false",
            "final_eval.rollouts_per_node=2",
            "method.schedule.raw_samples=32" if "fpo" in method else "seed=0",
        ]
    )
    summary = lifecycle.run(cfg, tmp_path)
    with open(tmp_path / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 2 and summary["env"] == env
    psi_col = "psi_p4" if env == "half_cheetah_sre" else "psi_p1"
    assert psi_col in rows[0]
    if method == "enum":
        assert float(rows[0]["enum_steps_theta2"]) == float(rows[0]["enum_steps_theta4"]) == 40.0
    if method == "fixed_0.3":  # the Ant grid: ψ = P(fragile) pinned
        assert all(float(r["psi_p1"]) == 0.3 for r in rows)
    if method == "epopt":  # HalfCheetah's default: the upper tail, ε = 0.8
        assert summary["config"]["method"]["processor"]["tail"] == "upper"
        assert summary["config"]["method"]["epsilon"] == 0.8
    assert summary["policy_parameters"] > 10_000  # the (100, 100) policy
    values = ("2", "4") if env == "half_cheetah_sre" else ("0", "1")
    for v in values:  # per-θ diagnostics, every iteration and in the summary
        for key in (f"R_theta_{v}", f"len_theta_{v}", f"v_theta_{v}"):
            assert rows[-1][key] != "" and f"final_{key}" in summary, key
        assert 1 <= summary[f"final_len_theta_{v}"] <= 20
    # J is the p-weighted sum of the per-θ returns
    p_rare = 0.02 if env == "half_cheetah_sre" else 0.05
    J = (1 - p_rare) * summary[f"final_R_theta_{values[0]}"] + p_rare * summary[f"final_R_theta_{values[1]}"]
    assert J == pytest.approx(summary["final_J"], rel=1e-6, abs=1e-6)


def test_epopt_recipe_on_the_cliff_walker_keeps_the_lower_tail_after_its_warmup(tmp_path):
    cfg = _compose(["method=epopt", f"output_dir={tmp_path}", *TINY, "iterations=3", "method.processor.warmup=1"])
    summary = lifecycle.run(cfg, tmp_path)
    rows, _ = _check_run(tmp_path, "cliff_walker", "epopt", ["psi_alpha", "psi_beta"], iterations=3)
    assert float(rows[0]["epopt_kept_fraction"]) == 1.0 and float(rows[2]["epopt_kept_fraction"]) < 1.0
    assert summary["config"]["method"]["processor"] == {
        "_target_": "torchrl_fpo.baselines.EPOpt",
        "epsilon": 0.2,
        "tail": "lower",
        "warmup": 1,
    }


def test_offer_recipe_on_the_cliff_walker_moves_psi_and_weights_the_batch(tmp_path):
    cfg = _compose(["method=offer", f"output_dir={tmp_path}", *TINY, "iterations=3"])
    lifecycle.run(cfg, tmp_path)
    rows, _ = _check_run(tmp_path, "cliff_walker", "offer", ["psi_alpha", "psi_beta"], iterations=3)
    assert (float(rows[0]["psi_alpha"]), float(rows[0]["psi_beta"])) == (2.0, 1.0)  # starts at p(θ)
    assert (rows[1]["psi_alpha"], rows[1]["psi_beta"]) != (rows[0]["psi_alpha"], rows[0]["psi_beta"])
    assert float(rows[0]["offer_weight_mean"]) == pytest.approx(1.0)  # q = p: every weight is 1
    assert float(rows[2]["offer_second_moment"]) > 0


def test_eval_every(tmp_path):
    import math

    cfg = _compose(["method=random", f"output_dir={tmp_path}", "eval_every=2", *TINY])
    lifecycle.run(cfg, tmp_path)
    rows, summary = _check_run(tmp_path, "cliff_walker", "random", [])
    assert math.isnan(float(rows[0]["J"])) and not math.isnan(float(rows[1]["J"]))  # the last is always estimated
    assert not math.isnan(summary["final_J"])
    cfg = _compose(["method=fpo_ucb_s", f"output_dir={tmp_path / 'fpo'}", "eval_every=2", *TINY])
    with pytest.raises(ValueError, match="eval_every must be 1 with BOSchedule"):
        lifecycle.run(cfg, tmp_path / "fpo")


def test_fixed_without_psi_fails_clearly(tmp_path):
    cfg = _compose(["method=fixed", f"output_dir={tmp_path}", *TINY])
    with pytest.raises(Exception, match="psi"):
        lifecycle.run(cfg, tmp_path)


def test_cli(tmp_path):
    """The command of the issue, with a tiny budget on top."""
    out = tmp_path / "run"
    cmd = [
        sys.executable,
        str(ROOT / "recipes" / "train.py"),
        "env=cliff_walker",
        "method=naive",
        "iterations=3",
        f"output_dir={out}",
        "batch_size=600",
        "num_envs=2",
        "env.horizon=100",
        "progress=false",
        "eval.max_nodes=15",
        "final_eval.rollouts_per_node=2",
        "final_eval.max_nodes=15",
    ]
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    with open(out / "metrics.csv") as f:
        assert len(list(csv.DictReader(f))) == 3
    summary = json.loads((out / "summary.json").read_text())
    assert summary["iterations"] == 3 and "final J" in res.stdout
    assert [p.name for p in tmp_path.iterdir()] == ["run"]  # Hydra's own output went into output_dir too
    assert (out / ".hydra" / "config.yaml").exists()
    prov = summary["provenance"]
    assert prov["versions"]["torch"].startswith("2.") and prov["cpu_count"] >= 1 and prov["resumes"] == 0
    assert isinstance(prov["git_commit"], str) and len(prov["git_commit"]) == 40  # the tests run in a checkout


def test_multirun_resumes_into_a_fixed_sweep_dir(tmp_path):
    """Hydra's multirun (the joblib launcher, two jobs at a time) with a fixed ``hydra.sweep.dir``: one folder per
    job in the sweep layout runs/<method>/seed<k>/<the other overrides>, a rerun resumes (here: skips), and
    recipes/report.py reports the folder."""
    cmd = [
        sys.executable,
        str(ROOT / "recipes" / "train.py"),
        "-m",
        "env=cliff_walker",
        "method=naive,random",
        "seed=0,1",
        f"hydra.sweep.dir={tmp_path / 'sweep'}",
        *TINY,
        "iterations=1",
        "threads=1",
    ]
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    assert "Joblib.Parallel(n_jobs=2" in res.stdout + res.stderr  # the default launcher
    rest = (
        "batch_size=600,env.horizon=100,env=cliff_walker,eval.max_nodes=15,final_eval.max_nodes=15,"
        "final_eval.rollouts_per_node=2,iterations=1,num_envs=2"
    )
    runs = tmp_path / "sweep" / "runs"
    expected = [runs / m / f"seed{k}" / rest for m in ("naive", "random") for k in (0, 1)]
    assert sorted(p.parent for p in runs.rglob("summary.json")) == expected
    res = subprocess.run(
        [*cmd, "progress=true", "launcher=basic"], capture_output=True, text=True, cwd=tmp_path, timeout=300
    )
    assert res.returncode == 0, res.stderr[-3000:]
    assert res.stdout.count("already finished") == 4  # progress and the launcher are not part of the folder name
    import report

    md = report.main([str(tmp_path / "sweep")])
    assert "| naive | 2 |" in md and "| random | 2 |" in md
    assert (tmp_path / "sweep" / "README.md").exists() and (tmp_path / "sweep" / "learning_curves.png").exists()
    with pytest.raises(SystemExit):
        report.main([str(tmp_path / "sweep"), "--env", "ant_sre"])


@pytest.mark.parametrize(
    "override,message",
    [
        ("seed=abc", "seed must be an int >= 0, got 'abc'"),
        ("seed=-5", "seed must be an int >= 0, got -5"),
        ("num_envs=0", "num_envs must be an int >= 1, got 0"),
        ("batch_size=-5", "batch_size must be an int >= 1, got -5"),
        ("resume=maybe", "resume must be 'auto'"),
        ("checkpoint_every=-1", "checkpoint_every must be an int >= 0"),
        ("threads=abc", "threads must be null (torch's default) or an int >= 1"),
        ("threads=0", "threads must be null (torch's default) or an int >= 1"),
        ("progress=maybe", "progress must be true or false, got 'maybe'"),
        ("final_eval.rollouts_per_node=0", "rollouts_per_node must be a positive int"),
        ("optimizer.max_kl=nan", "optimizer.max_kl must be a finite number > 0"),
        ("optimizer.gamma=abc", "optimizer.gamma must be a number in (0, 1], got 'abc'"),
        ("optimizer.lmbda=2", "optimizer.lmbda must be a number in [0, 1], got 2"),
    ],
)
def test_bad_options_are_named(tmp_path, override, message):
    cfg = _compose(["env=cliff_walker", "method=naive", f"output_dir={tmp_path}", *TINY, "iterations=1", override])
    with pytest.raises(ValueError, match=re.escape(message)):
        lifecycle.run(cfg, tmp_path)


def _run_users_task(tmp_path, module: str, source: str, name: str, env_yaml: str, overrides: list[str]):
    """Writes the user's task module and env config, then runs the recipe on the task by name (``imports`` and
    Hydra's search path, no change to the package) in a subprocess."""
    (tmp_path / f"{module}.py").write_text(source)
    configs = tmp_path / "configs" / "env"
    configs.mkdir(parents=True)
    (configs / f"{name}.yaml").write_text(env_yaml)
    cmd = [
        sys.executable,
        str(ROOT / "recipes" / "train.py"),
        f"env={name}",
        f"imports=[{module}]",
        f"hydra.searchpath=[file://{tmp_path / 'configs'}]",
        *overrides,
    ]
    env = {**__import__("os").environ, "PYTHONPATH": str(tmp_path)}
    return subprocess.run(cmd, capture_output=True, text=True, cwd=tmp_path, timeout=300, env=env)


def test_a_users_registered_task_runs_by_name(tmp_path):
    """A task of the user's own: a module that calls register_env, an env config in the user's config folder,
    and the recipe run by name with ``imports`` and Hydra's search path (no change to the package)."""
    source = (
        "from torchrl_fpo.envs import CliffWalkerEnv, register_env\n"
        "from torchrl_fpo.envs.registry import EnvSpec\n"
        "from torchrl_fpo.variables import BetaVariable\n"
        "def build(batch_size, seed, *, cliff_shift, horizon):\n"
        "    return CliffWalkerEnv(batch_size, horizon=horizon, seed=seed, variable=BetaVariable((2.0, 2.0)),\n"
        "                          init_low=cliff_shift, init_high=cliff_shift)\n"
        "register_env(EnvSpec('shifted_cliff', build, lambda **o: BetaVariable((2.0, 2.0)),\n"
        "                     dict(cliff_shift=0.0, horizon=60)))\n"
    )
    env_yaml = (ROOT / "recipes" / "config" / "env" / "cliff_walker.yaml").read_text()
    env_yaml = env_yaml.replace("name: cliff_walker", "name: shifted_cliff")
    start = env_yaml.index("options:")
    end = env_yaml.index("policy:")
    env_yaml = env_yaml[:start] + "options:\n  cliff_shift: 0.02\n  horizon: ${env.horizon}\n" + env_yaml[end:]
    out = tmp_path / "run"
    res = _run_users_task(
        tmp_path,
        "my_tasks",
        source,
        "shifted_cliff",
        env_yaml,
        ["method=random", f"output_dir={out}", *TINY, "iterations=1", "threads=1"],
    )
    assert res.returncode == 0, res.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["env"] == "shifted_cliff" and summary["config"]["env"]["options"]["cliff_shift"] == 0.02
    assert summary["config"]["imports"] == ["my_tasks"]


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_a_users_mujoco_task_with_a_two_part_theta_runs_fpo(tmp_path):
    """A user's MuJoCo task by name: Hopper-v5 with θ = (torso mass factor ∈ {1, 2}, foot friction factor ~ Beta)
    written into each row's model (ModelFieldTask, registered with mujoco_task), trained by FPO-UCB(S): ψ has the
    three columns of the two parts and J is estimated over the product (enumeration × Gauss–Kronrod)."""
    pytest.importorskip("mujoco")
    source = (
        "from torchrl_fpo.envs import register_env\n"
        "from torchrl_fpo.envs.registry import mujoco_task\n"
        "from torchrl_fpo.envs.tasks import ModelFieldTask\n"
        "from torchrl_fpo.variables import BetaVariable, DiscreteVariable, ProductVariable\n"
        "def task(heavy_prob):\n"
        "    theta = ProductVariable([DiscreteVariable([1.0, 2.0], [1 - heavy_prob, heavy_prob]),\n"
        "                             BetaVariable((2.0, 2.0))], names=['mass', 'friction'])\n"
        "    return ModelFieldTask('Hopper-v5', theta, ('body_mass:torso', 'geom_friction:foot_geom:0'), "
        "scale=True)\n"
        "register_env(mujoco_task('hopper_mass_friction', task, heavy_prob=0.1))\n"
    )
    env_yaml = (ROOT / "recipes" / "config" / "env" / "half_cheetah.yaml").read_text()
    env_yaml = (
        env_yaml.replace("name: half_cheetah", "name: hopper_mass_friction")
        .replace(
            "options:                    # passed to torchrl_fpo.envs.make_env\n",
            "options:                    # passed to torchrl_fpo.envs.make_env\n  heavy_prob: 0.1\n",
        )
        .replace("eval_every: 10", "eval_every: 1")
    )
    out = tmp_path / "run"
    res = _run_users_task(
        tmp_path,
        "my_mj_tasks",
        source,
        "hopper_mass_friction",
        env_yaml,
        [
            "method=fpo_ucb_s",
            f"output_dir={out}",
            *TINY,
            "env.horizon=40",
            "eval.rollouts_per_node=1",
            "method.schedule.num_restarts=2",
            "method.schedule.raw_samples=32",
            "threads=1",
        ],
    )
    assert res.returncode == 0, res.stderr[-3000:]
    with open(out / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    cols = ["psi_mass_p2", "psi_friction_alpha", "psi_friction_beta"]
    assert len(rows) == 2 and all(c in rows[0] for c in cols)
    assert [tuple(r[c] for c in cols) for r in rows][0] != [tuple(r[c] for c in cols) for r in rows][1]
    summary = json.loads((out / "summary.json").read_text())
    assert math.isfinite(summary["final_J"]) and summary["final_J_error"] >= 0


def test_imports_must_be_module_names(tmp_path):
    cfg = _compose(["env=cliff_walker", "method=naive", f"output_dir={tmp_path}", *TINY, "imports=torchrl_fpo"])
    with pytest.raises(ValueError, match="imports must be a list of module names"):
        lifecycle.run(cfg, tmp_path)


ALOQ_TINY = [
    "method=aloq",
    "iterations=4",
    "eval_every=2",
    "env.horizon=60",
    "method.aloq.init_points=2",
    "method.aloq.num_restarts=1",
    "method.aloq.raw_samples=16",
    "eval.max_nodes=15",
    "final_eval.rollouts_per_node=2",
    "final_eval.max_nodes=15",
    "progress=false",
]


def test_aloq_recipe_runs_its_own_loop_with_the_same_columns(tmp_path):
    cfg = _compose([f"output_dir={tmp_path}", *ALOQ_TINY])
    summary = lifecycle.run(cfg, tmp_path)
    with open(tmp_path / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["iteration"]) for r in rows] == [1, 2, 3, 4]
    for key in ("env_steps", "eval_steps", "J", "J_error", "aloq_theta", "aloq_return", "wall_s"):
        assert key in rows[0], key
    assert rows[0]["J"] == "nan" and float(rows[1]["J"]) == float(rows[1]["J"])  # every 2nd rollout, and the last
    assert int(rows[-1]["env_steps"]) <= 4 * 60  # one rollout per iteration
    assert summary["method"] == "aloq" and summary["policy_parameters"] == 47


def test_aloq_resumes_exactly(tmp_path):
    from torchrl_fpo.runs import RunCheckpointer

    def rows_of(built, n):
        return [built.trainer.step() for _ in range(n)]

    straight = build(_compose([f"output_dir={tmp_path}", *ALOQ_TINY]))
    ref = rows_of(straight, 4)
    straight.trainer.shutdown()
    first = build(_compose([f"output_dir={tmp_path}", *ALOQ_TINY]))
    rows_of(first, 2)
    ck = RunCheckpointer(tmp_path / "ck", first.trainer.checkpoint_components())
    ck.save(2)
    first.trainer.shutdown()
    second = build(_compose([f"output_dir={tmp_path}", *ALOQ_TINY]))
    assert RunCheckpointer(tmp_path / "ck", second.trainer.checkpoint_components()).load_latest() == 2
    rest = rows_of(second, 2)
    second.trainer.shutdown()
    drop = ("wall_s", "aloq_fit_s", "aloq_acq_s", "collect_s", "eval_s")
    assert [{k: v for k, v in r.items() if k not in drop} for r in rest] == [
        {k: v for k, v in r.items() if k not in drop} for r in ref[2:]
    ]


def test_the_logger_group(tmp_path):
    cfg = _compose(["method=naive", f"output_dir={tmp_path}", *TINY])
    assert cfg.logger.backend == "csv"
    lifecycle.run(cfg, tmp_path)
    assert (tmp_path / "logs" / "scalars" / "kl.csv").exists()
    with pytest.raises(ValueError, match="logger.backend must be one of"):
        make_logger(_compose(["method=naive", "logger.backend=nope"]), tmp_path)


def test_the_tensorboard_logger_writes_every_iterations_scalars(tmp_path):
    """logger=tensorboard (the loggers extra): event files under <run>/logs whose J steps and values are the rows
    of metrics.csv."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    cfg = _compose(["method=naive", "logger=tensorboard", f"output_dir={tmp_path}", *TINY])
    lifecycle.run(cfg, tmp_path)
    events = EventAccumulator(str(tmp_path / "logs"))
    events.Reload()
    with open(tmp_path / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    logged = [(e.step, e.value) for e in events.Scalars("J")]
    assert [step for step, _ in logged] == [int(r["iteration"]) for r in rows]
    assert [v for _, v in logged] == pytest.approx([float(r["J"]) for r in rows], rel=1e-6)


def test_the_wandb_logger_runs_offline_with_the_runs_name_and_config(tmp_path, monkeypatch):
    """logger=wandb (the loggers extra), offline by default: one wandb run named <env>-<method>-seed<k> with the
    run's resolved config, its files under <run>/logs; a whole recipe run with it finishes."""
    monkeypatch.setenv("WANDB_SILENT", "true")
    cfg = _compose(["method=naive", "logger=wandb", f"output_dir={tmp_path}", *TINY, "seed=3"])
    logger = make_logger(cfg, tmp_path / "probe")
    try:
        run = logger.experiment
        assert run.name == "cliff_walker-naive-seed3" and run.settings.mode == "offline"
        assert run.config["env"]["name"] == "cliff_walker" and run.config["method"]["name"] == "naive"
        assert run.config["seed"] == 3
        assert Path(run.dir).resolve().is_relative_to((tmp_path / "probe" / "logs").resolve())
    finally:
        close_logger(logger)
    lifecycle.run(cfg, tmp_path / "run")
    assert list((tmp_path / "run" / "logs" / "wandb").glob("offline-run-*/run-*.wandb"))


def test_submitit_local_multirun_requeues_a_preempted_job_which_resumes(tmp_path):
    """A 2-job multirun through submitit on this machine: one job gets SIGUSR2 (submitit's preemption signal)
    mid-run, submitit requeues it, and the requeued job resumes from the run's checkpoint and finishes; both
    runs end with every iteration once."""
    pytest.importorskip("hydra_plugins.hydra_submitit_launcher")
    import os
    import signal
    import time

    sweep = tmp_path / "sweep"
    cmd = [
        sys.executable,
        str(ROOT / "recipes" / "train.py"),
        "-m",
        "launcher=submitit_local",
        "env=cliff_walker",
        "method=naive,random",
        f"hydra.sweep.dir={sweep}",
        *TINY,
        "iterations=24",
        "checkpoint_every=2",
        "threads=1",
    ]
    proc = subprocess.Popen(cmd, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 240
        naive = None
        while time.monotonic() < deadline and proc.poll() is None:
            try:  # checkpoints appear (and older ones go) while we look
                found = [
                    c
                    for d in (sweep / "runs" / "naive" / "seed0").glob("*/checkpoints")
                    for c in d.glob("checkpoint-*.torchrl")
                ]
            except FileNotFoundError:
                found = []
            if any(int(c.stem.split("-")[1]) >= 6 for c in found):
                naive = found[0].parents[1]
                break
            time.sleep(0.2)
        assert naive is not None, "the naive job never reached its 6th checkpoint"
        assert not (naive / "summary.json").exists()
        pid = int((naive / ".lock.owner").read_text().split()[0])  # the job's own process holds the run lock
        os.kill(pid, signal.SIGUSR2)
        out, _ = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, out[-3000:]
    log = [json.loads(line) for line in (naive / "resume_log.jsonl").read_text().splitlines()]
    assert len(log) == 1 and 6 <= log[0]["from_iteration"] < 24  # requeued once, resumed from a checkpoint
    for method in ("naive", "random"):
        (run,) = [p.parent for p in (sweep / "runs" / method).rglob("summary.json")]
        with open(run / "metrics.csv") as f:
            assert [int(r["iteration"]) for r in csv.DictReader(f)] == list(range(1, 25))
    assert json.loads((naive / "summary.json").read_text())["provenance"]["resumes"] == 1


def test_output_dir_is_refused_in_a_multirun(tmp_path):
    cmd = [
        sys.executable,
        str(ROOT / "recipes" / "train.py"),
        "-m",
        "launcher=basic",
        "method=naive,random",
        f"output_dir={tmp_path / 'one'}",
        f"hydra.sweep.dir={tmp_path / 'sweep'}",
        *TINY,
        "iterations=1",
    ]
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert res.returncode != 0 and "would send every job to one folder" in res.stderr
    assert not (tmp_path / "one" / "summary.json").exists()
    assert not (tmp_path / "sweep").exists()  # a refused multirun leaves no folder of its own
    res = subprocess.run(
        [c for c in cmd if not c.startswith("hydra.sweep.dir=")],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=300,
    )
    assert res.returncode != 0 and not (tmp_path / "multirun").exists()  # the default sweep folder: none either
    from omegaconf import OmegaConf

    leaf = OmegaConf.create({"a": "", "b": "x=1", "la": "${or_default:${a}}", "lb": "${or_default:${b}}"})
    assert (leaf.la, leaf.lb) == ("default", "x=1")  # a job with no other overrides gets its own leaf folder


@pytest.mark.slow  # Ray's start-up
def test_ray_multirun_on_a_local_ray_instance(tmp_path):
    """launcher=ray: a 2-job multirun as Ray tasks on a Ray instance of this machine, in the sweep layout; a rerun
    skips the finished runs."""
    pytest.importorskip("ray")
    cmd = [
        sys.executable,
        str(ROOT / "recipes" / "train.py"),
        "-m",
        "launcher=ray",
        "env=cliff_walker",
        "method=naive,random",
        f"hydra.sweep.dir={tmp_path / 'sweep'}",
        *TINY,
        "iterations=1",
        "threads=1",
    ]
    env = {k: v for k, v in __import__("os").environ.items() if k != "RAY_ADDRESS"}  # a Ray instance of its own
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=tmp_path, timeout=600, env=env)
    assert res.returncode == 0, res.stderr[-3000:]
    assert "Ray launcher: 2 jobs" in res.stdout + res.stderr
    summaries = sorted((tmp_path / "sweep" / "runs").rglob("summary.json"))
    assert [p.parts[-4] for p in summaries] == ["naive", "random"]
    written = [p.stat().st_mtime_ns for p in summaries]
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=tmp_path, timeout=600, env=env)
    assert res.returncode == 0, res.stderr[-3000:]
    assert [p.stat().st_mtime_ns for p in summaries] == written  # the finished runs were skipped, not redone


def test_a_users_method_config_without_a_name_takes_its_config_name(tmp_path):
    """A method yaml of the user's own that sets no ``name:`` runs under the name it was chosen by."""
    configs = tmp_path / "configs" / "method"
    configs.mkdir(parents=True)
    text = (ROOT / "recipes" / "config" / "method" / "random.yaml").read_text()
    (configs / "my_random.yaml").write_text(
        "\n".join(line for line in text.splitlines() if not line.startswith("name:"))
    )
    out = tmp_path / "run"
    cmd = [
        sys.executable,
        str(ROOT / "recipes" / "train.py"),
        "method=my_random",
        f"output_dir={out}",
        f"hydra.searchpath=[file://{tmp_path / 'configs'}]",
        *TINY,
        "iterations=1",
        "threads=1",
    ]
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    assert json.loads((out / "summary.json").read_text())["method"] == "my_random"


PPO_COLUMNS = ["kl", "clip_fraction", "entropy", "epochs"]


@pytest.mark.parametrize("method", ["naive", "fpo_ucb_s", "enum", "epopt", "offer", "random"])
def test_every_fpo_loop_method_trains_with_ppo(tmp_path, method):
    """optimizer=ppo with each kind of method: a schedule, a GP schedule, a processor that pins θ per row (Enum),
    one that keeps a subset (EPOpt, past its warm-up) and one that weights the batch (OFFER); PPO's columns in
    place of TRPO's."""
    extra = ["method.processor.warmup=1"] if method == "epopt" else []
    env = "half_cheetah_sre" if method == "enum" else "cliff_walker"  # Enum needs a discrete θ
    cfg = _compose([f"env={env}", f"method={method}", "optimizer=ppo", f"output_dir={tmp_path}", *TINY, *extra])
    lifecycle.run(cfg, tmp_path)
    with open(tmp_path / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 2 and all(math.isfinite(float(r["J"])) for r in rows)
    assert [c for c in rows[0] if c in PPO_COLUMNS + ["step_fraction", "improvement"]] == PPO_COLUMNS
    assert all(float(r["kl"]) > 0 and 1 <= float(r["epochs"]) <= 10 for r in rows)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["config"]["optimizer"]["_target_"] == "torchrl_fpo.objectives.PPOLoss"
    from torchrl_fpo.runs import load_policy

    assert load_policy(tmp_path) is not None  # the policy rebuilds from the model config alone


def test_aloq_refuses_a_policy_optimiser(tmp_path):
    cfg = _compose([f"output_dir={tmp_path}", *ALOQ_TINY, "optimizer=ppo"])
    with pytest.raises(ValueError, match=r"method=aloq \(ALOQ\) has no policy optimiser.*PPOLoss"):
        lifecycle.run(cfg, tmp_path)


@pytest.mark.parametrize(
    "override, message",
    [
        ("optimizer._target_=torch.nn.Linear", "torch.nn.Linear must be a policy optimiser .*lacks compute_advantage"),
        ("optimizer._target_=no.such.Loss", "optimizer._target_: cannot import 'no.such.Loss'"),
        ("+optimizer.no_such_option=1", "optimizer \\(torchrl_fpo.objectives.PPOLoss\\): .*no_such_option"),
        ("model.obs_norm=maybe", "model.obs_norm must be a bool, got 'maybe'"),
    ],
)
def test_bad_optimizer_and_model_options_are_named(tmp_path, override, message):
    cfg = _compose(["env=cliff_walker", "method=naive", "optimizer=ppo", f"output_dir={tmp_path}", *TINY, override])
    with pytest.raises(ValueError, match=message):
        lifecycle.run(cfg, tmp_path)
