"""Writes docs/performance.md from the benchmark outputs under benchmarks/results/ (nothing typed by hand).

python benchmarks/performance_page.py          # rewrite docs/performance.md
python benchmarks/performance_page.py --check  # exit 1 if it is out of date (the test suite runs this)
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
PAGE = ROOT / "docs" / "performance.md"

# (results file, heading, what it measures and the command that writes it)
SECTIONS = [
    (
        "trpo_mujoco.md",
        "TRPO on the standard MuJoCo tasks",
        "Our TRPO (the default and the rllab settings) against sb3-contrib's TRPO with rl-zoo's hyperparameters, "
        "HalfCheetah-v5 and Ant-v5: final return, steps/s and wall time of each system in one sweep "
        "(`python benchmarks/trpo_mujoco.py`).",
    ),
    (
        "trpo_ablation_half_cheetah.md",
        "TRPO ablation",
        "Each change of the default TRPO settings over rllab's, on HalfCheetah-v5 (`python "
        "benchmarks/trpo_ablation.py`).",
    ),
    (
        "trpo_ablation_ant.md",
        "TRPO ablation on Ant",
        "The initial log-std and the time feature on Ant-v5 (`python benchmarks/trpo_ablation.py --task ant`).",
    ),
    (
        "collection.md",
        "Collection",
        "MuJoCo collection with the (100, 100) policy in the loop against a hand-written gymnasium loop, TorchRL's "
        "collector over one GymEnv and the bare physics, the physics' share of our collection's time, the direct and "
        "the batch (`mujoco.batch.Batch`) steppers; end to end against sb3-contrib and tianshou "
        "(`python benchmarks/collection.py`).",
    ),
    (
        "j_estimate.md",
        "The J estimate",
        "One estimate of J through TorchRL's `env.step` at every step against the lean rollouts (`step_arrays` and "
        "the policy's network, each entry stacked once), HalfCheetah SRE and Ant SRE at their configs, paired rounds, "
        "the two estimates compared bit for bit (`python benchmarks/j_estimate.py`).",
    ),
    (
        "mujoco_versions.md",
        "MuJoCo releases",
        "The bare physics and our collection under two MuJoCo releases, paired rounds, and whether they step the same "
        "trajectory (`python benchmarks/mujoco_versions.py`).",
    ),
    (
        "torchrl_versions.md",
        "torchrl / tensordict releases",
        "A collection and whole HalfCheetah SRE iterations under two torchrl / tensordict releases, paired rounds, and "
        "whether they compute the same parameters (`python benchmarks/torchrl_versions.py`).",
    ),
    (
        "model_fields.md",
        "Per-row model fields",
        "The batched MuJoCo env with θ written into two model fields of each row at every reset, against the same env "
        "without them (`python benchmarks/model_fields.py`).",
    ),
    (
        "bo_share.md",
        "The BO step inside a HalfCheetah SRE run",
        "FPO-UCB(S) at the paper's batch with the GP pre-filled to 900 points of a recorded run: the GP refit and the "
        "proposal against the whole iteration: the task's settings (grid search over ψ, refit every 4th point), the "
        "multi-start search with a refit at every point, and BoTorch's UCB (`python benchmarks/bo_share.py`).",
    ),
    (
        "time_split_half_cheetah_sre_trpo.md",
        "Where an iteration's time goes",
        "Collection, TRPO update, J-rollouts and BO per iteration, and whole training times, read from the "
        "HalfCheetah SRE runs (`python benchmarks/time_split.py`).",
    ),
    (
        "time_split_half_cheetah_sre_cost.md",
        "What FPO costs over Naive at the paper's batch",
        "FPO-UCB(S) and Naive on HalfCheetah SRE at 1000 × 12,500 steps, Naive estimating J after every update too, "
        "the two runs side by side: the time split per iteration and the whole training times "
        "(`python benchmarks/time_split.py`).",
    ),
    (
        "bo_proposal_parts.md",
        "Where a proposal's time goes",
        "FPO-UCB's grid proposal at n points, HalfCheetah-shaped: GPyTorch's posterior caches, the grid, the "
        "refinement, each against a real paper-batch iteration (`python benchmarks/bo_proposal_parts.py`).",
    ),
    (
        "time_split_half_cheetah_sre_bo_step.md",
        "The BO step inside a real paper-batch run",
        "FPO-UCB(S) on HalfCheetah SRE at 1000 × 12,500 steps with the current BO (the grid search, a refit every "
        "4th point, the dense posterior): the time split per iteration and BO's share (`python "
        "benchmarks/time_split.py`).",
    ),
    (
        "time_split_cliff_walker_fitbo.md",
        "FITBO's BO step inside real cliff walker runs",
        "FPO-FITBO(S) and (A), linearised and warped likelihoods, on the cliff walker: the time split per iteration "
        "(FITBO conditions on its most recent 100 points, so its step stops growing) (`python "
        "benchmarks/time_split.py`).",
    ),
    (
        "bo_refit.md",
        "Refitting the GP every k-th iteration",
        "FPO-UCB's proposals with hyperparameters refitted only every k-th iteration against a refit every iteration, "
        "replayed on a recorded HalfCheetah SRE run (`python benchmarks/bo_refit.py`).",
    ),
    (
        "bo_scaling_half_cheetah.md",
        "BO time as the data grow: HalfCheetah-shaped inputs",
        "UCB's refit and proposal and FITBO's step at n points (`python benchmarks/bo_scaling.py --task half_cheetah`; "
        "these results time FITBO with its linearised likelihood only, commit 8bb76f5).",
    ),
    (
        "bo_scaling.md",
        "BO time as the data grow: cliff-walker-shaped inputs",
        "The same on the cliff walker's ψ and fingerprint, FITBO's step with each of its two likelihoods "
        "(`python benchmarks/bo_scaling.py --task cliff`).",
    ),
    (
        "scaling.md",
        "Scaling over cores",
        "A sweep on 1 and 2 joblib workers, one paper-scale collection over Ray actors, and the paper's grid "
        "estimated on 100 cores from measured per-run costs (`python benchmarks/scaling.py`).",
    ),
    (
        "checkpoint.md",
        "Checkpoint cost",
        "Size and write time of a checkpoint, and its share of a run (`python benchmarks/checkpoint.py`).",
    ),
    (
        "fitbo_likelihoods.md",
        "FITBO's likelihoods",
        "The warped likelihood's orthant probability estimator against "
        "brute force, and the cost of each likelihood (`python benchmarks/fitbo_likelihoods.py`).",
    ),
    (
        "fitbo_replay.md",
        "FITBO's orthant normaliser on recorded runs",
        "The estimator at the hyperparameters "
        "recorded cliff walker runs visit, and the proposals those runs' data give under the estimator they used and "
        "today's (`python benchmarks/fitbo_replay.py --steps 10`).",
    ),
    (
        "fitbo_test_functions.md",
        "FITBO on test functions",
        "FITBO with both likelihoods against BoTorch's UCB and "
        "LogEI on Forrester, Branin and Hartmann-6 (`python benchmarks/fitbo_test_functions.py`).",
    ),
]


def _demote(text: str) -> str:
    """The results file's own headings one level down (its title is replaced by the section's)."""
    lines = text.strip().splitlines()
    if lines and lines[0].startswith("# "):
        lines = lines[1:]
    return "\n".join("#" + line if line.startswith("#") else line for line in lines).strip()


def render() -> str:
    parts = [
        "# Performance",
        "",
        "*Generated by `python benchmarks/performance_page.py` from the files under `benchmarks/results/`; "
        "each section is one benchmark's output, with the command, commit and versions it names.*",
        "",
    ]
    for name, heading, about in SECTIONS:
        path = RESULTS / name
        if not path.exists():
            continue
        parts += [
            f"## {heading}",
            "",
            about,
            "",
            f"From [`benchmarks/results/{name}`](../benchmarks/results/{name}):",
            "",
            _demote(path.read_text()),
            "",
        ]
    return "\n".join(parts)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--check", action="store_true", help="fail if docs/performance.md is not what this writes")
    args = p.parse_args(argv)
    text = render()
    if args.check:
        if not PAGE.exists() or PAGE.read_text() != text:
            print(f"{PAGE} is out of date: run python benchmarks/performance_page.py", file=sys.stderr)
            return 1
        return 0
    PAGE.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
