"""provenance(): the commit, and a tree counted dirty by its sources only (benchmark and experiment outputs aside);
the CPU named as far as bit-for-bit results go; the experiment page's provenance lines."""

import platform
import shutil
import subprocess
from pathlib import Path

import pytest
import torch

from torchrl_fpo.runs import cpu_kind, provenance

needs_git = pytest.mark.skipif(shutil.which("git") is None, reason="needs git")


def _git(repo, *args):
    subprocess.run(["git", "-C", str(repo), *args], check=True, capture_output=True)


@needs_git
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


def test_the_cpu_is_named_by_vendor_and_torchs_kernels():
    kind = cpu_kind()
    vendor, capability = kind.rsplit("/", 1)
    assert capability == torch.backends.cpu.get_cpu_capability()
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.exists():  # the vendor as lscpu-style tools read it, by a regex of our own here
        import re

        match = re.search(r"^vendor_id\s*:\s*(\S+)", cpuinfo.read_text(), re.M)
        assert vendor == (match.group(1) if match else "unknown")
        model = re.search(r"^model name\s*:\s*(.+?)\s*$", cpuinfo.read_text(), re.M)
    else:
        assert vendor == "unknown"
        model = None
    p = provenance(Path(__file__).parent)
    assert p["cpu_kind"] == kind and p["cpu"] == (platform.processor() or platform.machine())
    assert p["cpu_model"] == (model.group(1) if model else None)


def test_the_page_counts_the_runs_per_cpu_and_those_without_one():
    from torchrl_fpo.reporting import provenance_lines

    def run(commit, kind=None, model=None):
        prov = {"git_commit": commit, "git_dirty": False, "versions": {"torch": "2"}, "python": "3.12", "cpu": "x86_64"}
        if kind:
            prov.update(cpu_kind=kind, cpu_model=model)
        return {"provenance": prov}

    runs = [
        run("a" * 40, "AuthenticAMD/AVX2", "AMD EPYC"),
        run("a" * 40, "AuthenticAMD/AVX2", "AMD EPYC"),
        run("b" * 40, "GenuineIntel/AVX512"),
        run("b" * 40),
    ]
    lines = provenance_lines(runs)
    cpus = [line for line in lines if line.startswith("CPUs the runs ran on")]
    assert len(cpus) == 1 and cpus[0].startswith(
        "CPUs the runs ran on (runs): AMD EPYC, AuthenticAMD/AVX2 (2), model not named, GenuineIntel/AVX512 (1), "
        "not recorded (1)."
    )
    assert not any(line.startswith("CPUs") for line in provenance_lines([]))
