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

from typing import Callable

import torch
from tensordict import TensorDictBase
from torchrl.data import Composite, Unbounded
from torchrl.envs.transforms import Transform

__all__ = ["SetThetaAtReset"]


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

    def __init__(self, set_theta: Callable[[object, torch.Tensor], None], theta_dim: int = 1,
                 theta_key: str = "theta"):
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
        if theta is None:
            raise ValueError(f"SetThetaAtReset: the reset carries no {self.theta_key!r}: put a SampleEnvVariable on "
                             "the outer env (or pass the entry to reset)")
        theta = theta.reshape(-1, self.theta_dim)
        if theta.shape[0] != 1:
            raise ValueError(f"SetThetaAtReset sits on a single env (one row), got θ of shape {tuple(theta.shape)}: "
                             "put it on each env inside the SerialEnv / ParallelEnv")
        self.set_theta(self.simulator(), theta[0].detach().clone())
        self.calls += 1
        return tensordict

    def transform_state_spec(self, state_spec: Composite) -> Composite:
        if self.theta_key not in state_spec.keys():
            state_spec[self.theta_key] = Unbounded(shape=(*state_spec.shape, self.theta_dim), dtype=torch.float32,
                                                   device=state_spec.device)
        return state_spec

    def __repr__(self) -> str:
        name = getattr(self.set_theta, "__name__", type(self.set_theta).__name__)
        return f"{type(self).__name__}(set_theta={name}, theta_dim={self.theta_dim})"
