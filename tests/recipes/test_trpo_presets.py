"""The trpo config group: rllab reproduces the numbers of the code before the group existed; the
standard MuJoCo tasks run with the default; old run configs upgrade to today's layout."""

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from omegaconf import OmegaConf

from torchrl_fpo.normalization import RunningObservationNorm
from torchrl_fpo.reporting import load_runs
from torchrl_fpo.runs import (
    compose_train_config,
    config_differences,
    cpu_kind,
    lifecycle,
    load_policy,
    renamed_group_error,
    upgrade_config,
    upgrade_method_name,
)
from torchrl_fpo.runs.lifecycle import RESUME_NEUTRAL_KEYS

ROOT = Path(__file__).resolve().parents[2]

GOLDEN = json.loads((Path(__file__).parent / "data" / "rllab_golden.json").read_text())


def mujoco_version() -> str:
    import mujoco

    return mujoco.__version__


def _compose(overrides):
    return compose_train_config(ROOT / "recipes" / "config", overrides)


def _matches(ref: dict, rows: list[dict], summary: dict, rel: float = 5e-7) -> str | None:
    """None if the run equals the reference (to ``rel``), else the first column that differs."""
    for col, values in ref["metrics"].items():  # metrics.csv holds 7 significant digits
        if [float(r[col]) for r in rows] != pytest.approx(values, rel=rel, abs=1e-12, nan_ok=True):
            return col
    # the final estimates depend on every step of the run, and summary.json keeps them whole
    for key in ("final_J", "final_J_mean_action"):
        if summary[key] != pytest.approx(ref[key], rel=max(rel, 1e-9)):
            return key
    return None


# The cliff walker's three iterations are torch arithmetic only: on another CPU its kernels differ in the last bits
# (the two recorded sets differ by at most 5.5e-6 relative), so it must equal every recorded set to 1e-5 on any CPU.
# HalfCheetah's are not: MuJoCo's contact dynamics amplify those last bits into other returns within two
# iterations (the recorded sets' first J differ by 15 %), so its check is bit-level and only on a CPU kind with a set.
CROSS_CPU_REL = {"cliff": 1e-5}


@pytest.mark.parametrize("name", sorted(GOLDEN["references"][0]["runs"]))
def test_rllab_reproduces_the_previous_code(tmp_path, name):
    """``optimizer=trpo_rllab model=rllab`` (once ``trpo=rllab``) gives the numbers of the code before the trpo
    group: the cliff walker's on any CPU (to 1e-5), and on a CPU kind with a recorded set, every run to its bits
    (a MuJoCo run: the set recorded with the installed MuJoCo release)."""
    refs = GOLDEN["references"]
    overrides = refs[0]["runs"][name]["overrides"]
    assert all(r["runs"][name]["overrides"] == overrides for r in refs)
    cfg = _compose(
        [*overrides, "optimizer=trpo_rllab", "model=rllab", f"output_dir={tmp_path}", "progress=false", "threads=1"]
    )
    summary = lifecycle.run(cfg, tmp_path)
    rows = list(csv.DictReader(open(tmp_path / "metrics.csv")))
    if name in CROSS_CPU_REL:
        for ref in refs:
            differing = _matches(ref["runs"][name], rows, summary, rel=CROSS_CPU_REL[name])
            assert differing is None, f"{differing} differs from the {ref['cpu']} reference beyond round-off"
    cpu = cpu_kind()
    release = mujoco_version()
    # the cliff walker is torch only: any set of this CPU; a MuJoCo run: the set of this CPU and MuJoCo release
    own = [r for r in refs if r["cpu"] == cpu and (name in CROSS_CPU_REL or r["mujoco"] == release)]
    if own:
        differing = _matches(own[0]["runs"][name], rows, summary)
        assert differing is None, f"{differing} differs from the {cpu} / mujoco {own[0]['mujoco']} reference"
    elif name not in CROSS_CPU_REL and not any(_matches(r["runs"][name], rows, summary) is None for r in refs):
        pytest.skip(
            f"no rllab reference recorded on this CPU ({cpu}) with mujoco {release}, and the MuJoCo run equals none "
            "of the others (expected across CPUs and releases); record one by running the reference's overrides at "
            "commit ec6dab1 here"
        )


def test_the_cliff_walker_keeps_rllab_and_the_mujoco_tasks_use_the_default():
    def groups(overrides):
        cfg = _compose(overrides)
        return OmegaConf.to_container(cfg.optimizer), OmegaConf.to_container(cfg.model)

    rllab = groups(["optimizer=trpo_rllab", "model=rllab"])
    default = groups(["optimizer=trpo", "model=default"])
    assert rllab[0] != default[0] and rllab[1] != default[1]
    for env in ("cliff_walker", "cliff_walker_nosre"):
        assert groups([f"env={env}"]) == rllab
        assert groups([f"env={env}", "optimizer=trpo", "model=default"]) == default  # the command line wins
    for env in ("half_cheetah", "ant", "half_cheetah_sre", "ant_sre"):
        assert groups([f"env={env}"]) == default
    (opt, model), (dopt, _) = rllab, default
    assert opt["lmbda"] == 1.0 and opt["bootstrap_truncated"] and not model["obs_norm"] and not model["critic_time"]
    # trpo_rllab is the default TRPO with three constants changed
    assert {k for k in opt if opt[k] != dopt[k]} == {"lmbda", "bootstrap_truncated", "critic_epochs"}
    assert opt["_target_"] == dopt["_target_"] == "torchrl_fpo.objectives.TRPOLoss"


def test_an_override_of_the_old_trpo_group_names_its_replacement():
    for arg in ("trpo=rllab", "trpo.max_kl=0.02", "+trpo.x=1"):
        assert "optimizer=trpo_rllab model=rllab" in renamed_group_error(["env=cliff_walker", arg])
    assert renamed_group_error(["optimizer.max_kl=0.02", "method=naive"]) is None  # today's spelling passes
    out = subprocess.run(
        [sys.executable, str(ROOT / "recipes" / "train.py"), "trpo=rllab"], capture_output=True, text=True, cwd=ROOT
    )
    assert out.returncode != 0 and "optimizer=trpo_rllab model=rllab" in out.stderr  # the recipe exits with it


@pytest.mark.parametrize("env", ["half_cheetah", "ant"])
def test_standard_task_smoke_run_and_its_policy_loads_with_the_statistics(tmp_path, env):
    cfg = _compose(
        [
            f"env={env}",
            "method=naive",
            "iterations=2",
            "batch_size=200",
            "num_envs=2",
            "env.horizon=100",
            "eval_every=1",
            "eval.rollouts_per_node=1",
            "final_eval.rollouts_per_node=1",
            f"output_dir={tmp_path}",
            "progress=false",
            "threads=1",
        ]
    )
    summary = lifecycle.run(cfg, tmp_path)
    rows = list(csv.DictReader(open(tmp_path / "metrics.csv")))
    assert len(rows) == 2 and all(math.isfinite(float(r["J"])) for r in rows)
    assert [c for c in rows[0] if c.startswith("psi")] == []  # θ is a constant: no ψ
    assert math.isfinite(summary["final_J_mean_action"]) and summary["config"]["model"]["obs_norm"]
    policy = load_policy(tmp_path)
    norms = [m for m in policy.modules() if isinstance(m, RunningObservationNorm)]
    assert len(norms) == 1 and int(norms[0].count) == int(rows[-1]["env_steps"])  # updated after each batch


def test_a_config_written_before_the_trpo_group_reads_as_rllab():
    """Two layouts back: TRPO under env.trpo (then the trpo group, then optimizer and model)."""
    old = {
        "seed": 0,
        "env": {
            "name": "cliff_walker",
            "policy": {"hidden": [5, 5], "activation": "tanh", "init_log_std": 0.0},
            "trpo": {"max_kl": 0.01, "lmbda": 1.0},
        },
    }
    new = upgrade_config(old)
    assert new["optimizer"] == {
        "max_kl": 0.01,
        "lmbda": 1.0,
        "bootstrap_truncated": True,
        "_target_": "torchrl_fpo.objectives.TRPOLoss",
    }
    assert new["model"] == {"init_log_std": 0.0, "obs_norm": False, "obs_norm_clip": 10.0, "critic_time": False}
    assert (
        "trpo" not in new
        and "trpo" not in new["env"]
        and new["env"]["policy"] == {"hidden": [5, 5], "activation": "tanh"}
    )
    assert new["imports"] == []
    assert upgrade_config(new) == new  # today's layout is left as it is


def test_a_committed_run_of_the_old_layout_matches_todays_config():
    run = ROOT / "experiments" / "cliff_walker_fitbo" / "runs" / "fpo_fitbo_s_linearised" / "seed0" / "config.yaml"
    saved = yaml.safe_load(run.read_text())
    assert "trpo" in saved["env"]  # written before the trpo group
    cfg = _compose(
        [
            "env=cliff_walker",
            "method=fpo_fitbo_s_linearised",
            "seed=0",
            f"output_dir={saved['output_dir']}",
            "progress=false",
            "threads=1",
        ]
    )
    assert (
        config_differences(upgrade_config(saved), OmegaConf.to_container(cfg, resolve=True), RESUME_NEUTRAL_KEYS) == []
    )


def test_a_half_cheetah_fpo_run_from_before_the_grid_search_reads_as_multistart():
    """A committed HalfCheetah SRE FPO-UCB(S) run, written before ψ's grid search and the 4-point refit became the
    task's defaults: it differs from today's config in exactly those two settings, and resumes with them set back."""
    run = ROOT / "experiments" / "half_cheetah_sre_trpo" / "runs" / "fpo_ucb_s" / "seed0" / "config.yaml"
    saved = upgrade_config(yaml.safe_load(run.read_text()))
    assert saved["method"]["schedule"]["psi_search"] == "multistart"
    base = [
        "env=half_cheetah_sre",
        "method=fpo_ucb_s",
        "seed=0",
        f"output_dir={saved['output_dir']}",
        "progress=false",
        "threads=1",
        "iterations=1000",
        "batch_size=5000",
        "num_envs=10",
    ]
    today = OmegaConf.to_container(_compose(base), resolve=True)
    assert today["method"]["schedule"]["psi_search"] == "grid"
    assert config_differences(saved, today, RESUME_NEUTRAL_KEYS) == [
        "method.schedule.psi_search",
        "method.schedule.surrogate.refit_every",
    ]
    before = _compose([*base, "tuning.bo_psi_search=multistart", "tuning.ucb_refit_every=1"])
    assert config_differences(saved, OmegaConf.to_container(before, resolve=True), RESUME_NEUTRAL_KEYS) == []
    naive = upgrade_config({"method": {"schedule": {"_target_": "torchrl_fpo.schedules.NaiveSchedule"}}})
    assert "psi_search" not in naive["method"]["schedule"]  # only a BO schedule has the option


@pytest.mark.parametrize("method", ["fpo_ucb_s", "fpo_ucb_a", "fpo_fitbo_s_linearised", "fpo_fitbo_a"])
def test_flat_bo_schedule_options_read_as_the_surrogate(method):
    """A run config written when BOSchedule took acquisition / kappa / fitbo_* flat: upgraded, it equals today's
    composed config of the same method (and a changed option is carried over, not reset to its default)."""
    fitbo = "fitbo" in method
    flat = {
        "_target_": "torchrl_fpo.schedules.BOSchedule",
        "_partial_": True,
        "acquisition": "fitbo" if fitbo else "ucb",
        "fingerprint": "action" if "_a" in method else "state",
        "per_dimension": False,
        "num_restarts": 8,
        "raw_samples": 256,
        "seed": 0,
    }
    if fitbo:
        flat.update(
            fitbo_samples=20,
            fitbo_burn_in=300,
            fitbo_warm_burn_in=10,
            fitbo_max_points=100,
            fitbo_reference_variance=False,
            fitbo_likelihood="linearised" if "linearised" in method else "warped",
        )
    else:
        flat.update(kappa=2.0, refit_every=1, ucb_fit_max_points=None)
    cfg = OmegaConf.to_container(_compose(["env=cliff_walker", f"method={method}", "seed=0"]), resolve=True)
    old = {
        **{k: v for k, v in cfg.items() if k != "config_version"},  # configs carried no version then
        "method": {**cfg["method"], "schedule": flat},
    }
    assert config_differences(upgrade_config(old), cfg) == []
    changed = upgrade_config({**old, "method": {**old["method"], "schedule": {**flat, "per_dimension": True}}})
    assert changed["method"]["schedule"]["surrogate"]["per_dimension"] is True
    assert "acquisition" not in changed["method"]["schedule"] and "kappa" not in changed["method"]["schedule"]


def test_a_ucb_run_from_before_the_output_warp_reads_as_none():
    """A committed cliff walker FPO-UCB(A) run written before `output_warp` existed resumes under today's config
    (the option's absence meant no warp); a FITBO surrogate's config does not get the UCB-only option."""
    run = ROOT / "experiments" / "cliff_walker_paper" / "runs" / "fpo_ucb_a" / "seed3" / "config.yaml"
    raw = yaml.safe_load(run.read_text())
    assert "output_warp" not in raw["method"]["schedule"]["surrogate"]
    saved = upgrade_config(raw)
    assert saved["method"]["schedule"]["surrogate"]["output_warp"] == "none"
    cfg = _compose(
        [
            "env=cliff_walker",
            "method=fpo_ucb_a",
            "seed=3",
            f"output_dir={saved['output_dir']}",
            "progress=false",
            "threads=1",
        ]
    )
    assert config_differences(saved, OmegaConf.to_container(cfg, resolve=True), RESUME_NEUTRAL_KEYS) == []
    bilog = _compose(
        [
            "env=cliff_walker",
            "method=fpo_ucb_a_bilog",
            "seed=3",
            f"output_dir={saved['output_dir']}",
            "progress=false",
            "threads=1",
        ]
    )
    assert config_differences(saved, OmegaConf.to_container(bilog, resolve=True), RESUME_NEUTRAL_KEYS) == [
        "method.name",
        "method.schedule.surrogate.output_warp",
    ]
    fitbo = ROOT / "experiments" / "cliff_walker_fitbo" / "runs" / "fpo_fitbo_s_linearised" / "seed0" / "config.yaml"
    assert "output_warp" not in upgrade_config(yaml.safe_load(fitbo.read_text()))["method"]["schedule"]["surrogate"]


@pytest.mark.parametrize("method", ["fpo_fitbo_s_linearised", "fpo_fitbo_s"])
def test_a_fitbo_run_from_before_the_noise_prior_option_reads_as_the_reference_prior(method):
    """A committed FITBO run written before `noise_prior_median` / `noise_prior_log_var` existed resumes under
    today's config of its method (their absence meant the reference's prior, 1e-3 and 0.1), and not under the
    broad-prior variant's."""
    run = ROOT / "experiments" / "cliff_walker_fitbo" / "runs" / method / "seed0" / "config.yaml"
    raw = yaml.safe_load(run.read_text())
    assert "noise_prior" not in run.read_text()
    saved = upgrade_config(raw)
    assert saved["method"]["schedule"]["surrogate"]["noise_prior_median"] == 1e-3
    assert saved["method"]["schedule"]["surrogate"]["noise_prior_log_var"] == 0.1
    base = ["env=cliff_walker", "seed=0", f"output_dir={saved['output_dir']}", "progress=false", "threads=1"]
    cfg = _compose([*base, f"method={method}"])
    assert config_differences(saved, OmegaConf.to_container(cfg, resolve=True), RESUME_NEUTRAL_KEYS) == []
    if method == "fpo_fitbo_s":
        broad = _compose([*base, f"method={method}_broad"])
        assert config_differences(saved, OmegaConf.to_container(broad, resolve=True), RESUME_NEUTRAL_KEYS) == [
            "method.name",
            "method.schedule.surrogate.noise_prior_log_var",
            "method.schedule.surrogate.noise_prior_median",
        ]


def test_fitbo_runs_saved_under_the_earlier_method_names_read_as_todays():
    """FITBO's default likelihood became the warped one: a committed run of the linearised likelihood saved as
    `fpo_fitbo_s` reads as `fpo_fitbo_s_linearised`, one saved as `fpo_fitbo_s_warped` as `fpo_fitbo_s`, in its
    upgraded config and in the report's runs; today's names and every other method are left alone."""
    runs = ROOT / "experiments" / "cliff_walker_fitbo" / "runs"
    lin = yaml.safe_load((runs / "fpo_fitbo_s_linearised" / "seed0" / "config.yaml").read_text())
    warped = yaml.safe_load((runs / "fpo_fitbo_s" / "seed0" / "config.yaml").read_text())
    assert (lin["method"]["name"], warped["method"]["name"]) == ("fpo_fitbo_s", "fpo_fitbo_s_warped")  # as saved
    assert upgrade_config(lin)["method"]["name"] == "fpo_fitbo_s_linearised"
    assert upgrade_config(warped)["method"]["name"] == "fpo_fitbo_s"
    loaded = load_runs(runs)
    assert {r["method"] for r in loaded} == {
        "fpo_fitbo_s",
        "fpo_fitbo_a",
        "fpo_fitbo_s_linearised",
        "fpo_fitbo_a_linearised",
    }
    every = [r for folder in (ROOT / "experiments").glob("*/runs") for r in load_runs(folder)]
    assert len(every) > len(loaded)
    misplaced = [r["path"] for r in every if Path(r["path"]).parent.name != r["method"]]
    assert misplaced == []  # every committed run sits in the folder its method's name gives (what sweeps resume)

    today = {
        m: OmegaConf.to_container(_compose(["env=cliff_walker", f"method={m}", "seed=0"]), resolve=True)
        for m in ("fpo_fitbo_a", "fpo_fitbo_a_linearised", "fpo_fitbo_a_broad", "fpo_ucb_a")
    }
    assert today["fpo_fitbo_a"]["method"]["schedule"]["surrogate"]["likelihood"] == "warped"  # the default
    for m, cfg in today.items():
        assert upgrade_config(cfg)["method"]["name"] == m
    broad = {
        **today["fpo_fitbo_a_broad"],
        "method": {**today["fpo_fitbo_a_broad"]["method"], "name": "fpo_fitbo_a_warped_broad"},
    }
    assert upgrade_method_name("fpo_fitbo_a_warped_broad", broad) == "fpo_fitbo_a_broad"
    # an old flat BOSchedule config without the likelihood option ran the linearised one
    flat = {
        "method": {
            "name": "fpo_fitbo_a",
            "schedule": {"_target_": "torchrl_fpo.schedules.BOSchedule", "acquisition": "fitbo"},
        }
    }
    assert upgrade_method_name("fpo_fitbo_a", flat) == "fpo_fitbo_a_linearised"
    once = upgrade_config(flat)
    assert once["method"]["name"] == "fpo_fitbo_a_linearised" and upgrade_config(once) == once
    # a name is renamed only on a FITBO surrogate's config
    assert upgrade_method_name("fpo_fitbo_s", today["fpo_ucb_a"]) == "fpo_fitbo_s"
    assert upgrade_method_name("fpo_fitbo_s", {}) == "fpo_fitbo_s"
