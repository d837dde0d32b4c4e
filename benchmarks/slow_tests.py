"""Runs the slow tests of the distributed paths (row blocks on Ray actors, the Ray multirun) on a local Ray
instance and writes their pytest output with the command and commit to ``benchmarks/results/slow_tests.md``.

    python benchmarks/slow_tests.py
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from torchrl_fpo.runs import provenance

ROOT = Path(__file__).resolve().parents[1]

TESTS = [
    "tests/envs/test_mujoco_ray.py",
    "tests/recipes/test_train_recipe.py::test_ray_multirun_on_a_local_ray_instance",
]


def main(argv=None):
    prov = provenance(ROOT)
    cmd = [sys.executable, "-m", "pytest", "-q", "-m", "slow", "-rA", *TESTS]
    out = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, check=False)
    tail = "\n".join((out.stdout + out.stderr).strip().splitlines()[-25:])
    md = [
        "# The slow tests of the distributed paths",
        "",
        "Command: `python benchmarks/slow_tests.py` (runs `pytest -q -m slow -rA " + " ".join(TESTS) + "`)  ",
        f"Commit {prov.get('git_commit', '?')}{' (dirty tree)' if prov.get('git_dirty') else ''}; "
        f"{prov.get('cpu_count')} CPUs; exit status {out.returncode}.",
        "",
        "```",
        tail,
        "```",
        "",
    ]
    path = ROOT / "benchmarks" / "results" / "slow_tests.md"
    path.write_text("\n".join(md))
    print("\n".join(md))
    return out.returncode


if __name__ == "__main__":
    sys.exit(main())
