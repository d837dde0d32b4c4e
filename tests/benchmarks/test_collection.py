"""benchmarks/collection.py: the physics clock inside the direct steppers (the measurement itself runs only in
the benchmark)."""

import pytest


@pytest.fixture(scope="module")
def bench(load_benchmark):
    return load_benchmark("collection")


def test_physics_share_times_the_physics_and_restores_the_module(bench):
    import torch

    from torchrl_fpo.envs import make_env
    from torchrl_fpo.envs.mujoco import steppers
    from torchrl_fpo.models import make_actor

    before = steppers.mujoco
    torch.manual_seed(0)
    probe, _ = make_env("half_cheetah_sre", 1, seed=0)
    sd = make_actor(probe, hidden=(100, 100), activation="relu").state_dict()
    r = bench.physics_share("half_cheetah_sre", 2, 1000, sd)
    assert steppers.mujoco is before
    assert 0.0 < r["share"] < 1.0  # 0 if the clock were not in the steppers' calls


def test_results_record_the_command_and_provenance(bench, tmp_path):
    import json

    out = tmp_path / "collection"
    bench.main(
        [
            "--envs",
            "HalfCheetah-v5",
            "--steps",
            "100",
            "--rows",
            "2",
            "--repeats",
            "1",
            "--train-iterations",
            "0",
            "--out",
            str(out),
        ]
    )
    saved = json.loads(out.with_suffix(".json").read_text())
    prov = saved["provenance"]
    assert set(prov["versions"]) >= {"torch", "torchrl", "mujoco", "sb3-contrib", "tianshou"}
    assert len(saved["load_average_at_start"]) == 3
    md = out.with_suffix(".md").read_text()
    assert f"Commit {prov['git_commit']}" in md and saved["command"] in md
    assert saved["results"][0]["env"] == "HalfCheetah-v5" and saved["results"][0]["ours-1"] > 0
    r = saved["results"][0]
    assert r["ours-1b"] > 0 and r["physics-batch"] > 0 and r["auto_stepper"] in ("direct", "batch")
    assert "mujoco.batch.Batch of 2 rows" in md
    # the page re-rendered from the saved run equals the one written at measurement time
    again = tmp_path / "again"
    bench.main(["--from-json", str(out.with_suffix(".json")), "--out", str(again)])
    assert again.with_suffix(".md").read_text() == md
    with pytest.raises(SystemExit):
        (tmp_path / "other.json").write_text('{"results": []}')
        bench.main(["--from-json", str(tmp_path / "other.json"), "--out", str(again)])
    assert saved["results"][0]["no-physics"] > 0 and "without the physics" in md


def test_without_physics_skips_the_physics_and_restores_the_module(bench, monkeypatch):
    import torch

    from torchrl_fpo.envs import make_env
    from torchrl_fpo.envs.mujoco import steppers
    from torchrl_fpo.models import make_actor

    before = steppers.mujoco
    calls = []
    monkeypatch.setattr(bench, "ours", lambda *a, **k: calls.append(steppers.mujoco) or 1.0)
    torch.manual_seed(0)
    probe, _ = make_env("half_cheetah_sre", 1, seed=0)
    sd = make_actor(probe, hidden=(100, 100), activation="relu").state_dict()
    assert bench.without_physics("half_cheetah_sre", 2, 100, sd) == 1.0
    assert isinstance(calls[0], bench._NoPhysics) and steppers.mujoco is before
    # the stub steps nothing: the data stay as they are
    import gymnasium as gym

    env = gym.make("HalfCheetah-v5").unwrapped
    env.reset(seed=0)
    qpos = env.data.qpos.copy()
    env.data.ctrl[:] = 1.0
    calls[0].mj_step(env.model, env.data, nstep=5)
    assert (env.data.qpos == qpos).all()


def test_paired_ratio_is_taken_within_rounds(bench):
    runs = {"a": [2.0, 10.0, 3.0], "b": [1.0, 10.0, 1.0]}
    assert bench._paired(runs, "a", "b") == 2.0  # per round 2, 1, 3: median 2 (a ratio of medians gives 0.3)
