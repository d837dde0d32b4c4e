"""Kill-and-resume: a run SIGKILLed at any point and rerun into its folder ends exactly as an uninterrupted one.

Every run here is ``recipes/train.py`` in its own process at a tiny budget. A
killed process is a real SIGKILL of a real process: at a checkpoint boundary, at a
seeded random moment, inside a checkpoint write (after the archive is complete
under its temporary name, before the rename) and during the final evaluation
(the last two through ``pausing_train.py``, which only adds a pause to sleep in).
"""

from __future__ import annotations

import csv
import json
import os
import random
import signal
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
TRAIN = ROOT / "recipes" / "train.py"
PAUSING = Path(__file__).with_name("pausing_train.py")
WALL_CLOCK = {"collect_s", "update_s", "eval_s", "schedule_s", "wall_s", "bo_fit_s", "bo_acq_s"}

CLIFF = [
    "env=cliff_walker",
    "iterations=4",
    "batch_size=1000",
    "num_envs=4",
    "eval.max_nodes=15",
    "final_eval.max_nodes=15",
    "final_eval.rollouts_per_node=2",
]
CHEETAH = [
    "env=half_cheetah_sre",
    "iterations=4",
    "batch_size=200",
    "num_envs=2",
    "env.horizon=50",
    "final_eval.rollouts_per_node=2",
]
CASES = {
    "cliff-naive": [*CLIFF, "method=naive"],
    "cliff-random": [*CLIFF, "method=random"],
    "cliff-fpo_ucb_s": [*CLIFF, "method=fpo_ucb_s"],
    "cliff-fpo_ucb_s-ppo": [*CLIFF, "method=fpo_ucb_s", "optimizer=ppo"],  # PPO: both optimisers' states
    "cliff-fpo_fitbo_s": [*CLIFF, "method=fpo_fitbo_s", "method.schedule.surrogate.burn_in=30"],
    "half_cheetah_sre-enum": [*CHEETAH, "method=enum"],
    "half_cheetah_sre-fpo_ucb_s": [*CHEETAH, "method=fpo_ucb_s"],
}
# In `make test-slow` only: their state is a subset of a default case's (Naive's of Random's, which adds the
# schedule's generator; the UCB schedule's of the HalfCheetah FPO-UCB(S) case's, on the cliff walker's env; Enum
# keeps nothing between iterations, it assigns the env rows again before every batch, and its env and TRPO state are
# the HalfCheetah FPO-UCB(S) case's).
SLOW_CASES = {"cliff-naive", "cliff-fpo_ucb_s", "half_cheetah_sre-enum"}


def command(out: Path, overrides, script: Path = TRAIN) -> list[str]:
    return [
        sys.executable,
        str(script),
        *overrides,
        f"output_dir={out}",
        "progress=false",
        "threads=1",
        "checkpoint_every=1",
    ]


def run_to_end(out: Path, overrides, check: bool = True) -> subprocess.CompletedProcess:
    res = subprocess.run(command(out, overrides), capture_output=True, text=True, cwd=ROOT, timeout=600)
    if check and res.returncode != 0:
        raise AssertionError(f"run failed ({res.returncode}):\n{res.stdout[-2000:]}\n{res.stderr[-4000:]}")
    return res


def start(out: Path, overrides, pause: str | None = None) -> tuple[subprocess.Popen, Path]:
    marker = out.with_name(out.name + ".paused")
    marker.unlink(missing_ok=True)
    env = {**os.environ, "FPO_TEST_MARKER": str(marker)}
    if pause:
        env["FPO_TEST_PAUSE"] = pause
    proc = subprocess.Popen(
        command(out, overrides, PAUSING),
        cwd=ROOT,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    return proc, marker


def kill_when(proc: subprocess.Popen, ready, timeout: float = 300.0) -> bool:
    """SIGKILLs ``proc`` once ``ready()`` holds; False if the process ended first."""
    end = time.monotonic() + timeout
    while not ready():
        if proc.poll() is not None:
            return False
        if time.monotonic() > end:
            proc.kill()
            raise AssertionError("the run reached neither the kill point nor its end")
        time.sleep(0.005)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    return True


def metrics(folder: Path) -> list[dict]:
    with open(folder / "metrics.csv", newline="") as f:
        return [{k: v for k, v in row.items() if k not in WALL_CLOCK} for row in csv.DictReader(f)]


def summary(folder: Path) -> dict:
    s = json.loads((folder / "summary.json").read_text())
    for key in ("wall_s", "train_wall_s", "provenance"):
        s.pop(key)
    s["config"].pop("output_dir")
    return s


def checkpoints(folder: Path) -> list[int]:
    """The steps of the checkpoints in place (a temporary file of an interrupted write is not one)."""
    d = folder / "checkpoints"
    return (
        sorted(int(p.name.split("-")[1].split(".")[0]) for p in d.iterdir() if p.name.startswith("checkpoint-"))
        if d.is_dir()
        else []
    )


def logged_steps(folder: Path, name: str = "kl") -> list[int]:
    lines = (folder / "logs" / "scalars" / f"{name}.csv").read_text().splitlines()
    return [int(line.split(",")[0]) for line in lines]


def assert_same_run(ref: Path, other: Path) -> None:
    a, b = metrics(ref), metrics(other)
    assert len(a) == len(b)
    for i, (x, y) in enumerate(zip(a, b)):
        assert x == y, f"iteration {i + 1}: " + str(
            {k: (x.get(k), y.get(k)) for k in set(x) | set(y) if x.get(k) != y.get(k)}
        )
    assert summary(ref) == summary(other)
    assert logged_steps(other) == logged_steps(ref) == list(range(1, len(a) + 1))


@pytest.mark.parametrize(
    "case", [pytest.param(c, marks=pytest.mark.slow) if c in SLOW_CASES else c for c in sorted(CASES)]
)
def test_killed_and_resumed_run_equals_the_uninterrupted_run(case, tmp_path):
    overrides = CASES[case]
    ref, test = tmp_path / "uninterrupted", tmp_path / "killed"
    rng = random.Random(sorted(CASES).index(case))
    with ThreadPoolExecutor(1) as pool:  # the reference runs beside the killed chain
        reference = pool.submit(run_to_end, ref, overrides)

        # 1. inside the write of a checkpoint (the archive complete, not yet renamed into place)
        k = rng.randint(1, 2)
        proc, marker = start(test, overrides, pause=f"checkpoint:{k}")
        assert kill_when(proc, marker.exists)
        assert checkpoints(test) == list(range(1, k)), "the interrupted write must not land"
        processes = 1
        # 2. at a seeded random moment (start-up, collection, update, J estimate, a write, ...), or at the
        #    start of the final evaluation if it gets there first
        proc, marker = start(test, overrides, pause="final")
        delay, t0 = rng.uniform(3.0, 9.0), time.monotonic()
        assert kill_when(proc, lambda: marker.exists() or time.monotonic() - t0 > delay)
        processes += 1
        # 3. at an iteration boundary: right after the next checkpoint landed
        done = checkpoints(test)
        if not done or done[-1] < 4:
            nxt = test / "checkpoints" / f"checkpoint-{(done[-1] if done else 0) + 1:012d}.torchrl"
            proc, _ = start(test, overrides, pause="final")
            assert kill_when(proc, nxt.exists)
            processes += 1
        # 4. during the final evaluation
        proc, marker = start(test, overrides, pause="final")
        assert kill_when(proc, marker.exists)
        assert (test / "final_policy.pt").exists() and not (test / "summary.json").exists()
        processes += 1
        # 5. to the end
        res = run_to_end(test, overrides)
        reference.result()
    assert_same_run(ref, test)
    # every resumed process is logged once it has loaded its checkpoint; only the random kill can come earlier
    assert json.loads((test / "summary.json").read_text())["provenance"]["resumes"] in (processes - 1, processes)
    assert not any(p.name.startswith(".") for p in (test / "checkpoints").iterdir()), "a partial write was left"
    assert "final J" in res.stdout


@pytest.fixture(scope="module")
def naive_reference(tmp_path_factory):
    """An uninterrupted 4-iteration Naive run on the cliff walker."""
    ref = tmp_path_factory.mktemp("naive") / "run"
    run_to_end(ref, CASES["cliff-naive"])
    return ref


def test_a_corrupt_checkpoint_is_skipped_with_a_warning(naive_reference, tmp_path):
    test = tmp_path / "run"
    overrides = CASES["cliff-naive"]
    proc, marker = start(test, overrides, pause="final")
    assert kill_when(proc, marker.exists)
    latest = test / "checkpoints" / f"checkpoint-{4:012d}.torchrl"
    latest.write_bytes(latest.read_bytes()[: latest.stat().st_size // 2])  # a truncated file
    res = run_to_end(test, overrides)
    assert f"checkpoint {latest} could not be loaded" in res.stderr
    assert_same_run(naive_reference, test)  # fell back to checkpoint 3 and redid iteration 4


def test_a_different_config_is_refused_naming_the_keys(naive_reference, tmp_path):
    before = (naive_reference / "metrics.csv").read_text()
    res = run_to_end(
        naive_reference, [*CASES["cliff-naive"], "eval.max_nodes=45", "optimizer.max_kl=0.02"], check=False
    )
    assert res.returncode != 0
    assert "eval.max_nodes: 15 -> 45" in res.stderr and "optimizer.max_kl: 0.01 -> 0.02" in res.stderr
    assert (naive_reference / "metrics.csv").read_text() == before


def test_a_finished_run_is_not_retrained(naive_reference):
    files = [naive_reference / name for name in ("metrics.csv", "summary.json", "final_policy.pt")]
    before = {p: p.read_bytes() for p in files}
    mtime = (naive_reference / "summary.json").stat().st_mtime_ns
    res = run_to_end(naive_reference, CASES["cliff-naive"])
    assert "already finished" in res.stdout
    assert {p: p.read_bytes() for p in files} == before
    assert (naive_reference / "summary.json").stat().st_mtime_ns == mtime  # no final evaluation again
    assert not (naive_reference / "resume_log.jsonl").exists()


def test_a_second_process_on_a_locked_folder_is_refused(tmp_path):
    from torchrl_fpo.runs import RunLock

    with RunLock(tmp_path / "run"):
        res = run_to_end(tmp_path / "run", CASES["cliff-naive"], check=False)
    assert res.returncode != 0
    assert f"run folder {tmp_path / 'run'} is in use by another process (PID {os.getpid()})" in res.stderr
    assert not (tmp_path / "run" / "metrics.csv").exists()


def test_extending_a_finished_run_equals_the_longer_run(naive_reference, tmp_path):
    test = tmp_path / "run"
    short = [o if not o.startswith("iterations=") else "iterations=3" for o in CASES["cliff-naive"]]
    run_to_end(test, short)
    assert len(metrics(test)) == 3
    run_to_end(test, CASES["cliff-naive"])  # iterations=4: continues from checkpoint 3
    assert metrics(test) == metrics(naive_reference)
    assert summary(test) == summary(naive_reference)


def test_resume_never_moves_the_old_run_aside(naive_reference, tmp_path):
    test = tmp_path / "run"
    short = [o if not o.startswith("iterations=") else "iterations=2" for o in CASES["cliff-naive"]]
    run_to_end(test, short)
    run_to_end(test, [*short, "eval.max_nodes=45", "resume=never"])
    aside = [p for p in tmp_path.iterdir() if p.name.startswith("run.old-")]
    assert len(aside) == 1 and (aside[0] / "summary.json").exists()
    assert json.loads((test / "summary.json").read_text())["config"]["eval"]["max_nodes"] == 45
    assert not (test / "resume_log.jsonl").exists()


def test_final_policy_loads_with_the_documented_one_liner(naive_reference):
    import torch

    from torchrl_fpo.runs import load_policy

    policy = load_policy(naive_reference)
    weights = torch.load(naive_reference / "final_policy.pt", weights_only=True)
    assert all(torch.equal(policy.state_dict()[k], v) for k, v in weights.items())
    out = policy(__import__("tensordict").TensorDict({"observation": torch.zeros(3, 1)}, [3]))
    assert out["action"].shape == (3, 1)


def test_a_run_written_before_an_option_existed_still_resumes(naive_reference, tmp_path):
    """A config.yaml without options added later (``imports``, the later TRPO keys) and in the layout from
    before the ``trpo`` group (TRPO's settings under ``env.trpo``, since split into ``optimizer`` and ``model``)
    reads as today's config."""
    import shutil

    import yaml

    test = tmp_path / "run"
    short = [o if not o.startswith("iterations=") else "iterations=3" for o in CASES["cliff-naive"]]
    run_to_end(test, short)
    config = yaml.safe_load((test / "config.yaml").read_text())
    del config["imports"], config["config_version"]  # configs carried no version then
    trpo = {**config.pop("optimizer"), **config.pop("model")}
    del trpo["_target_"]
    config["env"]["policy"]["init_log_std"] = trpo.pop("init_log_std")
    for added in ("bootstrap_truncated", "obs_norm", "obs_norm_clip", "critic_time"):
        del trpo[added]
    config["env"]["trpo"] = trpo
    (test / "config.yaml").write_text(yaml.safe_dump(config))
    res = run_to_end(test, CASES["cliff-naive"])  # extended to 4 iterations: not refused
    assert "final J" in res.stdout
    assert metrics(test) == metrics(naive_reference)
    shutil.rmtree(test)


def test_saved_policies_are_the_policies_after_each_update(naive_reference, tmp_path):
    """``policy_every=1`` keeps the policy after every update (a resumed run adds the rest); it changes no
    number, so the run equals the one without it, and the last one saved is the final policy."""
    import torch

    from torchrl_fpo.runs import load_policy, policy_file, policy_iterations

    def same(a: dict, b: dict) -> bool:
        return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)

    def weights(run: Path, file: str) -> dict:
        return torch.load(run / file, weights_only=True)

    test = tmp_path / "run"
    short = [o if not o.startswith("iterations=") else "iterations=2" for o in CASES["cliff-naive"]]
    run_to_end(test, [*short, "policy_every=1"])
    assert policy_iterations(test) == [1, 2]
    first = {p: (test / policy_file(p)).read_bytes() for p in (1, 2)}
    assert same(weights(test, policy_file(2)), weights(test, "final_policy.pt"))
    assert not same(weights(test, policy_file(1)), weights(test, policy_file(2)))
    run_to_end(test, [*CASES["cliff-naive"], "policy_every=1"])  # extended to 4: resumes from checkpoint 2
    assert policy_iterations(test) == [1, 2, 3, 4]
    assert {p: (test / policy_file(p)).read_bytes() for p in (1, 2)} == first
    assert metrics(test) == metrics(naive_reference) and summary(test)["final_J"] == summary(naive_reference)["final_J"]
    final = weights(test, "final_policy.pt")
    assert same(load_policy(test, policy_file(4)).state_dict(), final)
    assert not same(load_policy(test, policy_file(3)).state_dict(), final)
    res = run_to_end(tmp_path / "bad", [*short, "policy_every=-1"], check=False)
    assert res.returncode != 0 and "policy_every must be an int >= 0" in res.stderr
