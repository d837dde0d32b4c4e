"""The cliff walker (paper §5.1.1) as a batched, pure-torch TorchRL env."""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from torchrl_fpo.variables import BetaVariable

__all__ = ["CliffWalkerEnv"]


class CliffWalkerEnv(EnvBase):
    """A 1-D walker that must stop before a cliff at ``1 + θ``.

    Transition ``s' = s + step·sign(a) + noise·ε`` with ε ~ N(0, 1). After each
    transition, if ``s' < 1 + θ`` the reward is ``s'``; otherwise the reward is
    ``fall_reward`` and the episode terminates. Episodes are truncated after
    ``horizon`` steps.

    The state lives in the tensordict (``"observation"`` is s, ``"step_count"``
    the steps taken so far), so partial resets and ``SerialEnv`` /
    ``ParallelEnv`` need no internal buffers. ``"theta"`` is in the state spec
    (given at reset, e.g. by :class:`~torchrl_fpo.transforms.SampleEnvVariable`)
    and in the observation spec (carried through every step, for the critic).
    Without a given θ, reset draws it from ``variable.prior``.

    Args:
        batch_size: Number of independent walkers (rows).
        fall_reward: Reward of the falling transition (−5000; 0 for the no-SRE variant).
        horizon: Steps before truncation.
        step_size: Mean displacement per step (0.025).
        noise_std: Standard deviation of the transition noise (0.005).
        init_low, init_high: s₀ ~ Uniform(init_low, init_high).
        variable: The θ variable (its prior is used when reset gets no θ).
        seed: Seed of the env's own generator.
    """

    _batch_locked = True

    def __init__(
        self,
        batch_size: int | tuple = 1,
        *,
        fall_reward: float = -5000.0,
        horizon: int = 500,
        step_size: float = 0.025,
        noise_std: float = 0.005,
        init_low: float = -0.05,
        init_high: float = 0.05,
        variable: BetaVariable | None = None,
        seed: int | None = None,
        device=None,
    ):
        if isinstance(batch_size, int):
            batch_size = (batch_size,)
        batch_size = torch.Size(batch_size)
        if len(batch_size) != 1 or batch_size[0] < 1:
            raise ValueError(f"batch_size must be a positive int (one batch dimension), got {tuple(batch_size)}")
        if not isinstance(horizon, int) or horizon < 1:
            raise ValueError(f"horizon must be a positive int, got {horizon!r}")
        if not step_size > 0:
            raise ValueError(f"step_size must be > 0, got {step_size}")
        if not noise_std >= 0:
            raise ValueError(f"noise_std must be >= 0, got {noise_std}")
        if not init_low <= init_high:
            raise ValueError(f"init_low must be <= init_high, got {init_low} > {init_high}")
        super().__init__(device=device, batch_size=batch_size)
        self.fall_reward = float(fall_reward)
        self.horizon = horizon
        self.step_size = float(step_size)
        self.noise_std = float(noise_std)
        self.init_low = float(init_low)
        self.init_high = float(init_high)
        self.variable = variable if variable is not None else BetaVariable((2.0, 1.0))
        self.rng = torch.Generator(device=self.device if self.device is not None else "cpu")
        self._noise_groups: torch.Tensor | None = None
        self._group_rngs: list[torch.Generator] | None = None
        self._seed = 0
        self._make_specs()
        self.set_seed(0 if seed is None else seed)

    def _make_specs(self):
        B = self.batch_size
        f32 = torch.float32
        theta_spec = Bounded(0.0, 1.0, shape=(*B, 1), dtype=f32, device=self.device)
        self.observation_spec = Composite(
            observation=Unbounded(shape=(*B, 1), dtype=f32, device=self.device),
            theta=theta_spec.clone(),
            step_count=Bounded(0, self.horizon, shape=(*B, 1), dtype=torch.int64, device=self.device),
            shape=B,
            device=self.device,
        )
        self.state_spec = Composite(theta=theta_spec.clone(), shape=B, device=self.device)
        self.action_spec = Unbounded(shape=(*B, 1), dtype=f32, device=self.device)
        self.reward_spec = Unbounded(shape=(*B, 1), dtype=f32, device=self.device)
        flag = Categorical(2, shape=(*B, 1), dtype=torch.bool, device=self.device)
        self.done_spec = Composite(
            done=flag.clone(), terminated=flag.clone(), truncated=flag.clone(), shape=B, device=self.device
        )

    # -- common random numbers ---------------------------------------------------------
    def set_noise_groups(self, groups: torch.Tensor | None) -> None:
        """Makes rows share their randomness: rows with the same group id get
        the same initial state and the same transition noise (common random
        numbers, used by :class:`~torchrl_fpo.evaluation.ExpectedReturn`).

        Each group draws from its own generator, seeded from the env's seed and
        the group id at :meth:`set_seed` (or when the groups are set), so the
        noise a row sees at its k-th draw depends only on (seed, group, k): two
        envs of different batch sizes given the same seed and groups replay the
        same streams for the groups they share.

        Args:
            groups: A ``batch`` int64 tensor of group ids in ``[0, batch)``, or ``None``
                for independent rows (drawn from the env's single generator).
        """
        if groups is not None:
            groups = torch.as_tensor(groups)
            if groups.shape != self.batch_size or groups.dtype not in (torch.int32, torch.int64):
                raise ValueError(
                    f"groups must be an integer tensor of shape {tuple(self.batch_size)}, "
                    f"got {groups.dtype} of shape {tuple(groups.shape)}"
                )
            if groups.min() < 0 or groups.max() >= self.batch_size[0]:
                raise ValueError(f"groups must lie in [0, {self.batch_size[0]}), got [{groups.min()}, {groups.max()}]")
            groups = groups.to(torch.int64)
        self._noise_groups = groups
        self._seed_groups()

    def _seed_groups(self) -> None:
        if self._noise_groups is None:
            self._group_rngs = None
            return
        device = self.rng.device
        self._group_rngs = [
            torch.Generator(device=device).manual_seed((self._seed * 1_000_003 + g) % 2**63)
            for g in range(int(self._noise_groups.max()) + 1)
        ]

    def _noise(self, fn) -> torch.Tensor:
        if self._noise_groups is None:
            return fn((self.batch_size[0], 1), self.rng)
        per_group = torch.cat([fn((1, 1), g) for g in self._group_rngs])  # one draw per group, its own stream
        return per_group[self._noise_groups]

    # -- checkpointing (nn.Module's extra state: part of state_dict / load_state_dict) -----------
    def get_extra_state(self) -> dict:
        """The noise generators' states (the env's, and each noise group's) and the noise groups."""
        return {
            "rng": self.rng.get_state(),
            "seed": self._seed,
            "noise_groups": None if self._noise_groups is None else self._noise_groups.clone(),
            "group_rngs": None if self._group_rngs is None else [g.get_state() for g in self._group_rngs],
        }

    def set_extra_state(self, state: dict) -> None:
        if set(state) != {"rng", "seed", "noise_groups", "group_rngs"}:
            raise ValueError(
                f"state must hold 'rng', 'seed', 'noise_groups' and 'group_rngs', got keys {sorted(state)}"
            )
        self.rng.set_state(state["rng"])
        self._seed = int(state["seed"])
        self.set_noise_groups(state["noise_groups"])
        if state["group_rngs"] is not None:
            for g, st in zip(self._group_rngs, state["group_rngs"]):
                g.set_state(st)

    # -- EnvBase -----------------------------------------------------------------------
    def _set_seed(self, seed: int | None):
        if seed is None:
            seed = int(torch.empty((), dtype=torch.int64).random_())
        self._seed = int(seed)
        self.rng.manual_seed(self._seed)
        self._seed_groups()

    def _reset(self, tensordict: TensorDictBase | None, **kwargs) -> TensorDictBase:
        B = self.batch_size
        theta = None if tensordict is None else tensordict.get("theta", None)
        if theta is None:
            theta = self.variable.sample(self.variable.true_psi, B, generator=self.rng)
        else:
            theta = theta.to(torch.float32)
            if theta.shape != (*B, 1):
                raise ValueError(f"theta must have shape {(*B, 1)}, got {tuple(theta.shape)}")
            if (theta < 0).any() or (theta > 1).any():
                raise ValueError(f"theta must lie in [0, 1], got values in [{theta.min()}, {theta.max()}]")
        u = self._noise(lambda shape, gen: torch.rand(shape, generator=gen, device=gen.device))
        s0 = self.init_low + (self.init_high - self.init_low) * u
        return TensorDict(
            {
                "observation": s0.to(torch.float32),
                "theta": theta.clone(),
                "step_count": torch.zeros((*B, 1), dtype=torch.int64, device=self.device),
                "done": torch.zeros((*B, 1), dtype=torch.bool, device=self.device),
                "terminated": torch.zeros((*B, 1), dtype=torch.bool, device=self.device),
                "truncated": torch.zeros((*B, 1), dtype=torch.bool, device=self.device),
            },
            batch_size=B,
            device=self.device,
        )

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        s = tensordict.get("observation")
        theta = tensordict.get("theta")
        a = tensordict.get("action")
        if a.shape != (*self.batch_size, 1):
            raise ValueError(
                f"action must have shape {(*self.batch_size, 1)} (one number per row), got {tuple(a.shape)}"
            )
        count = tensordict.get("step_count") + 1
        eps = self._noise(lambda shape, gen: torch.randn(shape, generator=gen, device=gen.device))
        s_next = s + self.step_size * torch.sign(a) + self.noise_std * eps
        fell = s_next >= 1.0 + theta
        reward = torch.where(fell, torch.full_like(s_next, self.fall_reward), s_next)
        truncated = (count >= self.horizon) & ~fell
        return TensorDict(
            {
                "observation": s_next,
                "theta": theta,
                "step_count": count,
                "reward": reward,
                "done": fell | truncated,
                "terminated": fell,
                "truncated": truncated,
            },
            batch_size=self.batch_size,
            device=self.device,
        )
