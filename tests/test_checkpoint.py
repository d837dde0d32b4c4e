"""torchrl_fpo.checkpoint: reading one component's saved state back."""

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
