"""torchrl_fpo.runs.migrations: each step alone (a config of the layout before it in, the layout after it out),
the steps in order by version, and today's composed config as the newest layout."""

from pathlib import Path

import pytest
from omegaconf import OmegaConf

from torchrl_fpo.runs import CONFIG_VERSION, MIGRATIONS, compose_train_config, upgrade_config, upgrade_method_name

ROOT = Path(__file__).resolve().parents[2]
STEP = {m.version: m.apply for m in MIGRATIONS}
BO = "torchrl_fpo.schedules.BOSchedule"
UCB, FITBO = "torchrl_fpo.bo.surrogates.UCBSurrogate", "torchrl_fpo.bo.surrogates.FITBOSurrogate"


def test_versions_run_one_to_today_and_todays_config_is_the_newest_layout():
    assert [m.version for m in MIGRATIONS] == list(range(1, CONFIG_VERSION + 1))
    today = OmegaConf.to_container(
        compose_train_config(ROOT / "recipes" / "config", ["method=fpo_fitbo_s"]), resolve=True
    )
    assert today["config_version"] == CONFIG_VERSION and upgrade_config(today) == today


def test_step_1_trpo_settings_leave_the_env_config():
    out = STEP[1]({"env.trpo.max_kl": 0.01, "env.policy.init_log_std": -0.5, "env.policy.hidden": [32]})
    assert out == {"trpo.max_kl": 0.01, "trpo.init_log_std": -0.5, "env.policy.hidden": [32]}


def test_step_2_flat_bo_options_become_the_surrogate():
    flat = {
        "method.schedule._target_": BO,
        "method.schedule.acquisition": "fitbo",
        "method.schedule.seed": 3,
        "method.schedule.fitbo_samples": 8,
        "method.schedule.kappa": 2.0,
        "method.schedule.fingerprint": "state",
    }
    out = STEP[2](flat)
    assert "method.schedule.acquisition" not in out and "method.schedule.fitbo_samples" not in out
    assert out["method.schedule.surrogate._target_"] == FITBO and out["method.schedule.surrogate.num_samples"] == 8
    assert out["method.schedule.surrogate.likelihood"] == "linearised" and out["method.schedule.surrogate.seed"] == 3
    assert "method.schedule.kappa" not in out and out["method.schedule.fingerprint"] == "state"  # UCB's, dropped
    ucb = STEP[2](
        {
            "method.schedule._target_": BO,
            "method.schedule.acquisition": "ucb",
            "method.schedule.ucb_fit_max_points": 200,
        }
    )
    assert ucb["method.schedule.surrogate._target_"] == UCB and ucb["method.schedule.surrogate.fit_max_points"] == 200
    assert STEP[2]({"method.schedule._target_": "torchrl_fpo.schedules.NaiveSchedule"}) == {
        "method.schedule._target_": "torchrl_fpo.schedules.NaiveSchedule"
    }
    with pytest.raises(ValueError, match="must be 'ucb' or 'fitbo'"):
        STEP[2]({"method.schedule._target_": BO, "method.schedule.acquisition": "ei"})


def test_step_3_the_trpo_group_splits_into_optimizer_and_model():
    out = STEP[3](
        {
            "trpo.max_kl": 0.02,
            "trpo.init_log_std": 0.0,
            "trpo.obs_norm": True,
            "trpo.critic_time": True,
            "trpo.obs_norm_clip": 5.0,
        }
    )
    assert out == {
        "optimizer.max_kl": 0.02,
        "model.init_log_std": 0.0,
        "model.obs_norm": True,
        "model.critic_time": True,
        "model.obs_norm_clip": 5.0,
    }


def test_step_4_absent_options_read_as_what_the_run_did():
    out = STEP[4]({"method.schedule._target_": BO, "method.schedule.surrogate._target_": FITBO, "model.obs_norm": True})
    assert out["model.obs_norm"] is True  # present: kept
    assert out["optimizer._target_"] == "torchrl_fpo.objectives.TRPOLoss" and out["optimizer.bootstrap_truncated"]
    assert out["method.schedule.psi_search"] == "multistart" and out["policy_every"] == 0
    assert out["method.schedule.surrogate.likelihood"] == "linearised"
    assert out["method.schedule.surrogate.noise_prior_median"] == 1e-3
    naive = STEP[4]({"method.schedule._target_": "torchrl_fpo.schedules.NaiveSchedule"})
    assert "method.schedule.psi_search" not in naive and "method.schedule.surrogate.likelihood" not in naive


def test_step_5_fitbo_methods_read_under_todays_names():
    base = {"method.schedule._target_": BO, "method.schedule.surrogate._target_": FITBO}
    lin = {**base, "method.name": "fpo_fitbo_s", "method.schedule.surrogate.likelihood": "linearised"}
    assert STEP[5](lin)["method.name"] == "fpo_fitbo_s_linearised"
    warped = {**base, "method.name": "fpo_fitbo_a_warped_broad", "method.schedule.surrogate.likelihood": "warped"}
    assert STEP[5](warped)["method.name"] == "fpo_fitbo_a_broad"
    assert STEP[5]({"method.name": "fpo_fitbo_s"}) == {"method.name": "fpo_fitbo_s"}  # not a FITBO config


def test_step_6_the_methods_task_settings_leave_the_env_config():
    out = STEP[6](
        {
            "env.name": "half_cheetah_sre",
            "env.epopt.epsilon": 0.8,
            "env.epopt.tail": "upper",
            "env.ucb_fit_max_points": 200,
            "env.ucb_refit_every": 4,
            "env.bo_psi_search": "grid",
        }
    )
    assert out == {
        "env.name": "half_cheetah_sre",
        "tuning.epopt_epsilon": 0.8,
        "tuning.epopt_tail": "upper",
        "tuning.ucb_fit_max_points": 200,
        "tuning.ucb_refit_every": 4,
        "tuning.bo_psi_search": "grid",
    }
    # a task whose config set none of them ran with the methods' defaults
    assert STEP[6]({"env.name": "cliff_walker", "env.ucb_fit_max_points": None}) == {
        "env.name": "cliff_walker",
        "tuning.epopt_epsilon": 0.2,
        "tuning.epopt_tail": "lower",
        "tuning.ucb_fit_max_points": None,
        "tuning.ucb_refit_every": 1,
        "tuning.bo_psi_search": "multistart",
    }


def test_a_config_applies_only_the_steps_after_its_version():
    at_4 = {
        "config_version": 4,
        "method": {
            "name": "fpo_fitbo_s",
            "schedule": {"_target_": BO, "surrogate": {"_target_": FITBO, "likelihood": "linearised"}},
        },
    }
    out = upgrade_config(at_4)
    assert out["config_version"] == CONFIG_VERSION and out["method"]["name"] == "fpo_fitbo_s_linearised"
    assert "optimizer" not in out  # step 4 (added options) did not run again
    assert out["tuning"]["bo_psi_search"] == "multistart"  # step 6 did
    assert "optimizer" in upgrade_config({k: v for k, v in at_4.items() if k != "config_version"})
    assert upgrade_method_name("fpo_fitbo_s", at_4) == "fpo_fitbo_s_linearised"
    for bad in (CONFIG_VERSION + 1, -1, "6", True):
        with pytest.raises(ValueError, match="config_version must be an int"):
            upgrade_config({"config_version": bad})
