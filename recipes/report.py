"""The report of a folder of runs: the quartile table, per-θ diagnostics, plots and a README, for one task.

    python recipes/report.py multirun/2026-12-16_10-00-00 --env cliff_walker
    python recipes/report.py experiments/cliff_walker --title "Cliff walker"

Reads every run folder under ``root`` (any folder with ``summary.json``: the layout
``recipes/sweep.py`` writes, a Hydra multirun's ``runs/<method>/seed<k>/...``, or any other), keeps
those of ``--env`` (needed when the folder holds several tasks), and writes into ``--out``
(default: ``root``) ``table.md``, ``results.json``, ``learning_curves.png``, ``psi_mean.png``
(and ``velocities.png`` for the MuJoCo SRE tasks; ``learning_curves_fixed.png``, the Fixed(x) runs with the FPO
runs, where Fixed(x) runs sit beside other methods) and ``README.md``, which includes an
``about.md`` of ``--out`` and the commands of its ``command.txt``; a ``compare.txt`` there (other
folders, relative to ``--out``, one per line) adds a seed-for-seed table against each, and an
``include.txt`` (lines ``<folder> <method> ...``, the folder relative to ``--out``) adds those methods' runs
of that folder to the table and plots as rows of their own, the page naming where they come from; a ``pool.txt`` (lines
``<label> <method> <method> ...``) adds a row per line over those methods' runs together. Unfinished runs (a
``metrics.csv`` but no ``summary.json``) are listed as such.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from torchrl_fpo.envs.registry import import_task_modules
from torchrl_fpo.reporting import load_runs, write_report


def main(argv=None) -> str:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("root", help="a folder of runs (searched recursively for summary.json)")
    p.add_argument("--env", default=None, help="the task to report (default: the only one under root)")
    p.add_argument("--out", default=None, help="where the report goes (default: root)")
    p.add_argument("--title", default=None, help="the README's heading")
    p.add_argument(
        "--imports",
        nargs="+",
        default=None,
        metavar="MODULE",
        help="modules to import first: where your own tasks call register_env (never read from the runs)",
    )
    args = p.parse_args(argv)
    import_task_modules(args.imports)
    root = Path(args.root)
    if not root.is_dir():
        p.error(f"root must be a folder of runs, got {str(root)!r}")
    envs = sorted({r["env"] for r in load_runs(root)})
    if not envs:
        p.error(f"no finished run (summary.json) under {str(root)!r}")
    env = args.env
    if env is None:
        if len(envs) > 1:
            p.error(f"{str(root)!r} holds runs of several tasks {envs}: pass --env")
        env = envs[0]
    elif env not in envs:
        p.error(f"--env must be one of the tasks under {str(root)!r}: {envs}, got {env!r}")
    md = write_report(Path(args.out) if args.out else root, env, title=args.title, runs_root=root)
    print(md)
    return md


if __name__ == "__main__":
    main()
