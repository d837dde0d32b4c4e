"""Rollouts of a run folder's saved policies on fresh rows of its task: the velocities, the per-θ profile and
the action ratio a report or a diagnosis reads."""

from __future__ import annotations

from typing import Sequence

import numpy as np

__all__ = ["final_velocities", "final_theta_profile", "final_action_ratio"]


def _final_rollout(run: dict, theta, seed: int, file: str = "final_policy.pt"):
    """One batched rollout of a run's final policy (as trained, stochastic; ``file``: another policy of the run
    folder) on fresh rows of the run's task: ``theta`` is a ``K x m`` tensor (m episodes at each of K values);
    returns the ``K·m x T`` TensorDict with ``"mask"`` (:meth:`ExpectedReturn.rollout`), the noise seeded by the
    run's seed plus ``seed``."""
    from torchrl_fpo.envs import make_base_env
    from torchrl_fpo.evaluation import ExpectedReturn, close_env_if_started
    from torchrl_fpo.runs import load_policy

    cfg = run["config"]
    policy = load_policy(run["path"], file)  # first: it imports the modules that registered the run's task
    options = {
        k: (1 if k in ("num_workers", "num_threads", "num_processes") else v) for k, v in cfg["env"]["options"].items()
    }
    probe, variable = make_base_env(cfg["env"]["name"], 1, **options)
    close_env_if_started(probe)
    ev = ExpectedReturn(
        lambda b: make_base_env(cfg["env"]["name"], b, seed=int(run["seed"]) + seed, **options)[0],
        variable,
        max_steps=int(cfg["env"]["horizon"]),
        rollouts_per_node=int(theta.shape[1]),
    )
    try:
        return ev.rollout(policy, theta, int(run["seed"]) + seed)
    finally:
        ev.close()


def final_action_ratio(run: dict, observations: Sequence[float], file: str = "final_policy.pt") -> list[float]:
    """The final policy's mean action over its standard deviation, ``loc / scale``, at each of ``observations``
    (a scalar observation and action, e.g. the cliff walker's position): how far the Gaussian policy is from
    sampling an action of the other sign there (|ratio| ≥ 3: less than 0.14 % of its actions). ``file``: another
    policy of the run folder, e.g. ``checkpoint.policy_file(n)``, the one saved after update n."""
    import torch
    from tensordict import TensorDict

    from torchrl_fpo.runs import load_policy

    values = [float(o) for o in observations]
    if not values:
        raise ValueError("observations must name at least one value")
    policy = load_policy(run["path"], file)
    td = TensorDict({"observation": torch.tensor(values, dtype=torch.float32)[:, None]}, batch_size=[len(values)])
    try:
        with torch.no_grad():
            td = policy.module[0](td)
    except RuntimeError as err:
        raise ValueError(f"final_action_ratio needs a policy of a scalar observation: {err}") from err
    loc, scale = td.get("loc"), td.get("scale")
    if loc.shape != (len(values), 1):
        raise ValueError(
            f"final_action_ratio needs a scalar action, the policy's mean has shape {tuple(loc.shape[1:])}"
        )
    return (loc / scale).squeeze(-1).tolist()


def final_velocities(run: dict, theta: float, episodes: int = 5, seed: int = 70_000) -> np.ndarray:
    """Forward velocities of every step of ``episodes`` episodes of a run's final policy (as trained,
    stochastic) at θ = ``theta``, on fresh rows of the run's task (``x_velocity``, the MuJoCo tasks)."""
    import torch

    td = _final_rollout(run, torch.full((1, episodes), float(theta)), seed)
    if ("next", "x_velocity") not in td.keys(True):
        raise ValueError(f"the task {run['config']['env']['name']!r} does not report x_velocity")
    return td.get(("next", "x_velocity")).squeeze(-1)[td.get("mask")].numpy()


def final_theta_profile(
    run: dict, thetas: Sequence[float], episodes: int = 20, seed: int = 80_000, file: str = "final_policy.pt"
) -> list[dict]:
    """What a run's final policy (as trained, stochastic; ``file``: another policy of the run folder, e.g.
    ``checkpoint.policy_file(n)``) does at each θ of ``thetas`` (a scalar θ), over ``episodes`` fresh episodes
    each, all in one batched rollout.

    Returns, per θ: ``theta``; ``return``, the mean episode return; ``terminated``, the share of episodes
    that ended by termination rather than by the horizon (on the cliff walker: fell); ``length``, the mean
    episode length; and, for a one-dimensional observation, ``final_observation``, its mean at the last
    step of the episodes that were not terminated (on the cliff walker: where the walker stands when the
    horizon ends, the policy's chosen distance from the start; ``None`` when every episode terminated), and
    ``below_start``, the share of all the episodes whose last observation is below their first (on the cliff
    walker: walked away from the cliff, where every step's reward, the position, is negative).
    """
    import torch

    from torchrl_fpo.evaluation import ExpectedReturn

    values = [float(t) for t in thetas]
    if not values:
        raise ValueError("thetas must name at least one θ value")
    if not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be a positive int, got {episodes!r}")
    K = len(values)
    td = _final_rollout(
        run, torch.tensor(values, dtype=torch.float64)[:, None].expand(K, episodes).contiguous(), seed, file
    )
    mask = td.get("mask")
    returns = ExpectedReturn.episode_returns(td).reshape(K, episodes)
    length = mask.sum(1)  # the episode's steps: the mask covers the first episode of each row
    last = (length - 1).clamp(min=0)
    rows = torch.arange(mask.shape[0])
    terminated = td.get(("next", "terminated")).reshape(mask.shape)[rows, last]
    obs = td.get(("next", "observation"))
    final_obs = obs.reshape(*mask.shape, -1)[rows, last] if obs.shape[-1] == 1 else None
    first_obs = td.get("observation").reshape(*mask.shape, -1)[:, 0] if final_obs is not None else None
    out = []
    for k, theta in enumerate(values):
        sl = slice(k * episodes, (k + 1) * episodes)
        kept = ~terminated[sl]
        entry = {
            "theta": theta,
            "return": float(returns[k].mean()),
            "terminated": float(terminated[sl].double().mean()),
            "length": float(length[sl].double().mean()),
        }
        if final_obs is not None:
            entry["final_observation"] = float(final_obs[sl][kept].double().mean()) if kept.any() else None
            entry["below_start"] = float((final_obs[sl] < first_obs[sl]).double().mean())
        out.append(entry)
    return out
