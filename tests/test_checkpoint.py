"""torchrl_fpo.checkpoint: reading one component's saved state back, and a BO run's GP data."""

import pytest
import torch


def test_read_component_state_gives_one_components_saved_state(tmp_path):
    """One component's state from a run's newest checkpoint, without building the run; clear errors otherwise."""
    from torchrl_fpo.checkpoint import RunCheckpointer, read_component_state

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
    return {"X": torch.rand(n, psi_dim + 1 + 2 * fingerprint_dim, generator=g, dtype=torch.float64),
            "Y": torch.rand(n, generator=g, dtype=torch.float64), "layout": [psi_dim, fingerprint_dim],
            "generator": torch.Generator().get_state(), "gp": None}


def test_bo_data_round_trip_and_checkpoint_fallback(tmp_path):
    """bo_data.pt holds X, Y and the layout of a schedule's state, read back exactly; without it the newest
    checkpoint's schedule state is read; a run with neither, or a schedule without GP data, gives None."""
    from torchrl_fpo.checkpoint import RunCheckpointer, load_bo_data, save_bo_data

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


@pytest.mark.parametrize("data,message", [
    ({"X": torch.zeros(3, 5), "Y": torch.zeros(3)}, "keys X, Y, layout"),
    ([1, 2], "keys X, Y, layout"),
    ({"X": torch.zeros(3, 5), "Y": torch.zeros(4), "layout": torch.tensor([2, 1])}, r"X of shape \(n, d\)"),
    ({"X": torch.zeros(3, 5), "Y": torch.zeros(3, 1), "layout": torch.tensor([2, 1])}, r"Y of shape \(n,\)"),
    ({"X": torch.zeros(3, 6), "Y": torch.zeros(3), "layout": torch.tensor([2, 1])}, "X has 6 columns"),
])
def test_a_malformed_bo_data_file_is_named(tmp_path, data, message):
    from torchrl_fpo.checkpoint import load_bo_data

    torch.save(data, tmp_path / "bo_data.pt")
    with pytest.raises(ValueError, match=message) as info:
        load_bo_data(tmp_path)
    assert "bo_data.pt" in str(info.value)
