"""The demo behind `make demo`: FPO-UCB(S) against Naive on the cliff walker, small budget.

Two runs in parallel (one per core), 40 TRPO iterations of 5,000 steps each;
prints the table of final J and saves the learning curves to
`demo_output/<time>/learning_curves.png`. Takes about two minutes on 2 cores.
For the paper's budget see the README ("Results").
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main():
    out = ROOT / "demo_output" / time.strftime("%Y%m%d-%H%M%S")
    subprocess.run(
        [
            sys.executable,
            str(ROOT / "recipes" / "sweep.py"),
            "--env",
            "cliff_walker",
            "--methods",
            "fpo_ucb_s",
            "naive",
            "--seeds",
            "0",
            "--iterations",
            "40",
            "--batch-size",
            "5000",
            "--jobs",
            "2",
            "--out",
            str(out),
            "--extra",
            "num_envs=10",
        ],
        check=True,
    )
    print(f"learning curves: {out / 'learning_curves.png'}")


if __name__ == "__main__":
    main()
