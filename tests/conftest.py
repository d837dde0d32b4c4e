"""Shared fixtures: small cliff walkers, a fake env whose return is a known function of θ, fake finished runs."""

from __future__ import annotations

import json
import os
import warnings
from pathlib import Path
from typing import Callable

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from torchrl_fpo.envs import CliffWalkerEnv
from torchrl_fpo.protocols import PerThetaDiagnostic
from torchrl_fpo.variables import BetaVariable

# One intra-op thread per test process: `make test` runs one pytest-xdist worker per core, and torch's default of
# a thread per core in every worker oversubscribes the cores (on two cores the default suite took 11 min 8 s that
# way, 8 min 21 s with one thread each). Recipes the tests start as subprocesses inherit the variable.
os.environ.setdefault("OMP_NUM_THREADS", "1")
torch.set_num_threads(1)


def _mujoco_warning(message: str) -> None:
    warnings.warn(f"MuJoCo (outside the package's env builds): {message.strip()}", RuntimeWarning, stacklevel=2)


# MuJoCo's default handler appends every warning to MUJOCO_LOG.TXT in the working directory. The package's own
# env builds issue them as Python warnings already; models the tests build directly through gymnasium (the bare
# physics references of the benchmarks) would leave the file behind: here they warn instead.
try:
    import mujoco

    mujoco.set_mju_user_warning(_mujoco_warning)
except ImportError:  # the mujoco extra is not installed
    pass


class ThetaReturnEnv(EnvBase):
    """A one-step env: the only transition has reward ``f(θ)`` and terminates.

    So the return of every episode is exactly ``f(θ)``, whatever the policy does.
    """

    _batch_locked = True

    def __init__(
        self, batch_size: int, f: Callable[[torch.Tensor], torch.Tensor], episode_len: int = 1, theta_dim: int = 1
    ):
        super().__init__(batch_size=torch.Size([batch_size]))
        self.f = f
        self.episode_len = episode_len
        self.theta_dim = theta_dim
        B = self.batch_size
        self.observation_spec = Composite(
            observation=Unbounded((*B, 1)), theta=Unbounded((*B, theta_dim)), t=Unbounded((*B, 1)), shape=B
        )
        self.state_spec = Composite(theta=Unbounded((*B, theta_dim)), shape=B)
        self.action_spec = Unbounded((*B, 1))
        self.reward_spec = Unbounded((*B, 1))
        flag = Categorical(2, (*B, 1), dtype=torch.bool)
        self.done_spec = Composite(done=flag.clone(), terminated=flag.clone(), truncated=flag.clone(), shape=B)

    def _reset(self, td, **kw):
        B = self.batch_size
        theta = td.get("theta") if td is not None and "theta" in td.keys() else torch.zeros(*B, self.theta_dim)
        z = torch.zeros(*B, 1, dtype=torch.bool)
        return TensorDict(
            {
                "observation": torch.zeros(*B, 1),
                "theta": theta.clone(),
                "t": torch.zeros(*B, 1),
                "done": z,
                "terminated": z.clone(),
                "truncated": z.clone(),
            },
            B,
        )

    def _step(self, td):
        t = td.get("t") + 1
        last = t >= self.episode_len
        reward = torch.where(last, self.f(td.get("theta").to(torch.float64)).to(torch.float32), torch.zeros_like(t))
        return TensorDict(
            {
                "observation": td.get("observation"),
                "theta": td.get("theta"),
                "t": t,
                "reward": reward,
                "done": last,
                "terminated": last,
                "truncated": torch.zeros_like(last),
            },
            self.batch_size,
        )

    def _set_seed(self, seed):
        pass


class LengthVelocityEnv(ThetaReturnEnv):
    """Episodes of length θ (an integer θ), reward 1 per step, forward velocity t at step t (declared as the
    per-θ figure ``v``)."""

    per_theta_diagnostics = (PerThetaDiagnostic("v", "x_velocity", "step_mean"),)

    def __init__(self, batch_size):
        super().__init__(batch_size, lambda t: t, episode_len=0)
        self.observation_spec["x_velocity"] = Unbounded((*self.batch_size, 1))

    def _reset(self, td, **kw):
        return super()._reset(td, **kw).set("x_velocity", torch.zeros(*self.batch_size, 1))

    def _step(self, td):
        t = td.get("t") + 1
        last = t >= td.get("theta")
        return TensorDict(
            {
                "observation": td.get("observation"),
                "theta": td.get("theta"),
                "t": t,
                "x_velocity": t,
                "reward": torch.ones_like(t),
                "done": last,
                "terminated": last,
                "truncated": torch.zeros_like(last),
            },
            self.batch_size,
        )


class NoThetaEnv(ThetaReturnEnv):
    """A ThetaReturnEnv that does not declare θ (neither read at reset nor in its outputs)."""

    def __init__(self, batch_size):
        super().__init__(batch_size, lambda th: th, episode_len=3)
        del self.observation_spec["theta"]
        del self.state_spec["theta"]


class RenamedThetaEnv(EnvBase):
    """A one-step env that reads θ from ``"mass"`` (not ``"theta"``); its return is ``f(mass)``."""

    _batch_locked = True

    def __init__(self, batch_size: int, f: Callable[[torch.Tensor], torch.Tensor]):
        super().__init__(batch_size=torch.Size([batch_size]))
        self.f = f
        B = self.batch_size
        self.observation_spec = Composite(observation=Unbounded((*B, 1)), mass=Unbounded((*B, 1)), shape=B)
        self.state_spec = Composite(mass=Unbounded((*B, 1)), shape=B)
        self.action_spec = Unbounded((*B, 1))
        self.reward_spec = Unbounded((*B, 1))
        flag = Categorical(2, (*B, 1), dtype=torch.bool)
        self.done_spec = Composite(done=flag.clone(), terminated=flag.clone(), truncated=flag.clone(), shape=B)

    def _reset(self, td, **kw):
        B = self.batch_size
        z = torch.zeros(*B, 1, dtype=torch.bool)
        return TensorDict(
            {
                "observation": torch.zeros(*B, 1),
                "mass": td.get("mass").clone(),
                "done": z,
                "terminated": z.clone(),
                "truncated": z.clone(),
            },
            B,
        )

    def _step(self, td):
        done = torch.ones(*self.batch_size, 1, dtype=torch.bool)
        return TensorDict(
            {
                "observation": td.get("observation"),
                "mass": td.get("mass"),
                "reward": self.f(td.get("mass").to(torch.float64)).to(torch.float32),
                "done": done,
                "terminated": done.clone(),
                "truncated": torch.zeros_like(done),
            },
            self.batch_size,
        )

    def _set_seed(self, seed):
        pass


class NoisyThetaEnv(ThetaReturnEnv):
    """A one-step env whose reward is ``f(θ) + action`` (a scalar action): with a stochastic policy the return
    carries the policy's noise."""

    def _step(self, td):
        done = torch.ones(*self.batch_size, 1, dtype=torch.bool)
        reward = self.f(td.get("theta").to(torch.float64)).to(torch.float32) + td.get("action")
        return TensorDict(
            {
                "observation": td.get("observation"),
                "theta": td.get("theta"),
                "t": td.get("t") + 1,
                "reward": reward,
                "done": done,
                "terminated": done.clone(),
                "truncated": torch.zeros_like(done),
            },
            self.batch_size,
        )


@pytest.fixture
def noisy_theta_env():
    """``make(batch_size, f, theta_dim)``: every return is ``f(θ) + action``."""
    return lambda batch_size, f, theta_dim=1: NoisyThetaEnv(batch_size, f, theta_dim=theta_dim)


@pytest.fixture
def renamed_theta_env():
    """``make(batch_size, f)``: an env that reads θ from the key ``"mass"``, every return ``f(mass)``."""
    return RenamedThetaEnv


@pytest.fixture
def length_velocity_env():
    """``make(batch_size)``: episodes of length θ (an integer θ), reward 1 per step, forward velocity t at step t."""
    return LengthVelocityEnv


@pytest.fixture
def no_theta_env():
    """``make(batch_size)``: an env that ignores θ (not in its state spec)."""
    return NoThetaEnv


class QuadraticThetaEnv(ThetaReturnEnv):
    """A one-step env with a scalar action: reward ``−(a − θ)²``, so E_θ[R] is best at ``a = E[θ]``
    (the observation is 1, so a linear policy's action is its weight plus its bias)."""

    def __init__(self, batch_size: int):
        super().__init__(batch_size, lambda th: th)

    def _reset(self, td, **kw):
        return super()._reset(td, **kw).set("observation", torch.ones(*self.batch_size, 1))

    def _step(self, td):
        done = torch.ones(*self.batch_size, 1, dtype=torch.bool)
        reward = -((td.get("action") - td.get("theta")) ** 2)
        return TensorDict(
            {
                "observation": td.get("observation"),
                "theta": td.get("theta"),
                "reward": reward,
                "done": done,
                "terminated": done.clone(),
                "truncated": torch.zeros_like(done),
            },
            self.batch_size,
        )

    def _set_seed(self, seed):
        pass


class ThetaLengthEnv(ThetaReturnEnv):
    """One row whose episode lasts ``1 + θ`` steps (θ a whole number), counting the steps it is asked for."""

    def __init__(self, log: list):
        super().__init__(1, lambda th: th)
        self.log = log

    def _reset(self, td, **kw):
        out = super()._reset(td, **kw)
        self.episode_len = 1 + int(out.get("theta").item())
        return out

    def _step(self, td):
        self.log.append(int(td.get("theta").item()))
        return super()._step(td)


@pytest.fixture
def theta_length_env():
    """``make(log) -> ThetaLengthEnv``: each step the env takes appends its θ to ``log``."""
    return ThetaLengthEnv


@pytest.fixture
def quadratic_theta_env():
    """``make(batch_size)`` of :class:`QuadraticThetaEnv`."""
    return QuadraticThetaEnv


@pytest.fixture
def theta_return_env():
    """``make(batch_size, f, theta_dim=1, episode_len=1)``: a :class:`ThetaReturnEnv` whose every episode
    returns ``f(θ)`` (``f`` maps ``[B, theta_dim]`` float64 to ``[B, 1]``)."""

    def make(batch_size, f, theta_dim=1, episode_len=1):
        return ThetaReturnEnv(batch_size, f, episode_len=episode_len, theta_dim=theta_dim)

    return make


@pytest.fixture
def beta21():
    return BetaVariable((2.0, 1.0))


@pytest.fixture
def cliff4():
    return CliffWalkerEnv(4, seed=0)


class NaNRewardCliffWalker(CliffWalkerEnv):
    """A cliff walker whose reward turns NaN once a row passes ``s > nan_above`` (a simulator that blew up)."""

    def __init__(self, *args, nan_above: float = 0.3, **kwargs):
        super().__init__(*args, **kwargs)
        self.nan_above = nan_above

    def _step(self, tensordict):
        out = super()._step(tensordict)
        r = out.get("reward")
        out.set("reward", torch.where(out.get("observation") > self.nan_above, torch.full_like(r, float("nan")), r))
        return out


@pytest.fixture
def nan_reward_cliff():
    """``make(batch_size)``: a batched cliff walker with NaN rewards past s = 0.3, as an env factory."""
    return lambda batch_size, **kw: NaNRewardCliffWalker(batch_size, **kw)


def _set_pendulum_mass(pendulum, theta):
    pendulum.m = 0.5 + float(theta)


@pytest.fixture
def pendulum_maker():
    """``make()``: one gymnasium Pendulum-v1 through TorchRL's GymEnv whose mass is 0.5 + θ (SetThetaAtReset)."""
    from torchrl.envs import GymEnv, TransformedEnv

    from torchrl_fpo.adapters import SetThetaAtReset

    def make():
        return TransformedEnv(GymEnv("Pendulum-v1"), SetThetaAtReset(_set_pendulum_mass))

    return make


def _write_fake_run(
    folder: Path,
    method: str,
    seed: int,
    curve: list,
    final: float | None = None,
    mean_action: float | None = None,
    wall_s: float = 10.0,
    config: dict | None = None,
) -> Path:
    """A finished run as the report reads it: ``folder/<method>/seed<seed>`` with summary.json and metrics.csv.

    ``curve`` is J per iteration (a "nan" entry for an iteration without an estimate); ``final`` defaults to the
    curve's last value and ``mean_action`` to ``final``; ``config``, when given, is the summary's resolved config.
    """
    d = folder / method / f"seed{seed}"
    d.mkdir(parents=True)
    final = float(curve[-1]) if final is None else final
    summary = {
        "env": "cliff_walker",
        "method": method,
        "seed": seed,
        "iterations": len(curve),
        "env_steps": 100,
        "final_J": final,
        "final_J_mean_action": final if mean_action is None else mean_action,
        "wall_s": wall_s,
    }
    if config is not None:
        summary["config"] = config
    (d / "summary.json").write_text(json.dumps(summary))
    (d / "metrics.csv").write_text("iteration,J\n" + "".join(f"{i + 1},{j}\n" for i, j in enumerate(curve)))
    return d


@pytest.fixture
def fake_run():
    """``fake_run(folder, method, seed, curve, final=None, mean_action=None, wall_s=10.0, config=None)``: writes a
    finished run's summary.json and metrics.csv under ``folder/<method>/seed<seed>`` and returns that folder."""
    return _write_fake_run


class _TouchOnUnpickle:
    """Unpickling this object creates the file ``marker``: a stand-in for code a crafted file would run."""

    def __init__(self, marker: Path):
        self.marker = str(marker)

    def __reduce__(self):
        return (Path.touch, (Path(self.marker),))


class CraftedPayloads:
    """Writes files a hostile run folder could hold; each would create ``marker`` if a reader executed it."""

    def __init__(self, marker: Path):
        self.marker = marker

    def pickle_in_checkpoint(self, checkpoint: Path, component: str) -> None:
        """Adds to ``component`` of a TorchRL checkpoint archive a non-tensor entry whose value is a pickled
        sidecar (``other.pickle``), listed in the manifest so the loader extracts it."""
        import tempfile
        import zipfile

        from tensordict import NonTensorData, TensorDict

        with tempfile.TemporaryDirectory() as tmp:
            TensorDict({"tensor_99999999": NonTensorData(_TouchOnUnpickle(self.marker))}, []).save(Path(tmp) / "td")
            extra = {
                p.relative_to(Path(tmp) / "td").as_posix(): p.read_bytes()
                for p in (Path(tmp) / "td").rglob("*")
                if p.is_file()
            }
        with zipfile.ZipFile(checkpoint) as z:
            entries = {n: z.read(n) for n in z.namelist()}
        manifest = json.loads(entries["manifest.json"])
        record = manifest["components"][component]
        meta = json.loads(entries[f"{record['path']}/state/meta.json"])
        meta["tensor_99999999"] = json.loads(extra.pop("meta.json"))["tensor_99999999"]
        entries[f"{record['path']}/state/meta.json"] = json.dumps(meta).encode()
        for rel, data in extra.items():
            entries[f"{record['path']}/state/{rel}"] = data
            record["files"].append(f"state/{rel}")
        entries["manifest.json"] = json.dumps(manifest).encode()
        self._rewrite(checkpoint, entries)

    def meta_in_checkpoint(self, checkpoint: Path, component: str, **entries_to_set) -> None:
        """Sets entries of ``component``'s ``state/meta.json`` in a TorchRL checkpoint archive (e.g. the class
        tensordict >= 0.15 would build the state as)."""
        import zipfile

        with zipfile.ZipFile(checkpoint) as z:
            entries = {n: z.read(n) for n in z.namelist()}
        record = json.loads(entries["manifest.json"])["components"][component]
        meta = json.loads(entries[f"{record['path']}/state/meta.json"])
        meta.update(entries_to_set)
        entries[f"{record['path']}/state/meta.json"] = json.dumps(meta).encode()
        self._rewrite(checkpoint, entries)

    @staticmethod
    def _rewrite(checkpoint: Path, entries: dict) -> None:
        import zipfile

        tmp_path = checkpoint.with_name(checkpoint.name + ".crafted")
        with zipfile.ZipFile(tmp_path, "w") as z:
            for name, data in entries.items():
                z.writestr(name, data)
        os.replace(tmp_path, checkpoint)

    def pickle_pt(self, path: Path) -> None:
        """A ``.pt`` file (``torch.save``) whose pickle runs code when loaded without ``weights_only``."""
        torch.save({"weight": _TouchOnUnpickle(self.marker)}, path)

    def module(self, folder: Path, name: str) -> Path:
        """A module ``name`` in ``folder`` that creates the marker when imported."""
        path = folder / f"{name}.py"
        path.write_text(f"from pathlib import Path\nPath({str(self.marker)!r}).touch()\n")
        return path


@pytest.fixture
def crafted(tmp_path):
    """:class:`CraftedPayloads` with its marker at ``tmp_path / "MARKER"`` (``crafted.marker``)."""
    return CraftedPayloads(tmp_path / "MARKER")
