"""PPOLoss: Proximal Policy Optimisation (Schulman et al., 2017) from TorchRL's ClipPPOLoss, for the FPO loop."""

from __future__ import annotations

import math

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import ProbabilisticTensorDictSequential, TensorDictModule
from torchrl.objectives import ClipPPOLoss

from torchrl_fpo.objectives.base import OnPolicyLoss, check_positive

__all__ = ["PPOLoss"]


class PPOLoss(OnPolicyLoss):
    """PPO's clipped surrogate, TorchRL's :class:`~torchrl.objectives.ClipPPOLoss`, optimised by Adam over epochs
    of minibatches of the policy batch, with an optional KL early stop; the critic, its fit and the advantages
    (TorchRL's GAE on the critic in return units) are :class:`~torchrl_fpo.objectives.OnPolicyLoss`'s, as
    :class:`~torchrl_fpo.objectives.TRPOLoss`'s are.

    One :meth:`update_policy`: the behaviour policy's log-probabilities of the batch's actions (from its stored
    ``"loc"`` / ``"scale"``) and the advantages normalised over the whole policy batch (:meth:`policy_advantage`),
    then ``epochs`` passes over shuffled minibatches, each one Adam step on ClipPPOLoss's objective (its
    per-sample terms averaged with the batch's ``"weight"`` where a method gives one: Enum, OFFER) minus
    ``entropy_coeff`` times the entropy, the gradient clipped to ``max_grad_norm``. With ``target_kl`` the epochs
    stop once the mean KL(π_old ‖ π) over the policy batch exceeds 1.5 × ``target_kl`` (checked after each
    epoch). The critic is fitted on the whole batch by :meth:`fit_critic`, separately from the policy (the two
    networks share nothing but the observation normaliser), which keeps a processor's subset (EPOpt) or weights
    out of the critic's fit as with TRPO.

    Differences from sb3's PPO, by design: the advantages are normalised per batch (sb3: per minibatch), so a
    batch's weights and its subset see one normalisation; the critic has its own optimiser and epochs instead of
    a joint loss with a value coefficient; the KL check is the exact Gaussian KL per epoch (sb3: an estimate per
    minibatch).

    Args:
        actor_network, critic_network: As :class:`~torchrl_fpo.objectives.OnPolicyLoss`.
        clip_epsilon: The ratio's clip range ε.
        entropy_coeff: The entropy bonus's weight (0: none).
        lr: The policy's Adam learning rate.
        epochs, minibatch: Passes over the policy batch, and the steps per minibatch.
        max_grad_norm: The policy gradient's norm clip (``None``: none).
        target_kl: Stop the epochs early past 1.5 × this mean KL (``None``: run them all).
        gamma, lmbda, bootstrap_truncated, normalize_advantage, critic_lr, critic_epochs, critic_minibatch,
            theta_key: As :class:`~torchrl_fpo.objectives.OnPolicyLoss`.
    """

    #: what :meth:`update_policy` returns, the columns ``metrics.csv`` writes after ψ
    metrics_columns = ("kl", "clip_fraction", "entropy", "epochs")

    def __init__(
        self,
        actor_network: ProbabilisticTensorDictSequential,
        critic_network: TensorDictModule,
        *,
        clip_epsilon: float = 0.2,
        entropy_coeff: float = 0.0,
        lr: float = 3e-4,
        epochs: int = 10,
        minibatch: int = 64,
        max_grad_norm: float | None = 0.5,
        target_kl: float | None = None,
        gamma: float = 0.99,
        lmbda: float = 0.95,
        bootstrap_truncated: bool = False,
        normalize_advantage: bool = True,
        critic_lr: float = 1e-3,
        critic_epochs: int = 10,
        critic_minibatch: int = 64,
        theta_key: str = "theta",
    ):
        check_positive("clip_epsilon", clip_epsilon)
        check_positive("entropy_coeff", entropy_coeff, allow_zero=True)
        check_positive("lr", lr)
        check_positive("epochs", epochs, integer=True)
        check_positive("minibatch", minibatch, integer=True)
        if max_grad_norm is not None:
            check_positive("max_grad_norm", max_grad_norm)
        if target_kl is not None:
            check_positive("target_kl", target_kl)
        super().__init__(
            actor_network,
            critic_network,
            gamma=gamma,
            lmbda=lmbda,
            bootstrap_truncated=bootstrap_truncated,
            normalize_advantage=normalize_advantage,
            critic_lr=critic_lr,
            critic_epochs=critic_epochs,
            critic_minibatch=critic_minibatch,
            theta_key=theta_key,
        )
        self.clip_epsilon, self.entropy_coeff, self.lr = float(clip_epsilon), float(entropy_coeff), float(lr)
        self.epochs, self.minibatch = epochs, minibatch
        self.max_grad_norm = None if max_grad_norm is None else float(max_grad_norm)
        self.target_kl = None if target_kl is None else float(target_kl)
        # TorchRL's loss on our actor (its modules as they are: functional=False), per-sample terms (reduction
        # "none") for the weights; advantages come normalised from policy_advantage. Held outside the module tree:
        # it has no state of its own beyond the actor, which this loss's state already holds.
        clip = ClipPPOLoss(
            actor_network,
            None,
            clip_epsilon=self.clip_epsilon,
            entropy_bonus=self.entropy_coeff > 0,
            entropy_coeff=self.entropy_coeff if self.entropy_coeff > 0 else None,
            critic_coeff=None,
            normalize_advantage=False,
            reduction="none",
            functional=False,
        )
        self.__dict__["clip_loss"] = clip
        self.actor_optimizer = torch.optim.Adam(self.actor_network.parameters(), lr=self.lr, foreach=True)

    @property
    def out_keys(self) -> list:
        """What :meth:`forward` returns."""
        return ["loss_objective", "loss_entropy", "clip_fraction", "kl_approx", "entropy"]

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(clip_epsilon={self.clip_epsilon}, entropy_coeff={self.entropy_coeff}, "
            f"lr={self.lr}, epochs={self.epochs}, minibatch={self.minibatch}, max_grad_norm={self.max_grad_norm}, "
            f"target_kl={self.target_kl}, gamma={self.gamma}, lmbda={self.lmbda}, "
            f"bootstrap_truncated={self.bootstrap_truncated}, critic_epochs={self.critic_epochs}, "
            f"critic_minibatch={self.critic_minibatch})"
        )

    # -- checkpointing ----------------------------------------------------------------
    def get_extra_state(self) -> dict:
        """Both optimisers' states (the networks and the critic's scale are in ``state_dict()`` itself)."""
        return {**super().get_extra_state(), "actor_optimizer": self.actor_optimizer.state_dict()}

    def set_extra_state(self, state: dict) -> None:
        if not isinstance(state, dict) or "actor_optimizer" not in state:
            raise ValueError("state must hold 'actor_optimizer' and 'critic_optimizer' (a PPOLoss extra state)")
        super().set_extra_state(state)
        self.actor_optimizer.load_state_dict(state["actor_optimizer"])

    # -- policy ----------------------------------------------------------------------
    def _ppo_batch(self, tensordict: TensorDictBase) -> TensorDictBase:
        """What ClipPPOLoss reads, flat: the actor's inputs, the action, its log-probability under the behaviour
        policy, the normalised advantage (``[N, 1]``), and the weight where there is one."""
        keys = self.tensor_keys
        has_weight = keys.weight in tensordict.keys(True)
        td = (
            tensordict.select(
                *self.actor_network.in_keys,
                *self.actor_network.dist_params_keys,
                keys.action,
                keys.advantage,
                *([keys.weight] if has_weight else []),
            )
            .reshape(-1)
            .detach()
        )
        old = self.actor_network.build_dist_from_params(td.select(*self.actor_network.dist_params_keys))
        out = td.select(*self.actor_network.in_keys, keys.action, *([keys.weight] if has_weight else []))
        out.set(self.clip_loss.tensor_keys.sample_log_prob, self._log_prob(old, td.get(keys.action)).detach())
        out.set(self.clip_loss.tensor_keys.advantage, self.policy_advantage(td).detach().reshape(-1, 1))
        return out, old

    def _minibatch_loss(self, mb: TensorDictBase) -> tuple[torch.Tensor, TensorDict]:
        out = self.clip_loss(mb)
        terms = out.get("loss_objective").reshape(-1)
        weight = mb.get(self.tensor_keys.weight, None)
        objective = (terms * weight.reshape(-1)).mean() if weight is not None else terms.mean()
        loss = objective
        if self.entropy_coeff > 0:
            loss = loss + out.get("loss_entropy").reshape(-1).mean()
        return loss, out

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        """ClipPPOLoss's terms on the batch, reduced as :meth:`update_policy` reduces them, without stepping."""
        td, _ = self._ppo_batch(tensordict)
        loss, out = self._minibatch_loss(td)
        result = TensorDict(
            {"loss_objective": loss, "clip_fraction": out.get("clip_fraction"), "kl_approx": out.get("kl_approx")},
            batch_size=[],
        )
        if "entropy" in out.keys():
            result.set("entropy", out.get("entropy"))
            result.set("loss_entropy", out.get("loss_entropy").reshape(-1).mean())
        return result

    def update_policy(self, tensordict: TensorDictBase, generator: torch.Generator | None = None) -> dict[str, float]:
        """The epochs of minibatch steps on the policy batch, in place; returns :attr:`metrics_columns`:
        ``kl`` (mean KL(π_old ‖ π) over the batch after the update), ``clip_fraction`` (the share of clipped
        ratios over the last epoch's minibatches), ``entropy`` (the policy's mean entropy on the batch after the
        update) and ``epochs`` (run, fewer than ``epochs`` after a KL stop). ``generator`` shuffles the minibatches.
        """
        td, old = self._ppo_batch(tensordict)
        n = td.shape[0]
        params = [p for p in self.actor_network.parameters() if p.requires_grad]
        inputs = td.select(*self.actor_network.in_keys)
        epochs_run, clipped = 0, []
        kl = torch.zeros(())
        for _ in range(self.epochs):
            perm = torch.randperm(n, generator=generator)
            clipped = []
            for i in range(0, n, self.minibatch):
                loss, out = self._minibatch_loss(td[perm[i : i + self.minibatch]])
                self.actor_optimizer.zero_grad()
                loss.backward()
                if self.max_grad_norm is not None:
                    torch.nn.utils.clip_grad_norm_(params, self.max_grad_norm)
                self.actor_optimizer.step()
                clipped.append(float(out.get("clip_fraction")))
            epochs_run += 1
            with torch.no_grad():
                kl = self._kl(old, self.actor_network.get_dist(inputs.copy())).mean()
            if self.target_kl is not None and kl > 1.5 * self.target_kl:
                break
        with torch.no_grad():
            new = self.actor_network.get_dist(inputs.copy())
            try:
                entropy = float(new.entropy().mean())
            except NotImplementedError:
                entropy = math.nan
        return {
            "kl": float(kl),
            "clip_fraction": sum(clipped) / max(len(clipped), 1),
            "entropy": entropy,
            "epochs": float(epochs_run),
        }
