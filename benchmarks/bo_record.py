"""Records a run's BO data for the proposal-equivalence tests: the FPO schedule's observations and the GP's
fitted hyperparameters, restored from the run folder's latest checkpoint.

    python benchmarks/bo_record.py experiments/half_cheetah_sre_trpo/runs/fpo_ucb_s/seed0 \\
        --out tests/data/bo_half_cheetah_sre.pt

Writes a tensor file (``torch.load(..., weights_only=True)``): ``X`` (n x D, the GP inputs
``[ψ, n/N, fingerprint]``), ``Y`` (n x 1, J), ``psi_bounds``, ``layout`` ``[psi_dim, fingerprint_dim]``,
``gp`` (the hyperparameters, a state dict) and ``source`` (the task, method, seed and checkpoint). The run folder
is only read: its checkpoints are copied to a temporary folder first.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
from pathlib import Path

import torch
import yaml
from omegaconf import OmegaConf

from torchrl_fpo.runs import RunCheckpointer, flatten_config, upgrade_config

ROOT = Path(__file__).resolve().parents[1]


def record(run_dir: Path) -> dict:
    from torchrl_fpo.runs.build import build

    path = run_dir / "config.yaml"
    saved = upgrade_config(yaml.safe_load(path.read_text()))
    # a file read back is data: building the run from it must import nothing it names beyond the library
    foreign = sorted(
        {
            str(v)
            for k, v in flatten_config(saved).items()
            if k.split(".")[-1] == "_target_" and not str(v).startswith("torchrl_fpo.")
        }
    )
    if saved.get("imports") or foreign:
        raise ValueError(
            f"{path} names modules outside torchrl_fpo (imports={saved.get('imports')}, targets "
            f"{foreign}): bo_record rebuilds only runs of the library's own parts"
        )
    cfg = OmegaConf.create(saved)
    cfg.progress = False
    with tempfile.TemporaryDirectory(prefix="fpo-bo-record-") as tmp:
        shutil.copytree(run_dir / "checkpoints", Path(tmp) / "checkpoints")
        built = build(cfg)
        try:
            step = RunCheckpointer(Path(tmp) / "checkpoints", built.trainer.checkpoint_components()).load_latest()
        finally:
            built.trainer.shutdown()
    if step is None:
        raise ValueError(f"{run_dir} has no checkpoint to record")
    schedule = built.trainer.schedule
    state = schedule.state_dict()
    if state["surrogate"]["name"] != "ucb" or state["surrogate"]["state"] is None:
        raise ValueError(f"{run_dir}'s schedule has no fitted UCB GP (method {saved['method']['name']!r})")
    return {
        "X": state["X"],
        "Y": state["Y"].reshape(-1, 1),
        "psi_bounds": schedule.variable.psi_bounds.to(torch.float64),
        "layout": torch.tensor(state["layout"]),
        "gp": state["surrogate"]["state"],
        "source": f"{saved['env']['name']} / {saved['method']['name']} / seed {saved['seed']}: checkpoint {step} of "
        f"{saved['iterations']} iterations, batch {saved['batch_size']}",
    }


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run_dir", type=Path)
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args(argv)
    if not (args.run_dir / "checkpoints").is_dir():
        p.error(f"run_dir must be a run folder with checkpoints/, got {args.run_dir}")
    data = record(args.run_dir)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    torch.save(data, args.out)
    print(f"{data['source']}: n = {data['X'].shape[0]}, D = {data['X'].shape[1]} -> {args.out}")


if __name__ == "__main__":
    main()
