import pytest
import torch
from tensordict import TensorDict

from torchrl_fpo.fingerprints import STD_FLOOR, action_fingerprint, gaussian_fingerprint, state_fingerprint


def test_known_moments_with_masked_steps():
    # two rollouts of 4 steps, 2-D observations; rollout 1 ends after 2 steps (steps 2, 3 are padding)
    obs = torch.tensor(
        [
            [[1.0, 10.0], [3.0, 10.0], [5.0, 10.0], [7.0, 10.0]],
            [[2.0, 20.0], [4.0, 30.0], [99.0, 99.0], [-99.0, -99.0]],
        ]
    )
    mask = torch.tensor([[True, True, True, True], [True, True, False, False]])
    td = TensorDict({"observation": obs, "action": obs[..., :1] * 2, "mask": mask}, [2, 4])
    fgp = state_fingerprint(td)
    valid = torch.tensor(
        [[1.0, 10.0], [3.0, 10.0], [5.0, 10.0], [7.0, 10.0], [2.0, 20.0], [4.0, 30.0]], dtype=torch.float64
    )
    assert fgp.dtype == torch.float64 and fgp.shape == (4,)
    assert torch.allclose(fgp[:2], valid.mean(0))
    assert torch.allclose(fgp[2:], valid.std(0, unbiased=False))
    # by hand: dim 0 values 1,3,5,7,2,4 → mean 11/3
    assert fgp[0].item() == pytest.approx(22 / 6)
    a = action_fingerprint(td)
    assert torch.allclose(a, torch.stack([valid[:, 0].mean() * 2, valid[:, 0].std(unbiased=False) * 2]))


def test_std_is_floored_and_flat_batches_work():
    td = TensorDict({"observation": torch.full((5, 1), 0.3)}, [5])  # no mask: all valid
    fgp = state_fingerprint(td)
    assert fgp[0].item() == pytest.approx(0.3) and fgp[1].item() == STD_FLOOR


def test_errors():
    td = TensorDict({"observation": torch.zeros(2, 3, 1), "mask": torch.zeros(2, 3, dtype=torch.bool)}, [2, 3])
    with pytest.raises(ValueError, match="no valid steps"):
        state_fingerprint(td)
    with pytest.raises(KeyError, match="action"):
        action_fingerprint(td)
    with pytest.raises(KeyError, match="obs"):
        gaussian_fingerprint(td, "obs")
