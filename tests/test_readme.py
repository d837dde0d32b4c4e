"""The README's code blocks that claim to run as written do run."""

import re
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def _block_after(heading: str) -> str:
    text = README.read_text()
    section = text[text.index(heading) :]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


def test_bring_your_own_simulator_runs_as_written():
    scope: dict = {}
    exec(compile(_block_after("## Bring your own simulator"), "README.md", "exec"), scope)  # noqa: S102
    env, td = scope["env"], scope["td"]
    masses = [e.transform.simulator().m for e in env.base_env._envs]
    assert masses == [0.5 + float(t) for t in td["theta"].flatten()]
    env.close()


def test_quickstart_runs_as_written(capsys):
    scope: dict = {}
    exec(compile(_block_after("## Quickstart"), "README.md", "exec"), scope)  # noqa: S102
    lines = capsys.readouterr().out.strip().splitlines()
    assert [line.split()[0] for line in lines] == ["1", "2", "3", "4", "5"]
    assert all("J = " in line and "psi = (" in line for line in lines)
    assert len({line.split("psi = ")[1] for line in lines}) > 1  # the BO moved ψ


def test_add_your_own_method_runs_as_written():
    import torch

    from torchrl_fpo.schedules import ScheduleContext
    from torchrl_fpo.variables import BetaVariable

    scope: dict = {}
    exec(compile(_block_after("## Add your own method"), "README.md", "exec"), scope)  # noqa: S102
    schedule = scope["LowCliffEveryOther"](BetaVariable((2.0, 1.0)))
    assert schedule.propose(ScheduleContext(0, 10)).tolist() == [2.0, 1.0]
    assert torch.equal(schedule.propose(ScheduleContext(1, 10)), torch.tensor([0.5, 3.0], dtype=torch.float64))


def test_add_your_own_policy_optimiser_runs_as_written():

    from torchrl_fpo.envs import CliffWalkerEnv, make_env
    from torchrl_fpo.evaluation import ExpectedReturn
    from torchrl_fpo.models import make_actor, make_critic
    from torchrl_fpo.schedules import RandomSchedule
    from torchrl_fpo.trainer import FPOTrainer

    scope: dict = {}
    exec(compile(_block_after("## Add your own policy optimiser"), "README.md", "exec"), scope)  # noqa: S102
    env, var = make_env("cliff_walker", 2, seed=0, horizon=20)
    actor, critic = make_actor(env), make_critic(env)
    ev = ExpectedReturn(lambda b: CliffWalkerEnv(b, horizon=20, seed=1), var, max_steps=20, max_nodes=15)
    trainer = FPOTrainer(
        env=env,
        actor=actor,
        loss=scope["VanillaPG"](actor, critic, gamma=0.99),
        schedule=RandomSchedule(var),
        evaluator=ev,
        iterations=2,
        batch_size=80,
        horizon=20,
        progress=False,
    )
    rows = trainer.train()
    trainer.shutdown()
    assert all("surrogate" in r and "step_fraction" not in r for r in rows)
