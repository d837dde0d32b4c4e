import pytest
import torch
from botorch.acquisition import UpperConfidenceBound

from torchrl_fpo.bo.model import FPOInputs, fit_fpo_gp, make_fpo_gp
from torchrl_fpo.bo.proposal import fix_context, maximize_over_psi, ucb

LAYOUT = FPOInputs(psi_dim=1, fingerprint_dim=1)
BOUNDS = torch.tensor([[0.0], [1.0]], dtype=torch.float64)


def _contextual_model(n=80, seed=0):
    """J(ψ, fingerprint) = −(ψ − ψ*(m))², ψ* = 0.2 for fingerprint mean m = −1 and 0.8 for m = +1."""
    g = torch.Generator().manual_seed(seed)
    psi = torch.rand(n, 1, generator=g, dtype=torch.float64)
    m = torch.where(torch.rand(n, 1, generator=g) < 0.5, -1.0, 1.0).to(torch.float64)
    it = torch.rand(n, 1, generator=g, dtype=torch.float64)
    best = 0.5 + 0.3 * m
    y = -20 * (psi - best) ** 2 + 0.05 * torch.randn(n, 1, generator=g, dtype=torch.float64)
    X = torch.cat([psi, it, m, torch.ones(n, 1, dtype=torch.float64)], -1)
    model, ok = fit_fpo_gp(make_fpo_gp(X, y, LAYOUT, BOUNDS))
    assert ok
    return model


def test_acquisition_equals_botorch_ucb_and_mu_plus_kappa_sigma():
    model = _contextual_model()
    context = torch.tensor([0.5, 1.0, 1.0], dtype=torch.float64)
    psi = torch.linspace(0, 1, 11, dtype=torch.float64).reshape(-1, 1, 1)
    ours = fix_context(ucb(model, kappa=2.0), LAYOUT, context)(psi)
    full = torch.cat([psi, context.expand(11, 1, 3)], -1)
    ref = UpperConfidenceBound(model, beta=4.0)(full)
    post = model.posterior(full.squeeze(1))
    direct = post.mean.squeeze(-1) + 2.0 * post.variance.squeeze(-1).sqrt()
    assert torch.allclose(ours, ref, atol=1e-10)
    assert torch.allclose(ours, direct, atol=1e-8)


def test_proposals_follow_their_context():
    model = _contextual_model()
    acq = ucb(model, kappa=2.0)
    lo, _ = maximize_over_psi(acq, LAYOUT, BOUNDS, torch.tensor([0.5, -1.0, 1.0]), seed=0)
    hi, _ = maximize_over_psi(acq, LAYOUT, BOUNDS, torch.tensor([0.5, 1.0, 1.0]), seed=0)
    assert abs(lo.item() - 0.2) < 0.1 and abs(hi.item() - 0.8) < 0.1


def test_proposals_stay_inside_bounds():
    model = _contextual_model(n=20, seed=3)
    bounds = torch.tensor([[0.3], [0.4]], dtype=torch.float64)
    for s in range(5):
        psi, _ = maximize_over_psi(ucb(model, 2.0), LAYOUT, bounds, torch.tensor([0.1 * s, 1.0, 1.0]), seed=s)
        assert 0.3 <= psi.item() <= 0.4


def test_bad_input():
    model = _contextual_model(n=10)
    with pytest.raises(ValueError, match="kappa"):
        ucb(model, kappa=-1.0)
    with pytest.raises(ValueError, match="context must have 3"):
        fix_context(ucb(model), LAYOUT, torch.zeros(2))
