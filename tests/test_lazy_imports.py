"""The cliff walker, the BO side and the loop work without MuJoCo installed (the ``mujoco`` extra)."""

import subprocess
import sys

CODE = """
import sys
sys.modules["mujoco"] = None  # as if MuJoCo were not installed: importing it raises ImportError
sys.modules["gymnasium.envs.mujoco"] = None
import torch
from torchrl_fpo.envs import CliffWalkerEnv, make_env
from torchrl_fpo.envs.registry import ENV_REGISTRY
from torchrl_fpo.evaluation import ExpectedReturn
from torchrl_fpo.models import make_actor, make_critic
from torchrl_fpo.objectives import TRPOLoss
from torchrl_fpo.schedules import BOSchedule
from torchrl_fpo.trainer import FPOTrainer
import torchrl_fpo.baselines, torchrl_fpo.reporting, torchrl_fpo.runs

env, var = make_env("cliff_walker", 2, seed=0, horizon=30)
actor, critic = make_actor(env), make_critic(env)
ev = ExpectedReturn(lambda b: CliffWalkerEnv(b, horizon=30), var, max_steps=30, max_nodes=15)
tr = FPOTrainer(env=env, actor=actor, loss=TRPOLoss(actor, critic), schedule=BOSchedule(var), evaluator=ev,
                iterations=2, batch_size=60, horizon=30, progress=False)
tr.train()
tr.shutdown()
spec = ENV_REGISTRY["ant_sre"]
assert spec.make_variable(**spec.defaults).probs_of([0.05]).tolist() == [0.95, 0.05]  # a MuJoCo task's θ, no MuJoCo
assert "torchrl_fpo.envs.mujoco" not in sys.modules
print("ok")
"""


def test_no_mujoco_needed_outside_the_mujoco_tasks():
    res = subprocess.run([sys.executable, "-c", CODE], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0 and res.stdout.strip().endswith("ok"), res.stderr[-3000:]
