"""SampleEnvVariable: θ ~ q_ψ written into every reset of a batched env."""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Composite, Unbounded
from torchrl.envs.transforms import Transform

from torchrl_fpo.variables import EnvVariable

__all__ = ["SampleEnvVariable"]


class SampleEnvVariable(Transform):
    """Draws the environment variable θ ~ q_ψ at each (partial) reset.

    Put it on the outer, batched env (a batched base env, a ``SerialEnv`` or a
    ``ParallelEnv``): it owns ψ, its own ``torch.Generator`` and a per-row θ
    buffer. At a reset it draws θ for the rows being reset only and keeps the
    others, writes ``"theta"`` into the reset input (so the base env, or each
    ``ParallelEnv`` worker through its state spec, receives it) and into every
    step's output (so the critic sees it). The policy should not list
    ``"theta"`` in its ``in_keys``.

    Args:
        variable: The :class:`~torchrl_fpo.variables.EnvVariable` θ belongs to.
        psi: Initial ψ (default: ``variable.true_psi``, i.e. θ ~ p(θ)).
        seed: Seed of the sampler's generator (default: 0).
        theta_key: The key θ is written to.
        allow_unconsumed: At the first reset the base env must list ``theta_key``
            in its state spec (the declaration that its reset reads θ; a
            ``SerialEnv`` / ``ParallelEnv`` carries its workers'), or a
            ``ValueError`` says that θ would never reach the simulator. ``True``
            skips the check, for uses where θ only informs the critic.

    Examples:
        >>> env = TransformedEnv(CliffWalkerEnv(8), SampleEnvVariable(BetaVariable((2, 1)), seed=0))
        >>> env.transform.set_psi([0.5, 0.5])   # used from the next reset on
        >>> td = env.reset()                    # td["theta"] has shape [8, 1]

    θ has ``variable.theta_dim`` entries per row (one for a scalar θ, one per part of a
    :class:`~torchrl_fpo.variables.ProductVariable`).
    """

    def __init__(
        self,
        variable: EnvVariable,
        psi=None,
        seed: int | None = None,
        theta_key: str = "theta",
        allow_unconsumed: bool = False,
    ):
        if not isinstance(variable, EnvVariable):
            raise ValueError(f"variable must be an EnvVariable, got {type(variable).__name__}")
        if not isinstance(allow_unconsumed, bool):
            raise ValueError(f"allow_unconsumed must be a bool, got {allow_unconsumed!r}")
        self.allow_unconsumed = allow_unconsumed
        self._consumption_checked = False
        super().__init__(in_keys=[], out_keys=[theta_key])
        self.variable = variable
        self.theta_key = theta_key
        self._psi = variable.validate_psi(variable.true_psi if psi is None else psi)
        self.generator = torch.Generator()
        self.generator.manual_seed(0 if seed is None else int(seed))
        self._theta: torch.Tensor | None = None
        self._fixed: torch.Tensor | None = None

    # -- public API ---------------------------------------------------------------
    @property
    def psi(self) -> torch.Tensor:
        """The current ψ (float64, ``psi_dim``)."""
        return self._psi.clone()

    @property
    def theta(self) -> torch.Tensor | None:
        """The θ of the current episode of each row (``[*batch, theta_dim]``), ``None`` before the first reset."""
        return None if self._theta is None else self._theta.clone()

    @property
    def is_fixed(self) -> bool:
        return self._fixed is not None

    def set_psi(self, psi) -> None:
        """Sets ψ; rows draw from the new q_ψ from their next reset on.

        Raises:
            ValueError: if ψ has the wrong shape or lies outside the variable's bounds.
        """
        self._psi = self.variable.validate_psi(psi)

    def set_sampler_seed(self, seed: int) -> None:
        """Reseeds the sampler's generator (``TransformedEnv.set_seed`` does not)."""
        self.generator.manual_seed(int(seed))

    def fix(self, theta) -> None:
        """Pins θ from the next reset on: one θ for every row, or one per row.

        Args:
            theta: For a scalar θ: a scalar, or a ``batch`` / ``[*batch, 1]`` tensor; for a
                ``theta_dim``-entry θ: a ``theta_dim`` vector or a ``[*batch, theta_dim]`` tensor.
                Values must lie in the support.
        """
        d = self.variable.theta_dim
        t = self.variable.validate_theta(theta)
        batch = self._batch_size()
        if d == 1 and t.ndim == 0:
            t = t.reshape(1)
        elif d == 1 and batch is not None and t.shape == batch:
            t = t.unsqueeze(-1)  # a scalar θ per row, given without its last dimension
        if batch is not None:
            if t.shape == (d,):
                t = t.expand(*batch, d)
            if t.shape != (*batch, d):
                one = "a scalar" if d == 1 else f"a ({d},) vector"
                raise ValueError(
                    f"theta must be {one} or have shape {(*batch, d)}"
                    + (f" or {tuple(batch)}" if d == 1 else "")
                    + f", got {tuple(t.shape)}"
                )
        self._fixed = t.clone()

    def unfix(self) -> None:
        """Returns to sampling θ ~ q_ψ at the next reset."""
        self._fixed = None

    # -- internals ----------------------------------------------------------------
    def _batch_size(self) -> torch.Size | None:
        parent = self.parent
        return None if parent is None else parent.batch_size

    def _draw(self, batch: torch.Size) -> torch.Tensor:
        if self._fixed is not None:
            fixed, d = self._fixed, self.variable.theta_dim
            if fixed.shape == (d,):
                return fixed.expand(*batch, d).clone()
            if fixed.shape != (*batch, d):
                raise ValueError(f"the fixed theta has shape {tuple(fixed.shape)}, the env needs {(*batch, d)}")
            return fixed.clone()
        return self.variable.sample(self._psi, batch, generator=self.generator)

    def _check_consumed(self) -> None:
        """The base env must declare that it reads θ at reset (``theta_key`` in its state spec), and the
        sampler must not run inside a ``ParallelEnv`` worker (every worker would hold a copy of one generator)."""
        if self.allow_unconsumed:
            self._consumption_checked = True
            return
        below = self.parent  # the env as this transform sees it: the base env and the transforms before this one
        name = type(getattr(below, "base_env", below)).__name__
        if self.theta_key in below.state_spec.keys(True, True):
            d, shape = self.variable.theta_dim, below.state_spec[self.theta_key].shape
            if shape[-1:] != (d,):
                raise ValueError(
                    f"the base env {name} reads {self.theta_key!r} of shape {tuple(shape)} "
                    f"at reset, but the variable's θ has {d} entries per row ({self.variable!r})"
                )
        else:
            raise ValueError(
                f"the base env {name} does not list {self.theta_key!r} in its state spec, so the θ "
                f"drawn here would never reach the simulator: read tensordict[{self.theta_key!r}] in the env's "
                f"reset and add it to its state_spec (a SerialEnv / ParallelEnv passes it to its workers), or pass "
                "allow_unconsumed=True if θ only informs the critic"
            )
        self._consumption_checked = True  # only once it passed: a failed check fails again at the next reset

    def _check_batched_worker_compat(self) -> None:
        """TorchRL's hook, called by ``SerialEnv`` / ``ParallelEnv`` on each worker env's transforms when they are
        built: a sampler there is refused in the calling process (every worker would draw from a copy of one
        generator, the same θ in every row)."""
        raise ValueError(
            "SampleEnvVariable inside the workers of a SerialEnv / ParallelEnv would draw θ from a copy "
            "of the same generator in every worker (the same θ in every row): put it on the outer env, "
            "TransformedEnv(ParallelEnv(...), SampleEnvVariable(...))"
        )

    def _reset_env_preprocess(self, tensordict: TensorDictBase | None) -> TensorDictBase:
        if not self._consumption_checked:
            self._check_consumed()
        batch = self.parent.batch_size
        if tensordict is None:
            tensordict = TensorDict(batch_size=batch, device=self.parent.device)
        new = self._draw(batch)
        reset = tensordict.get("_reset", None)
        if self._theta is None or reset is None:
            self._theta = new
        else:
            mask = reset.reshape(*batch, -1).any(-1, keepdim=True)
            self._theta = torch.where(mask, new, self._theta)
        tensordict.set(self.theta_key, self._theta.clone())
        return tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        tensordict_reset.set(self.theta_key, self._theta.clone())
        return tensordict_reset

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        if self.theta_key not in next_tensordict.keys():
            next_tensordict.set(self.theta_key, self._theta.clone())
        return next_tensordict

    def _theta_spec(self, spec: Composite) -> Unbounded:
        return Unbounded(shape=(*spec.shape, self.variable.theta_dim), dtype=torch.float32, device=spec.device)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        if self.theta_key not in observation_spec.keys():
            observation_spec[self.theta_key] = self._theta_spec(observation_spec)
        return observation_spec

    def transform_state_spec(self, state_spec: Composite) -> Composite:
        if self.theta_key not in state_spec.keys():
            state_spec[self.theta_key] = self._theta_spec(state_spec)
        return state_spec

    # -- checkpointing (nn.Module's extra state: part of state_dict / load_state_dict) -----------
    def get_extra_state(self) -> dict:
        """ψ, the generator's state, the per-row θ buffer and the fixed θ (``None`` where unset)."""
        return {
            "psi": self._psi.clone(),
            "generator": self.generator.get_state(),
            "theta": None if self._theta is None else self._theta.clone(),
            "fixed": None if self._fixed is None else self._fixed.clone(),
        }

    def set_extra_state(self, state: dict) -> None:
        missing = {"psi", "generator", "theta", "fixed"} - set(state)
        if missing:
            raise ValueError(
                f"state is missing {sorted(missing)} (a SampleEnvVariable state holds psi, generator, theta and fixed)"
            )
        self._psi = self.variable.validate_psi(state["psi"], "state['psi']")
        self.generator.set_state(state["generator"])
        self._theta = None if state["theta"] is None else state["theta"].clone()
        fixed = state["fixed"]
        self._fixed = None if fixed is None else (fixed.reshape(1) if fixed.ndim == 0 else fixed).clone()

    def __repr__(self) -> str:
        return f"{type(self).__name__}(variable={self.variable!r}, psi={self._psi.tolist()}, fixed={self.is_fixed})"
