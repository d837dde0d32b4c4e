"""Row blocks on Ray actors (row_backend="ray"): the same data as one process, on a local Ray instance
(the equality tests are slow: `make test-slow`)."""

import pytest
import torch

ray = pytest.importorskip("ray")
pytest.importorskip("mujoco")

from torchrl.envs import TransformedEnv  # noqa: E402

from torchrl_fpo.collectors import EpisodeBatchCollector  # noqa: E402
from torchrl_fpo.envs.mujoco import AntSRE, HalfCheetahSRE, MujocoTaskEnv  # noqa: E402
from torchrl_fpo.models import make_actor  # noqa: E402
from torchrl_fpo.transforms import SampleEnvVariable  # noqa: E402


def test_ray_backend_needs_ray_started_and_a_known_backend():
    if ray.is_initialized():
        pytest.skip("Ray is running in this process")
    with pytest.raises(RuntimeError, match="ray.init"):
        MujocoTaskEnv(HalfCheetahSRE(), 2, num_processes=2, row_backend="ray")
    with pytest.raises(ValueError, match="row_backend must be"):
        MujocoTaskEnv(HalfCheetahSRE(), 2, row_backend="mpi")


@pytest.fixture(scope="module")
def local_ray():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)  # this machine only (127.0.0.1)
    yield
    ray.shutdown()


def _make(task, backend, processes):
    return TransformedEnv(
        MujocoTaskEnv(task, 5, horizon=30, seed=4, num_processes=processes, row_backend=backend),
        SampleEnvVariable(task.variable(), psi=[0.5], seed=2),
    )


@pytest.mark.slow  # starting Ray and its actors takes a minute or more on a small machine
@pytest.mark.parametrize("task", [HalfCheetahSRE(), AntSRE()])
def test_rows_on_ray_actors_step_exactly_like_one_process(local_ray, task):
    envs = [_make(task, "fork", 1), _make(task, "ray", 3)]  # 3 blocks: this process and two actors
    assert envs[1].base_env.row_backend == "ray" and len(envs[1].base_env._workers) == 2
    outs = []
    for env in envs:
        torch.manual_seed(0)
        outs.append(
            env.rollout(
                70,
                lambda td: td.set("action", 1.5 * torch.randn(5, env.action_spec.shape[-1])),
                break_when_any_done=False,
            )
        )
    assert outs[0]["next", "done"].sum() >= 10  # episodes ended (truncated at 30, some earlier) and were reset
    for key in (
        ("next", "observation"),
        ("next", "reward"),
        ("next", "terminated"),
        ("next", "truncated"),
        ("next", "x_velocity"),
        "theta",
    ):
        assert torch.equal(outs[0][key], outs[1][key]), key
    for env in envs:
        env.close()


@pytest.mark.slow
def test_a_whole_episode_batch_over_ray_equals_the_local_batch(local_ray):
    """The trainer's collector (whole episodes, per-row quota, θ from the one sampler) over Ray actors: the
    batch equals the one-process batch for the same seeds, twice in a row (the quota's frozen rows too)."""
    batches = []
    for backend, processes in (("fork", 1), ("ray", 2)):
        torch.manual_seed(0)
        env = _make(HalfCheetahSRE(), backend, processes)
        actor = make_actor(env, hidden=(8,))
        col = EpisodeBatchCollector(env, actor, batch_size=300, horizon=30)
        batches.append([col.collect(), col.collect()])
        col.shutdown()
        env.close()
    for local, remote in zip(*batches):
        assert local.shape == remote.shape
        for key in ("observation", "action", "theta", ("next", "reward"), ("next", "done")):
            assert torch.equal(local[key], remote[key]), key
