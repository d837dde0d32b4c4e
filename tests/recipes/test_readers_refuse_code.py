"""Files read back from a run folder are data: crafted checkpoints, policies, GP data and configs naming modules
never run code through any reader (resume, load_policy, the report, the diagnostics), and loading is all or
nothing (a checkpoint that fails half-way leaves a true fresh start)."""

import json
import shutil
import zipfile
from pathlib import Path

import diagnose
import pytest
import report
import yaml

from torchrl_fpo.runs import CheckpointConfigError, UnsafeFileError, compose_train_config, lifecycle, load_policy

ROOT = Path(__file__).resolve().parents[2]

TINY = [
    "env=cliff_walker",
    "iterations=2",
    "batch_size=400",
    "num_envs=2",
    "env.horizon=100",
    "progress=false",
    "eval.max_nodes=15",
    "final_eval.rollouts_per_node=2",
    "final_eval.max_nodes=15",
    "checkpoint_every=1",
]


def _compose(overrides):
    return compose_train_config(ROOT / "recipes" / "config", overrides)


def _train(folder: Path, *extra) -> Path:
    lifecycle.run(_compose([*TINY, "method=naive", f"output_dir={folder}", *extra]), folder)
    return folder


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    """A tiny finished naive run with its two checkpoints (iterations 1 and 2); copy it before changing it."""
    return _train(tmp_path_factory.mktemp("runs") / "naive")


@pytest.fixture
def run_copy(finished_run, tmp_path):
    dest = tmp_path / "run"
    shutil.copytree(finished_run, dest)
    return dest


def test_resuming_from_a_crafted_checkpoint_is_refused(run_copy, crafted):
    crafted.pickle_in_checkpoint(run_copy / "checkpoints" / "checkpoint-000000000002.torchrl", "loss")
    with pytest.raises(UnsafeFileError, match=r"checkpoint-000000000002\.torchrl, component 'loss'"):
        lifecycle.run(_compose([*TINY, "method=naive", f"output_dir={run_copy}"]), run_copy)
    assert not crafted.marker.exists()


def test_load_policy_imports_nothing_named_in_the_folder(run_copy, crafted, monkeypatch):
    """config.yaml naming a module (beside the run, importable): load_policy loads the policy without importing
    it; a task that is not registered is refused, naming the modules the run imported."""
    crafted.module(run_copy, "evil_tasks")
    monkeypatch.syspath_prepend(str(run_copy))
    config = yaml.safe_load((run_copy / "config.yaml").read_text())
    (run_copy / "config.yaml").write_text(yaml.safe_dump({**config, "imports": ["evil_tasks"]}))
    assert load_policy(run_copy) is not None
    assert not crafted.marker.exists()
    config["env"]["name"] = "evil_task"
    (run_copy / "config.yaml").write_text(yaml.safe_dump({**config, "imports": ["evil_tasks"]}))
    with pytest.raises(ValueError, match=r"task 'evil_task', which is not registered.*imports=\['evil_tasks'\]"):
        load_policy(run_copy)
    assert not crafted.marker.exists()


def test_a_crafted_policy_file_is_refused(run_copy, crafted):
    crafted.pickle_pt(run_copy / "final_policy.pt")
    with pytest.raises(UnsafeFileError, match=r"final_policy\.pt: not a policy's weights"):
        load_policy(run_copy)
    assert not crafted.marker.exists()


def test_the_report_and_diagnostics_import_nothing_named_in_the_runs(run_copy, crafted, monkeypatch, tmp_path):
    """A summary.json whose config names a module: the report and the diagnostics (with --ml-refit, which reads a
    crafted checkpoint) never import it; --imports on their command line is the only way in."""
    experiment = tmp_path / "experiment"
    (experiment / "runs" / "naive").mkdir(parents=True)
    shutil.move(str(run_copy), experiment / "runs" / "naive" / "seed0")
    run = experiment / "runs" / "naive" / "seed0"
    crafted.module(tmp_path, "evil_tasks")
    monkeypatch.syspath_prepend(str(tmp_path))
    summary = json.loads((run / "summary.json").read_text())
    summary["config"]["imports"] = ["evil_tasks"]
    (run / "summary.json").write_text(json.dumps(summary))
    report.main([str(experiment / "runs"), "--out", str(tmp_path / "page")])
    assert (tmp_path / "page" / "table.md").exists() and not crafted.marker.exists()
    crafted.pickle_in_checkpoint(run / "checkpoints" / "checkpoint-000000000002.torchrl", "schedule")
    with pytest.raises(UnsafeFileError, match="component 'schedule'"):
        diagnose.main([str(experiment), "--after", "0", "--ml-refit", "3", "--out", str(tmp_path / "diag")])
    assert not crafted.marker.exists()
    report.main([str(experiment / "runs"), "--out", str(tmp_path / "page"), "--imports", "evil_tasks"])
    assert crafted.marker.exists()  # named on the command line: imported, as asked


def test_a_checkpoint_copied_in_from_another_config_is_refused(run_copy, tmp_path):
    """A checkpoint of a run with optimizer.max_kl=0.05 copied into a folder trained at the default: refused by key."""
    other = _train(tmp_path / "other", "optimizer.max_kl=0.05")
    name = "checkpoint-000000000002.torchrl"
    shutil.copy(other / "checkpoints" / name, run_copy / "checkpoints" / name)
    (run_copy / "summary.json").unlink()  # not finished: the resume reads the checkpoint
    with pytest.raises(CheckpointConfigError, match=r"optimizer\.max_kl: 0\.05 \(checkpoint\) vs 0\.01 \(this run\)"):
        lifecycle.run(_compose([*TINY, "method=naive", f"output_dir={run_copy}"]), run_copy)


def _break_python_rng_state(checkpoint: Path) -> None:
    """Makes the last component applied (the global RNGs) fail on load: the Python RNG state's version 99."""
    with zipfile.ZipFile(checkpoint) as z:
        entries = {n: z.read(n) for n in z.namelist()}
    manifest = json.loads(entries["manifest.json"])
    key = manifest["components"]["rng"]["path"] + "/state.json"
    schema = json.loads(entries[key])
    for k, v in schema["items"]:
        if k["value"] == "python":
            v["items"][0]["value"] = 99
    entries[key] = json.dumps(schema).encode()
    with zipfile.ZipFile(checkpoint, "w") as z:
        for name, data in entries.items():
            z.writestr(name, data)


def test_a_checkpoint_failing_half_way_falls_back_or_starts_truly_fresh(run_copy, finished_run, tmp_path):
    """Every component but the last loads from the newest checkpoint, then the last fails: the run goes on from
    the previous checkpoint; with that one broken too, it starts fresh and ends exactly as a clean run."""
    clean = json.loads((finished_run / "summary.json").read_text())
    for n in (2, 1):
        _break_python_rng_state(run_copy / "checkpoints" / f"checkpoint-00000000000{n}.torchrl")
    (run_copy / "summary.json").unlink()
    with pytest.warns(RuntimeWarning, match="could not be loaded"):
        fresh = lifecycle.run(_compose([*TINY, "method=naive", f"output_dir={run_copy}"]), run_copy)
    assert fresh["final_J"] == clean["final_J"] and fresh["final_J_mean_action"] == clean["final_J_mean_action"]
    assert (run_copy / "metrics.csv").read_text().count("\n") == (finished_run / "metrics.csv").read_text().count("\n")
