"""provenance(): the commit, and a tree counted dirty by its sources only (benchmark and experiment outputs aside)."""

import shutil
import subprocess

import pytest

from torchrl_fpo.checkpoint import provenance

pytestmark = pytest.mark.skipif(shutil.which("git") is None, reason="needs git")


def _git(repo, *args):
    subprocess.run(["git", "-C", str(repo), *args], check=True, capture_output=True)


def test_outputs_do_not_make_the_tree_dirty_sources_do(tmp_path):
    repo = tmp_path / "repo"
    for rel in ("pkg/code.py", "benchmarks/results/bench.md", "experiments/task/README.md"):
        (repo / rel).parent.mkdir(parents=True, exist_ok=True)
        (repo / rel).write_text("v1\n")
    _git(repo, "init", "-q")
    _git(repo, "-c", "user.email=a@b", "-c", "user.name=n", "add", ".")
    _git(repo, "-c", "user.email=a@b", "-c", "user.name=n", "commit", "-qm", "init")
    p = provenance(repo)
    assert len(p["git_commit"]) == 40 and p["git_dirty"] is False
    (repo / "benchmarks/results/bench.md").write_text("v2\n")  # a benchmark rewrote its output
    (repo / "experiments/task/README.md").write_text("v2\n")
    (repo / "pkg/new_untracked.py").write_text("x\n")
    assert provenance(repo)["git_dirty"] is False
    (repo / "pkg/code.py").write_text("v2\n")
    assert provenance(repo)["git_dirty"] is True
    outside = tmp_path / "plain"
    outside.mkdir()
    assert provenance(outside)["git_commit"] is None and provenance(outside)["git_dirty"] is None
