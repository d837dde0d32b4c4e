"""SetThetaAtReset: θ reaches a gymnasium simulator, per row, in a SerialEnv and a ParallelEnv of two workers."""

import pytest
import torch
from torchrl.envs import GymEnv, ParallelEnv, SerialEnv, TransformedEnv
from torchrl.envs.utils import check_env_specs

from torchrl_fpo.adapters import SetThetaAtReset
from torchrl_fpo.transforms import SampleEnvVariable
from torchrl_fpo.variables import BetaVariable


def _masses(env):
    inner = env.base_env
    if isinstance(inner, SerialEnv):
        return [e.transform.simulator().m for e in inner._envs]
    return [p.m for p in inner.transform.simulator()]  # ParallelEnv: each worker's simulator, fetched


@pytest.mark.filterwarnings("ignore:A lambda function was passed to ParallelEnv")
@pytest.mark.parametrize(
    "kind,factory",
    [(SerialEnv, "function"), (ParallelEnv, "function"), (ParallelEnv, "lambda"), (ParallelEnv, "EnvCreator")],
)
def test_each_row_gets_its_theta(pendulum_maker, kind, factory):
    """In a SerialEnv and a ParallelEnv of two workers, from a function, a lambda (the README's form) or an
    EnvCreator (both of which reset a throwaway copy, without θ, for the specs)."""
    from torchrl.envs import EnvCreator

    make = {
        "function": pendulum_maker,
        "lambda": lambda: pendulum_maker(),
        "EnvCreator": EnvCreator(pendulum_maker) if factory == "EnvCreator" else None,
    }[factory]
    env = TransformedEnv(kind(2, make), SampleEnvVariable(BetaVariable((2.0, 2.0)), seed=0))
    try:
        td = env.reset()
        theta = td["theta"].flatten()
        assert theta[0] != theta[1]
        assert _masses(env) == pytest.approx((0.5 + theta).tolist())
        env.transform.set_psi([0.5, 0.5])
        reset = torch.tensor([[False], [True]])  # only row 1 starts a new episode: only its mass changes
        td = env.reset(td.set("_reset", reset))
        new = env.transform.theta.flatten()
        assert new[0] == theta[0] and new[1] != theta[1]
        assert _masses(env) == pytest.approx((0.5 + new).tolist())
        check_env_specs(env)
    finally:
        env.close()


def test_without_an_adapter_a_gym_env_is_refused(pendulum_maker):
    env = TransformedEnv(SerialEnv(2, lambda: GymEnv("Pendulum-v1")), SampleEnvVariable(BetaVariable(), seed=0))
    with pytest.raises(ValueError, match="does not list 'theta' in its state spec"):
        env.reset()  # refused before any worker starts


def test_bad_use_is_named(pendulum_maker):
    single = pendulum_maker()
    with pytest.raises(ValueError, match="the reset carries no 'theta'"):
        single.reset()
    with pytest.raises(ValueError, match="set_theta must be callable"):
        SetThetaAtReset("mass")
    with pytest.raises(ValueError, match="theta_dim must be a positive int"):
        SetThetaAtReset(lambda s, t: None, theta_dim=0)
    assert repr(single.transform) == "SetThetaAtReset(set_theta=_set_pendulum_mass, theta_dim=1)"


def _hopper(targets, scale=False):
    from torchrl_fpo.adapters import MujocoModelFields

    return TransformedEnv(
        GymEnv("Hopper-v5"), SetThetaAtReset(MujocoModelFields(targets, scale=scale), theta_dim=len(targets))
    )


def test_mujoco_model_fields_per_row():
    from functools import partial

    env = TransformedEnv(
        SerialEnv(2, partial(_hopper, ["body_mass:torso"], True)), SampleEnvVariable(BetaVariable((2.0, 2.0)), seed=1)
    )
    try:
        theta = env.reset()["theta"].flatten()
        models = [e.transform.simulator().model for e in env.base_env._envs]
        nominal = 3.66519143
        for model, t in zip(models, theta):
            assert float(model.body("torso").mass[0]) == pytest.approx(nominal * float(t), rel=1e-6)
        env.rollout(5)
    finally:
        env.close()


def test_mujoco_model_fields_set_friction_and_gravity_and_name_mistakes():
    from torchrl_fpo.adapters import MujocoModelFields

    hopper = GymEnv("Hopper-v5")
    sim = hopper._env.unwrapped
    MujocoModelFields(["geom_friction:floor:0", "opt.gravity:2"])(sim, torch.tensor([0.3, -4.0]))
    assert sim.model.geom("floor").friction[0] == pytest.approx(0.3) and sim.model.opt.gravity[2] == pytest.approx(-4.0)
    with pytest.raises(ValueError, match=r"no body named 'head'; the model has \['world', 'torso'"):
        MujocoModelFields(["body_mass:head"])(sim, torch.tensor([1.0]))
    with pytest.raises(ValueError, match="is not a model field"):
        MujocoModelFields(["bogus_field:torso"])(sim, torch.tensor([1.0]))
    with pytest.raises(ValueError, match="theta has 2 entries for 1 targets"):
        MujocoModelFields(["body_mass:torso"])(sim, torch.tensor([1.0, 2.0]))
    hopper.close()


@pytest.mark.parametrize(
    "target,message",
    [
        (
            "geom_friction:floor",
            r"geom_friction\[floor\] has 3 values: name the component, 'geom_friction:floor:<0..2>'",
        ),
        ("geom_friction:floor:7", r"component 7 is out of range; geom_friction\[floor\] has components 0..2"),
        ("geom_friction:floor:x", r"the component 'x' is not an integer"),
        ("body_mass:torso:0", r"body_mass\[torso\] is a single value: give no component"),
        ("opt.gravity", r"model.opt.gravity has 3 values"),
        ("opt.timestep:0", r"model.opt.timestep is a single value"),
        ("actuator_gear:#9:0", r"index 9 is out of range; the model has 3 actuator objects \(#0..#2\)"),
        ("actuator_gear:#a:0", r"'#a' must be '#<index>'"),
    ],
)
def test_every_model_field_mistake_names_its_target(target, message):
    import gymnasium as gym

    from torchrl_fpo.adapters import MujocoModelFields

    sim = gym.make("Hopper-v5").unwrapped
    with pytest.raises(ValueError, match=f"target '{target}': " + message):
        MujocoModelFields([target])(sim, torch.tensor([0.5]))
    pendulum = gym.make("Pendulum-v1").unwrapped
    with pytest.raises(ValueError, match=r"needs a MuJoCo simulator .* got PendulumEnv"):
        MujocoModelFields([target])(pendulum, torch.tensor([0.5]))


def test_unnamed_objects_are_addressed_by_index():
    import gymnasium as gym

    from torchrl_fpo.adapters import MujocoModelFields

    sim = gym.make("Hopper-v5").unwrapped
    MujocoModelFields(["actuator_gear:#2:0", "body_mass:#1"])(sim, torch.tensor([7.0, 4.5], dtype=torch.float64))
    assert sim.model.actuator_gear[2, 0] == 7.0 and sim.model.body_mass[1] == 4.5


def test_one_model_fields_instance_serves_each_rows_own_model():
    """One adapter instance shared by both rows of a SerialEnv: each row's θ goes into that row's model, scaled by
    that model's own nominal value (it once wrote every row's θ into the first row's model)."""
    from torchrl_fpo.adapters import MujocoModelFields

    fields = MujocoModelFields(["body_mass:torso"], scale=True)
    env = TransformedEnv(
        SerialEnv(2, lambda: TransformedEnv(GymEnv("Hopper-v5"), SetThetaAtReset(fields))),
        SampleEnvVariable(BetaVariable((2.0, 2.0)), seed=0),
    )
    try:
        theta = env.reset()["theta"].flatten().tolist()
        nominal = GymEnv("Hopper-v5")._env.unwrapped.model.body("torso").mass[0]
        masses = [e.transform.simulator().model.body("torso").mass[0] for e in env.base_env._envs]
        assert masses == pytest.approx([nominal * t for t in theta], rel=1e-12)
    finally:
        env.close()


def test_model_fields_take_theta_in_float64():
    import gymnasium as gym

    from torchrl_fpo.adapters import MujocoModelFields

    sim = gym.make("Hopper-v5").unwrapped
    MujocoModelFields(["geom_friction:floor:0"])(sim, torch.tensor([0.2], dtype=torch.float64))
    assert sim.model.geom("floor").friction[0] == 0.2  # exactly: no float32 step on the way


def test_model_fields_refresh_the_derived_constants_after_any_dependent_change():
    """Two rows reaching the same θ by different paths end with the same derived constants: a change of the
    armature alone (mass unchanged) must refresh them too; a massless body is refused."""
    pytest.importorskip("mujoco")
    import gymnasium as gym
    import numpy as np

    from torchrl_fpo.adapters import MujocoModelFields

    targets = ["body_mass:torso", "dof_armature:bthigh"]
    a, b = gym.make("HalfCheetah-v5").unwrapped, gym.make("HalfCheetah-v5").unwrapped
    fa, fb = MujocoModelFields(targets, scale=True), MujocoModelFields(targets, scale=True)
    fa(a, torch.tensor([1.5, 1.0]))
    fa(a, torch.tensor([1.5, 4.0]))  # only the armature changes
    fb(b, torch.tensor([1.5, 4.0]))
    assert np.array_equal(a.model.dof_armature, b.model.dof_armature)
    assert np.allclose(a.model.dof_invweight0, b.model.dof_invweight0)
    with pytest.raises(ValueError, match="must be > 0"):
        fa(a, torch.tensor([0.0, 1.0]))
