"""recipes/summary.py: the experiments' summary page, its tables and the sentence read from the intervals."""

from pathlib import Path

import summary

ROOT = Path(__file__).resolve().parents[2]


def _folder(root: Path, fake_run, finals: dict[str, list[float]]) -> Path:
    for method, values in finals.items():
        for seed, value in enumerate(values):
            fake_run(root / "runs", method, seed, [0.0, value], config={"batch_size": 100})
    return root


def test_the_summary_reads_each_tasks_intervals(tmp_path, fake_run):
    clear = _folder(
        tmp_path / "clear",
        fake_run,
        {
            "fpo_ucb_s": [10.0, 11, 12, 13, 14, 15],
            "naive": [0.0, 1, 2, 3, 4, 5],
            "fpo_ucb_a": [20.0, 21, 22, 23, 24, 25],
        },
    )
    behind = _folder(
        tmp_path / "behind", fake_run, {"fpo_ucb_s": [0.0, 1, 2, 3, 4, 5], "random": [10.0, 11, 12, 13, 14, 15]}
    )
    mixed = _folder(tmp_path / "mixed", fake_run, {"fpo_ucb_s": [0.0, 5, 10], "random": [1.0, 6, 9]})
    page = summary.main(
        [
            "--out",
            str(tmp_path / "README.md"),
            "--task",
            f"Clear={clear}",
            "--task",
            f"Behind={behind}",
            "--task",
            f"Mixed={mixed}",
        ]
    )
    sections = page.split("## ")
    clear_s, behind_s, mixed_s = sections[1], sections[2], sections[3]
    assert (
        "**FPO beats every baseline** here" in clear_s and "but fewer than" not in clear_s
    )  # fpo_ucb_a: not a baseline
    assert "| naive | 6 | 2.5 [" in clear_s and "| 1.00 [1.00, 1.00] |" in clear_s
    assert (
        "**contradicted**" in behind_s and "| random | 6 | 12.5 [" in behind_s and "| 0.00 [0.00, 0.00] |" in behind_s
    )
    assert "**undecided**" in mixed_s and "fewer than 5 seeds for `fpo_ucb_s`, `random`" in mixed_s
    assert "budget 2 × 100" in clear_s and "(clear/README.md)" in clear_s
    assert (tmp_path / "README.md").read_text() == page


def test_the_readmes_summary_block_is_what_the_committed_runs_give(tmp_path, monkeypatch):
    """The README's results block, regenerated from the committed experiment folders by the summary page's own
    command, is the block the README holds."""
    import shlex
    import shutil

    readme = tmp_path / "README.md"
    shutil.copy(ROOT / "README.md", readme)
    command = (ROOT / "experiments" / "README.md").read_text().split("```\npython recipes/summary.py ")[1]
    args = shlex.split(command.split("\n")[0])
    (tmp_path / "experiments").mkdir()
    args[args.index("--out") + 1] = str(tmp_path / "experiments" / "README.md")  # beside the README, as committed
    if "--readme" in args:
        args[args.index("--readme") + 1] = str(readme)
    monkeypatch.chdir(ROOT)  # the command's folders are relative to the checkout
    summary.main(args)
    start, end = summary.README_START, summary.README_END
    block = lambda text: text[text.index(start) : text.index(end)]  # noqa: E731
    assert block(readme.read_text()) == block((ROOT / "README.md").read_text())
