import math

import numpy as np
import pytest
import torch

from torchrl_fpo.normalization import RunningObservationNorm, normalizers_of


def test_batches_merge_to_the_statistics_of_all_samples():
    g = torch.Generator().manual_seed(0)
    norm = RunningObservationNorm(3, clip=math.inf)
    parts = [
        torch.randn(n, 3, generator=g) * torch.tensor([1.0, 10.0, 0.1]) + torch.tensor([5.0, -2.0, 0.0])
        for n in (7, 1, 250, 40)
    ]
    for p in parts:
        norm.update(p)
    everything = torch.cat(parts).double().numpy()
    assert int(norm.count) == everything.shape[0]
    np.testing.assert_allclose(norm.mean.numpy(), everything.mean(0), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(norm.var.numpy(), everything.var(0), rtol=1e-10)  # population variance
    x = torch.randn(5, 3, generator=g)
    expected = (x.double().numpy() - everything.mean(0)) / np.sqrt(everything.var(0) + 1e-8)
    np.testing.assert_allclose(norm(x).numpy(), expected, rtol=1e-5, atol=1e-5)


def test_identity_before_any_update_and_clipping():
    norm = RunningObservationNorm(2, clip=3.0)
    x = torch.tensor([[0.5, -2.0]])
    assert torch.allclose(norm(x), x, atol=1e-6)
    norm.update(torch.tensor([[0.0, 0.0], [2.0, 2.0]]))  # mean 1, std 1
    assert torch.equal(norm(torch.tensor([[100.0, -100.0]])), torch.tensor([[3.0, -3.0]]))


def test_state_dict_restores_the_statistics_and_the_forward():
    a = RunningObservationNorm(4)
    a.update(torch.randn(100, 4) * 3 + 1)
    b = RunningObservationNorm(4)
    b.load_state_dict(a.state_dict())
    x = torch.randn(10, 4)
    assert torch.equal(a(x), b(x))
    assert set(a.state_dict()) == {"count", "mean", "var"}  # the float32 copies are derived, not saved


def test_bad_input_is_named():
    with pytest.raises(ValueError, match="dim must be a positive int"):
        RunningObservationNorm(0)
    with pytest.raises(ValueError, match="clip must be a number > 0"):
        RunningObservationNorm(2, clip=0)
    norm = RunningObservationNorm(2)
    with pytest.raises(ValueError, match="last dimension 2"):
        norm.update(torch.zeros(3, 5))
    with pytest.raises(ValueError, match="non-finite"):
        norm.update(torch.tensor([[0.0, float("nan")]]))
    assert int(norm.count) == 0  # left unchanged


def test_normalizers_of_lists_a_shared_instance_once():
    norm = RunningObservationNorm(2)
    a, b = torch.nn.Sequential(norm, torch.nn.Linear(2, 1)), torch.nn.Sequential(norm, torch.nn.Linear(2, 3))
    assert normalizers_of(a, b) == [norm]
    assert normalizers_of(torch.nn.Linear(2, 2)) == []
