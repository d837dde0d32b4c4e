"""The surrogate seam from outside the package: a LogEI surrogate (BoTorch's LogExpectedImprovement on the FPO GP)
registered here, named by ``_target_`` in the run's config, trained and resumed through the recipe, read back by the
diagnostics from the registry."""

import json
from pathlib import Path

import pytest
import torch
from botorch.acquisition.analytic import LogExpectedImprovement

from torchrl_fpo.bo.surrogates import (
    SURROGATES,
    FITBOSurrogate,
    Surrogate,
    UCBSurrogate,
    make_surrogate,
    register_surrogate,
    surrogate_class,
)
from torchrl_fpo.runs import compose_train_config, lifecycle, read_component_state

ROOT = Path(__file__).resolve().parents[2]
TINY = [
    "iterations=3",
    "batch_size=600",
    "num_envs=2",
    "env.horizon=100",
    "progress=false",
    "eval.max_nodes=15",
    "final_eval.rollouts_per_node=2",
    "final_eval.max_nodes=15",
    "method.schedule.raw_samples=32",
    "method.schedule.num_restarts=2",
]


@register_surrogate
class LogEISurrogate(UCBSurrogate):
    """The FPO GP fitted as FPO-UCB fits it, scored by BoTorch's LogEI against the best J observed so far."""

    name = "logei"

    def fit(self, X, Y, layout, psi_bounds, psi_names):
        self.best = float(Y.max())
        return super().fit(X, Y, layout, psi_bounds, psi_names)

    def load_state_dict(self, state, X, Y, layout, psi_bounds):
        self.best = float(Y.max())
        super().load_state_dict(state, X, Y, layout, psi_bounds)

    def make_acquisition(self, model):
        return LogExpectedImprovement(model, best_f=self.best)


def test_the_registry_holds_both_surrogates_and_refuses_clashes():
    assert surrogate_class("ucb") is UCBSurrogate and surrogate_class("fitbo") is FITBOSurrogate
    assert surrogate_class("torchrl_fpo.bo.surrogates.FITBOSurrogate") is FITBOSurrogate
    assert surrogate_class(f"{__name__}.LogEISurrogate") is LogEISurrogate is SURROGATES["logei"]
    assert isinstance(make_surrogate("logei"), LogEISurrogate)
    with pytest.raises(ValueError, match="no surrogate 'mine.Nope' is registered .*'logei'"):
        surrogate_class("mine.Nope")

    class Other(UCBSurrogate):
        name = "logei"

    with pytest.raises(ValueError, match="'logei' is registered already"):
        register_surrogate(Other)
    with pytest.raises(ValueError, match="subclass of Surrogate"):
        register_surrogate(dict)

    class Unnamed(Surrogate):  # noqa: D401  (abstract: never built)
        name = "not a name"

    with pytest.raises(ValueError, match="must be an identifier"):
        register_surrogate(Unnamed)
    with pytest.raises(RuntimeError, match="no fitted model"):
        UCBSurrogate().acquisition()


def test_a_logei_surrogate_of_our_own_runs_through_the_recipe_and_resumes(tmp_path):
    overrides = [
        "env=cliff_walker",
        "method=fpo_ucb_s",
        *TINY,
        f"method.schedule.surrogate._target_={__name__}.LogEISurrogate",
    ]
    straight = tmp_path / "straight"
    lifecycle.run(compose_train_config(ROOT / "recipes" / "config", [*overrides, f"output_dir={straight}"]), straight)
    summary = json.loads((straight / "summary.json").read_text())
    assert summary["config"]["method"]["schedule"]["surrogate"]["_target_"] == f"{__name__}.LogEISurrogate"
    _, state = read_component_state(straight, "schedule")
    assert state["surrogate"]["name"] == "logei" and state["surrogate"]["state"] is not None
    rows = (straight / "metrics.csv").read_text().splitlines()
    header = rows[0].split(",")
    acq = [float(r.split(",")[header.index("bo_acq_value")]) for r in rows[1:]]
    assert len(acq) == 3 and acq[0] != acq[0] and all(a == a for a in acq[1:])  # ψ_0 is drawn, then acquired
    # the schedule rebuilt from the run's final checkpoint scores ψ by our LogEI on the GP of the run's data
    from torchrl_fpo.runs import RunCheckpointer
    from torchrl_fpo.runs.build import build

    built = build(compose_train_config(ROOT / "recipes" / "config", [*overrides, f"output_dir={straight}"]))
    try:
        RunCheckpointer(straight / "checkpoints", built.trainer.checkpoint_components()).load_latest()
        acquisition = built.trainer.schedule.surrogate.acquisition()
    finally:
        built.trainer.shutdown()
    assert isinstance(acquisition, LogExpectedImprovement)
    assert float(acquisition.best_f) == float(state["Y"].max())
    # stopped after 2 iterations and resumed: the same run
    resumed = tmp_path / "resumed"
    lifecycle.run(
        compose_train_config(ROOT / "recipes" / "config", [*overrides, f"output_dir={resumed}", "iterations=2"]),
        resumed,
    )
    lifecycle.run(compose_train_config(ROOT / "recipes" / "config", [*overrides, f"output_dir={resumed}"]), resumed)
    assert json.loads((resumed / "summary.json").read_text())["final_J"] == summary["final_J"]
    import diagnose

    assert diagnose._surrogate_of({**summary, "path": str(straight)}) is LogEISurrogate
    with pytest.raises(ValueError, match="names no surrogate"):
        diagnose._surrogate_of({"config": {"method": {"schedule": None}}, "path": "x"})


def test_a_schedule_state_written_before_the_tag_loads():
    from torchrl_fpo.schedules import BOSchedule
    from torchrl_fpo.variables import BetaVariable

    s = BOSchedule(BetaVariable((2.0, 1.0)), "ucb", seed=0)
    state = s.state_dict()
    old = {k: v for k, v in state.items() if k != "surrogate"} | {"gp": state["surrogate"]["state"], "fitbo": None}
    s.load_state_dict(old)
    assert torch.equal(s.state_dict()["Y"], state["Y"]) and s.state_dict()["surrogate"] == state["surrogate"]
    with pytest.raises(ValueError, match="its surrogate"):
        BOSchedule(BetaVariable((2.0, 1.0)), "fitbo", seed=0).load_state_dict(
            state
            | {
                "Y": torch.ones(1, dtype=torch.float64),
                "X": torch.ones(1, 5, dtype=torch.float64),
                "layout": [2, 1],
                "surrogate": {"name": "ucb", "state": {}},
            }
        )
