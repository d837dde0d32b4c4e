"""θ into a user's simulator: adapters that write each row's θ at its reset, without subclassing the env.

Put the adapter on each single env (inside a ``SerialEnv`` / ``ParallelEnv`` worker)
and :class:`~torchrl_fpo.transforms.SampleEnvVariable` on the outer batched env::

    def set_mass(pendulum, theta):               # the gymnasium env, θ of this row
        pendulum.m = float(theta)

    make = lambda: TransformedEnv(GymEnv("Pendulum-v1"), SetThetaAtReset(set_mass))
    env = TransformedEnv(SerialEnv(4, make), SampleEnvVariable(BetaVariable((2.0, 2.0)), seed=0))

The adapter lists ``"theta"`` in its env's state spec: the declaration
``SampleEnvVariable`` checks at its first reset (so an env without an adapter is
an error, not a silent run with θ never applied), and the key a ``ParallelEnv``
copies into each worker at a reset.
"""

from __future__ import annotations

import sys
from typing import Callable

import torch
from tensordict import TensorDictBase
from torchrl.data import Composite, Unbounded
from torchrl.envs.transforms import Transform

__all__ = ["SetThetaAtReset", "MujocoModelFields"]


def _in_env_creator_probe() -> bool:
    """Whether this call runs inside TorchRL's ``EnvCreator.init_``, which builds and resets a throwaway env in the
    calling process to read its specs (a ``ParallelEnv`` given a function does so)."""
    from torchrl.envs import EnvCreator

    frame = sys._getframe(1)
    while frame is not None:
        if frame.f_code.co_name == "init_" and isinstance(frame.f_locals.get("self"), EnvCreator):
            return True
        frame = frame.f_back
    return False


class SetThetaAtReset(Transform):
    """Calls ``set_theta(simulator, theta)`` before each reset of its env, with the θ the reset carries.

    Args:
        set_theta: ``set_theta(simulator, theta)``; ``simulator`` is the gymnasium env
            (``unwrapped``) for a TorchRL ``GymEnv``, otherwise the base TorchRL env;
            ``theta`` a ``d_θ`` float tensor (``float(theta)`` for a scalar θ).
        theta_dim: d_θ.
        theta_key: The reset entry holding θ.

    A reset that carries no θ (the env used without a sampler) is an error:
    the simulator would silently keep its last θ.
    """

    def __init__(self, set_theta: Callable[[object, torch.Tensor], None], theta_dim: int = 1, theta_key: str = "theta"):
        if not callable(set_theta):
            raise ValueError(f"set_theta must be callable (simulator, theta) -> None, got {type(set_theta).__name__}")
        if isinstance(theta_dim, bool) or not isinstance(theta_dim, int) or theta_dim < 1:
            raise ValueError(f"theta_dim must be a positive int, got {theta_dim!r}")
        super().__init__(in_keys=[], out_keys=[])
        self.set_theta = set_theta
        self.theta_dim = theta_dim
        self.theta_key = theta_key
        self.calls = 0  # resets that applied a θ (a check that θ reached the simulator)

    def simulator(self):
        """What ``set_theta`` receives: the gymnasium env of a ``GymEnv``, else the base env."""
        base = self.parent.base_env
        inner = getattr(base, "_env", None)
        return getattr(inner, "unwrapped", inner) if inner is not None else base

    def _reset_env_preprocess(self, tensordict: TensorDictBase | None) -> TensorDictBase | None:
        theta = None if tensordict is None else tensordict.get(self.theta_key, None)
        if theta is None and _in_env_creator_probe():
            return tensordict  # TorchRL's EnvCreator resets a throwaway copy for the specs: no θ to apply
        if theta is None:
            raise ValueError(
                f"SetThetaAtReset: the reset carries no {self.theta_key!r}: put a SampleEnvVariable on "
                "the outer env (or pass the entry to reset)"
            )
        theta = theta.reshape(-1, self.theta_dim)
        if theta.shape[0] != 1:
            raise ValueError(
                f"SetThetaAtReset sits on a single env (one row), got θ of shape {tuple(theta.shape)}: "
                "put it on each env inside the SerialEnv / ParallelEnv"
            )
        self.set_theta(self.simulator(), theta[0].detach().clone())
        self.calls += 1
        return tensordict

    def transform_state_spec(self, state_spec: Composite) -> Composite:
        if self.theta_key not in state_spec.keys():
            state_spec[self.theta_key] = Unbounded(
                shape=(*state_spec.shape, self.theta_dim), dtype=torch.float32, device=state_spec.device
            )
        return state_spec

    def __repr__(self) -> str:
        name = getattr(self.set_theta, "__name__", type(self.set_theta).__name__)
        return f"{type(self).__name__}(set_theta={name}, theta_dim={self.theta_dim})"


_OBJECTS = {
    "body": "mjOBJ_BODY",
    "geom": "mjOBJ_GEOM",
    "actuator": "mjOBJ_ACTUATOR",
    "jnt": "mjOBJ_JOINT",
    "dof": "mjOBJ_JOINT",
    "site": "mjOBJ_SITE",
}
# Fields that mj_setConst's derived constants (invweight0, acc0, ...) do not depend on: a change of only these
# needs no refresh. Any other changed field is followed by mj_setConst.
_NO_REFRESH = (
    "geom_friction",
    "dof_damping",
    "dof_frictionloss",
    "geom_solref",
    "geom_solimp",
    "geom_margin",
    "actuator_ctrlrange",
    "actuator_forcerange",
    "jnt_stiffness",
)
_POSITIVE = ("body_mass", "body_inertia")  # a mass or inertia must stay > 0


class MujocoModelFields:
    """A ``set_theta`` for :class:`SetThetaAtReset` that writes θ into MuJoCo model fields by name.

    Each entry of θ goes to one target, written as ``"<field>:<name>[:<component>]"``
    (``"body_mass:torso"``, ``"geom_friction:floor:0"``, ``"actuator_gear:thigh_joint:0"``,
    ``"dof_damping:foot_joint"``: a joint's degree of freedom) or ``"opt.<field>[:<component>]"``
    (``"opt.gravity:2"``); ``#<index>`` in place of a name addresses an object by its index
    (``"actuator_gear:#0:0"``, for unnamed actuators). A field with several values per object
    (``geom_friction``, ``actuator_gear``, ``opt.gravity``) needs the component. With ``scale=True``
    θ multiplies the field's value at the first call on each model (θ = 1: the nominal model),
    otherwise θ is the value. After a change of any field the derived constants depend on
    (masses, inertias, armature, gears, ...), ``mujoco.mj_setConst`` refreshes them; a field whose
    value does not change is not written, and friction, damping, gravity and the like need no
    refresh. A mass or inertia that would become ≤ 0 is an error.

    One instance may serve several envs: it resolves the targets, and keeps the nominal values,
    per model it is called with, so each row's θ goes into that row's own model.

    Args:
        targets: One target per θ entry.
        scale: Multiply the nominal values instead of setting them.

    Example::

        adapter = SetThetaAtReset(MujocoModelFields(["body_mass:torso"], scale=True))
        make = lambda: TransformedEnv(GymEnv("Hopper-v5"), adapter)
    """

    def __init__(self, targets, scale: bool = False):
        targets = [targets] if isinstance(targets, str) else list(targets)
        if not targets or not all(isinstance(t, str) for t in targets):
            raise ValueError(f"targets must be one or more strings like 'body_mass:torso', got {targets!r}")
        self.targets = targets
        self.scale = bool(scale)
        self._bound: dict[int, tuple] = {}  # id(model) -> (model, per target (holder, attribute, index), nominal)

    @staticmethod
    def _component(target: str, values, parts: list[str], what: str) -> tuple[int, ...]:
        """The index of one value within ``values`` (one object's row of a field, or an ``opt`` field), checked:
        ``()`` for a single value, ``(k,)`` for component k of several."""
        import numpy as np

        scalar, size = np.ndim(values) == 0, int(np.size(values))
        if not parts:
            if scalar or size == 1:
                return () if scalar else (0,)
            raise ValueError(
                f"target {target!r}: {what} has {size} values: name the component, '{target}:<0..{size - 1}>'"
            )
        if len(parts) > 1 or scalar:
            raise ValueError(
                f"target {target!r}: {what} "
                + (
                    "is a single value: give no component"
                    if scalar
                    else f"takes one component in 0..{size - 1}, got {len(parts)}"
                )
            )
        try:
            k = int(parts[0])
        except ValueError:
            raise ValueError(f"target {target!r}: the component {parts[0]!r} is not an integer") from None
        if not 0 <= k < size:
            raise ValueError(f"target {target!r}: component {k} is out of range; {what} has components 0..{size - 1}")
        return (k,)

    def _resolve(self, model) -> list[tuple]:
        import mujoco

        out = []
        for target in self.targets:
            parts = target.split(":")
            if parts[0].startswith("opt."):
                attr = parts[0][4:]
                if not hasattr(model.opt, attr):
                    raise ValueError(f"target {target!r}: model.opt has no field {attr!r}")
                index = self._component(target, getattr(model.opt, attr), parts[1:], f"model.opt.{attr}")
                out.append((model.opt, attr, index))
                continue
            if len(parts) not in (2, 3):
                raise ValueError(
                    f"target {target!r} must be '<field>:<name>[:<component>]' or 'opt.<field>[:<component>]'"
                )
            field, name = parts[0], parts[1]
            kind = field.split("_")[0]
            if kind not in _OBJECTS or not hasattr(model, field):
                raise ValueError(
                    f"target {target!r}: {field!r} is not a model field of a body, geom, actuator, "
                    "joint (jnt_/dof_) or site"
                )
            obj = getattr(mujoco.mjtObj, _OBJECTS[kind])
            count = {
                "body": model.nbody,
                "geom": model.ngeom,
                "actuator": model.nu,
                "jnt": model.njnt,
                "dof": model.njnt,
                "site": model.nsite,
            }[kind]
            if name.startswith("#"):
                try:
                    i = int(name[1:])
                except ValueError:
                    raise ValueError(f"target {target!r}: {name!r} must be '#<index>' with an integer index") from None
                if not 0 <= i < count:
                    raise ValueError(
                        f"target {target!r}: index {i} is out of range; the model has {count} "
                        f"{kind} objects (#0..#{count - 1})"
                    )
            else:
                i = mujoco.mj_name2id(model, obj, name)
                if i < 0:
                    names = [mujoco.mj_id2name(model, obj, k) for k in range(count)]
                    raise ValueError(
                        f"target {target!r}: no {kind} named {name!r}; the model has {names} "
                        "(address an unnamed one as '#<index>')"
                    )
            if kind == "dof":
                i = int(model.jnt_dofadr[i])
            row = getattr(model, field)[i]
            out.append((model, field, (i, *self._component(target, row, parts[2:], f"{field}[{name}]"))))
        return out

    def _bind(self, simulator) -> tuple:
        model = getattr(simulator, "model", None)
        if model is None or not hasattr(simulator, "data") or not hasattr(model, "opt"):
            raise ValueError(
                f"{self!r} needs a MuJoCo simulator (an env with .model and .data, e.g. a gymnasium "
                f"MuJoCo env), got {type(simulator).__name__}"
            )
        bound = self._bound.get(id(model))
        if bound is None or bound[0] is not model:
            resolved = self._resolve(model)
            nominal = [float(getattr(h, a)[i]) if i else float(getattr(h, a)) for h, a, i in resolved]
            bound = self._bound[id(model)] = (model, resolved, nominal)
        return bound

    def __call__(self, simulator, theta: torch.Tensor) -> None:
        import mujoco

        model, resolved, nominal = self._bind(simulator)
        data = simulator.data
        if theta.numel() != len(resolved):
            raise ValueError(f"theta has {theta.numel()} entries for {len(resolved)} targets {self.targets}")
        theta64 = theta.detach().to(torch.float64).reshape(-1).tolist()
        values = [n * value if self.scale else value for n, value in zip(nominal, theta64)]
        for target, v in zip(self.targets, values):
            if target.split(":")[0] in _POSITIVE and not v > 0:
                raise ValueError(f"theta gives {target!r} the value {v} (θ = {theta64}): a mass or inertia must be > 0")
        refresh = False
        for (holder, attr, index), v, target in zip(resolved, values, self.targets):
            old = float(getattr(holder, attr)[index]) if index else float(getattr(holder, attr))
            if v == old:
                continue
            if index:
                getattr(holder, attr)[index] = v
            else:
                setattr(holder, attr, v)
            field = target.split(":")[0]
            refresh |= not (field.startswith("opt.") or field in _NO_REFRESH)
        if refresh:  # the derived constants follow the changed fields; skipped when only independent ones changed
            mujoco.mj_setConst(model, data)

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.targets!r}, scale={self.scale})"
