"""torchrl_fpo.runs: reading one component's saved state back, and a BO run's GP data."""

import pytest
import torch


def test_read_component_state_gives_one_components_saved_state(tmp_path):
    """One component's state from a run's newest checkpoint, without building the run; clear errors otherwise."""
    from torchrl_fpo.runs import RunCheckpointer, read_component_state

    class Part:
        def __init__(self, value):
            self.value = value

        def state_dict(self):
            return {"X": torch.full((3, 2), float(self.value)), "n": self.value}

        def load_state_dict(self, state):
            self.value = state["n"]

    with pytest.raises(FileNotFoundError, match="has no checkpoint"):
        read_component_state(tmp_path, "schedule")
    parts = {"schedule": Part(1), "other": Part(7)}
    ck = RunCheckpointer(tmp_path / "checkpoints", parts)
    ck.save(10)
    parts["schedule"].value = 2
    ck.save(20)
    step, state = read_component_state(tmp_path, "schedule")
    assert step == 20 and state["n"] == 2 and torch.equal(state["X"], torch.full((3, 2), 2.0))
    with pytest.raises(KeyError, match="no component 'critic'"):
        read_component_state(tmp_path, "critic")


def _schedule_state(n=5, psi_dim=2, fingerprint_dim=1):
    g = torch.Generator().manual_seed(0)
    return {
        "X": torch.rand(n, psi_dim + 1 + 2 * fingerprint_dim, generator=g, dtype=torch.float64),
        "Y": torch.rand(n, generator=g, dtype=torch.float64),
        "layout": [psi_dim, fingerprint_dim],
        "generator": torch.Generator().get_state(),
        "gp": None,
    }


def test_bo_data_round_trip_and_checkpoint_fallback(tmp_path):
    """bo_data.pt holds X, Y and the layout of a schedule's state, read back exactly; without it the newest
    checkpoint's schedule state is read; a run with neither, or a schedule without GP data, gives None."""
    from torchrl_fpo.runs import RunCheckpointer, load_bo_data, save_bo_data

    state = _schedule_state()
    assert load_bo_data(tmp_path) is None
    assert save_bo_data(tmp_path, {"generator": state["generator"]}) is None  # Naive, Random: nothing written
    assert save_bo_data(tmp_path, {**state, "layout": None}) is None  # a BO schedule before its first point
    assert not (tmp_path / "bo_data.pt").exists()

    class Schedule:
        def state_dict(self):
            return state

        def load_state_dict(self, s):
            pass

    RunCheckpointer(tmp_path / "checkpoints", {"schedule": Schedule()}).save(5)
    from_checkpoint = load_bo_data(tmp_path)
    assert torch.equal(from_checkpoint["X"], state["X"]) and from_checkpoint["layout"] == [2, 1]

    path = save_bo_data(tmp_path, state)
    assert path == tmp_path / "bo_data.pt"
    assert set(torch.load(path, weights_only=True)) == {"X", "Y", "layout"}  # tensors only, no generator
    other = _schedule_state(n=7)
    other["X"] = other["X"] + 1.0
    save_bo_data(tmp_path, other)  # the file wins over the checkpoint
    data = load_bo_data(tmp_path)
    assert torch.equal(data["X"], other["X"]) and torch.equal(data["Y"], other["Y"]) and data["layout"] == [2, 1]


@pytest.mark.parametrize(
    "data,message",
    [
        ({"X": torch.zeros(3, 5), "Y": torch.zeros(3)}, "keys X, Y, layout"),
        ([1, 2], "keys X, Y, layout"),
        ({"X": torch.zeros(3, 5), "Y": torch.zeros(4), "layout": torch.tensor([2, 1])}, r"X of shape \(n, d\)"),
        ({"X": torch.zeros(3, 5), "Y": torch.zeros(3, 1), "layout": torch.tensor([2, 1])}, r"Y of shape \(n,\)"),
        ({"X": torch.zeros(3, 6), "Y": torch.zeros(3), "layout": torch.tensor([2, 1])}, "X has 6 columns"),
    ],
)
def test_a_malformed_bo_data_file_is_named(tmp_path, data, message):
    from torchrl_fpo.runs import load_bo_data

    torch.save(data, tmp_path / "bo_data.pt")
    with pytest.raises(ValueError, match=message) as info:
        load_bo_data(tmp_path)
    assert "bo_data.pt" in str(info.value)


class _Part:
    """A component with a tensor and a number; its ``load_state_dict`` raises for a state whose number is in
    ``refuse``."""

    def __init__(self, value, refuse=()):
        self.value, self.refuse = value, set(refuse)
        self.t = torch.full((3,), float(value))

    def state_dict(self):
        return {"t": self.t.clone(), "n": self.value}

    def load_state_dict(self, state):
        if state["n"] in self.refuse:
            raise RuntimeError(f"this part cannot take n = {state['n']}")
        self.value, self.t = state["n"], state["t"].clone()


def test_a_pickle_sidecar_in_a_checkpoint_is_refused_and_never_unpickled(tmp_path, crafted):
    """A non-tensor entry with a pickled sidecar, added to a component of a real checkpoint: TorchRL's own loader
    would unpickle it (the marker appears: the payload is live); every reader here refuses it by file and entry,
    and the marker never appears."""
    import shutil

    from torchrl.checkpoint import Checkpoint, StateDictCheckpointAdapter

    from torchrl_fpo.runs import RunCheckpointer, UnsafeFileError, load_bo_data, read_component_state

    parts = {"schedule": _Part(1), "other": _Part(2)}
    ck = RunCheckpointer(tmp_path / "run" / "checkpoints", parts)
    path = ck.save(10)
    crafted.pickle_in_checkpoint(path, "schedule")

    live = tmp_path / "live.torchrl"
    shutil.copy(path, live)
    plain = Checkpoint(format="archive", strict="error")
    for name in ("schedule", "other"):
        plain.register(name, _Part(0), adapter=StateDictCheckpointAdapter())
    with pytest.warns(FutureWarning):
        try:
            plain.load(live)
        except Exception:  # noqa: BLE001 - the schema does not name the entry; unpickling happened before
            pass
    assert crafted.marker.exists(), "the crafted payload must be live for this test to mean anything"
    crafted.marker.unlink()

    parts["schedule"].value = 5
    for read in (
        ck.load_latest,
        lambda: read_component_state(tmp_path / "run", "schedule"),
        lambda: load_bo_data(tmp_path / "run"),
    ):
        with pytest.raises(UnsafeFileError, match=r"checkpoint-000000000010\.torchrl.*'schedule'.*tensor_99999999"):
            read()
        assert not crafted.marker.exists()
    assert parts["schedule"].value == 5  # nothing was loaded


def test_a_checkpoint_that_is_a_folder_or_holds_a_torch_payload_is_refused(tmp_path):
    import zipfile

    from torchrl_fpo.runs import RunCheckpointer, UnsafeFileError

    ck = RunCheckpointer(tmp_path, {"part": _Part(1)})
    ck.path(3).mkdir(parents=True)
    with pytest.raises(UnsafeFileError, match="not a plain file"):
        ck.load_latest()
    ck.path(3).rmdir()
    path = ck.save(4)
    with zipfile.ZipFile(path) as z:
        entries = {n: z.read(n) for n in z.namelist()}
    manifest = __import__("json").loads(entries["manifest.json"])
    manifest["components"]["part"]["files"].append("state.pt")
    entries["manifest.json"] = __import__("json").dumps(manifest).encode()
    entries[manifest["components"]["part"]["path"] + "/state.pt"] = b"not read"
    with zipfile.ZipFile(path, "w") as z:
        for name, data in entries.items():
            z.writestr(name, data)
    with pytest.raises(UnsafeFileError, match="'part'.*'state.pt' is not one of the tensor or JSON files"):
        ck.load_latest()


def test_loading_is_all_or_nothing(tmp_path):
    """A checkpoint one component cannot take (the last one applied): every component is put back as it was and
    the previous checkpoint is loaded whole; with no loadable checkpoint, every component (and the global RNG)
    keeps the state it had before the call."""
    from torchrl_fpo.runs import RunCheckpointer

    first, second = _Part(1), _Part(10)
    ck = RunCheckpointer(tmp_path, {"a": first, "b": second})
    ck.save(1)
    first.value, first.t, second.value = 2, torch.full((3,), 2.0), 20
    ck.save(2)

    a, b = _Part(0), _Part(0, refuse={20})
    with pytest.warns(RuntimeWarning, match="checkpoint-000000000002.*could not be loaded"):
        assert RunCheckpointer(tmp_path, {"a": a, "b": b}).load_latest() == 1
    assert (a.value, b.value) == (1, 10) and torch.equal(a.t, torch.full((3,), 1.0))

    a, b = _Part(0), _Part(0, refuse={10, 20})
    torch.manual_seed(123)
    rng_before = torch.get_rng_state()
    with pytest.warns(RuntimeWarning):
        assert RunCheckpointer(tmp_path, {"a": a, "b": b}).load_latest() is None
    assert a.value == 0 and torch.equal(a.t, torch.zeros(3)), "a was loaded, then put back"
    assert torch.equal(torch.get_rng_state(), rng_before)


def test_a_checkpoint_of_another_config_is_refused_naming_the_keys(tmp_path):
    from torchrl_fpo.runs import CheckpointConfigError, RunCheckpointer

    config = {"seed": 0, "optimizer": {"max_kl": 0.01, "gamma": 0.99}}
    RunCheckpointer(tmp_path, {"p": _Part(1)}, config={**config, "optimizer": {"max_kl": 0.05, "gamma": 0.99}}).save(3)
    part = _Part(7)
    with pytest.raises(CheckpointConfigError, match=r"optimizer\.max_kl: 0\.05 \(checkpoint\) vs 0\.01 \(this run\)"):
        RunCheckpointer(tmp_path, {"p": part}, config=config).load_latest()
    assert part.value == 7
    assert (
        RunCheckpointer(
            tmp_path, {"p": part}, config={**config, "optimizer": {"max_kl": 0.05, "gamma": 0.99}}
        ).load_latest()
        == 3
        and part.value == 1
    )
    legacy = tmp_path / "legacy"
    RunCheckpointer(legacy, {"p": _Part(4)}).save(1)  # written without a config: accepted
    assert RunCheckpointer(legacy, {"p": part}, config=config).load_latest() == 1 and part.value == 4


def test_crafted_pt_files_are_refused_by_name(tmp_path, crafted):
    """A policy or GP-data file whose pickle would run code: refused under weights_only, named, nothing runs."""
    from torchrl_fpo.runs import UnsafeFileError, load_bo_data

    crafted.pickle_pt(tmp_path / "bo_data.pt")
    with pytest.raises(UnsafeFileError, match=r"bo_data\.pt: not GP data"):
        load_bo_data(tmp_path)
    assert not crafted.marker.exists()


@pytest.mark.filterwarnings("ignore:A lambda function was passed to ParallelEnv")
@pytest.mark.parametrize("batched", ["serial", "parallel"])
def test_load_policy_on_a_users_task_built_as_a_batched_torchrl_env(tmp_path, batched):
    """A registered task whose build returns a SerialEnv / ParallelEnv (which start at their first reset and
    refuse to close before): load_policy builds it for the actor's shapes and closes it cleanly."""
    import yaml
    from torchrl.envs import ParallelEnv, SerialEnv

    from torchrl_fpo.envs import ENV_REGISTRY, make_env, register_env
    from torchrl_fpo.envs.registry import EnvSpec
    from torchrl_fpo.models import make_actor
    from torchrl_fpo.runs import load_policy, save_policy

    cliff = ENV_REGISTRY["cliff_walker"]
    cls = SerialEnv if batched == "serial" else ParallelEnv
    name = f"{batched}_cliff"
    register_env(
        EnvSpec(
            name,
            lambda b, seed, **kw: cls(b, lambda: cliff.build(1, seed, **kw)),
            cliff.make_variable,
            dict(cliff.defaults),
        ),
        replace=True,
    )
    try:
        env, _ = make_env(name, 1)
        actor = make_actor(env, hidden=[8])
        if batched == "parallel":
            env.close(raise_if_closed=False)
        save_policy(actor, tmp_path / "final_policy.pt")
        config = {
            "env": {"name": name, "options": {"horizon": 100}, "policy": {"hidden": [8]}},
            "trpo": {"init_log_std": 0.0, "obs_norm": False, "obs_norm_clip": 10.0},
        }
        (tmp_path / "config.yaml").write_text(yaml.safe_dump(config))
        loaded = load_policy(tmp_path)
        assert all(torch.equal(a, b) for a, b in zip(loaded.state_dict().values(), actor.state_dict().values()))
    finally:
        del ENV_REGISTRY[name]


def test_the_run_lock_is_exclusive_names_its_holder_and_is_released(tmp_path):
    import os

    from torchrl_fpo.runs import RunLock, RunLockedError

    with RunLock(tmp_path / "run"):
        with pytest.raises(RunLockedError, match=rf"in use by another process \(PID {os.getpid()}\)"):
            RunLock(tmp_path / "run").acquire()
    with RunLock(tmp_path / "run"):  # released on exit: taken again
        pass


@pytest.mark.parametrize(
    "entry,value",
    [
        ("_class", "os:system"),  # tensordict >= 0.15 reads the class to build from here
        ("_class", "tensordict:LazyStackedTensorDict"),
        ("_format_version", 2),
    ],
)
def test_a_meta_json_naming_another_class_or_format_is_refused(tmp_path, crafted, entry, value):
    """The format entries tensordict 0.15 writes are accepted only with a plain TensorDict's values: another class
    (which the loader would import and build) or an unknown layout version is refused by file and entry."""
    from torchrl_fpo.runs import RunCheckpointer, UnsafeFileError

    parts = {"schedule": _Part(1), "other": _Part(2)}
    ck = RunCheckpointer(tmp_path / "run" / "checkpoints", parts)
    path = ck.save(10)
    ck.load_latest()  # as written, whichever tensordict wrote it: loads
    crafted.meta_in_checkpoint(path, "schedule", **{entry: value})
    parts["schedule"].value = 5
    with pytest.raises(UnsafeFileError, match=rf"checkpoint-000000000010\.torchrl.*'schedule'.*{entry}"):
        ck.load_latest()
    assert parts["schedule"].value == 5
