from pathlib import Path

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


def _fingerprint_model(n=60, d=5, seed=0):
    """ψ ∈ R², a d-dimensional fingerprint: the shapes of the MuJoCo tasks' BO inputs."""
    g = torch.Generator().manual_seed(seed)
    layout = FPOInputs(psi_dim=2, fingerprint_dim=d)
    psi = torch.rand(n, 2, generator=g, dtype=torch.float64)
    it = torch.linspace(0, 1, n, dtype=torch.float64).unsqueeze(-1)
    mu = torch.randn(n, d, generator=g, dtype=torch.float64)
    sd = 0.5 + torch.rand(n, d, generator=g, dtype=torch.float64)
    y = (
        torch.sin(4 * psi[:, :1])
        - psi[:, 1:] ** 2
        + 0.3 * mu[:, :1]
        + it
        + 0.05 * torch.randn(n, 1, generator=g, dtype=torch.float64)
    )
    bounds = torch.tensor([[0.0, 0.0], [1.0, 1.0]], dtype=torch.float64)
    model, ok = fit_fpo_gp(make_fpo_gp(torch.cat([psi, it, mu, sd], -1), y, layout, bounds))
    assert ok
    return model, layout, bounds, torch.cat([psi, it, mu, sd], -1)


def test_pointwise_ucb_equals_botorch_ucb_in_value_and_gradient():
    model, layout, _, X = _fingerprint_model()
    points = X[:20].clone().unsqueeze(-2)
    points[:, 0, :2] = torch.rand(20, 2, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    values = []
    for acq in (ucb(model, 2.0), UpperConfidenceBound(model, beta=4.0)):
        x = points.clone().requires_grad_(True)
        v = acq(x)
        v.sum().backward()
        values.append((v.detach(), x.grad))
    (ours, g_ours), (ref, g_ref) = values
    assert ours.shape == ref.shape == (20,)
    assert torch.allclose(ours, ref, rtol=0, atol=1e-10) and torch.allclose(g_ours, g_ref, rtol=0, atol=1e-8)
    two = torch.cat([points[:3], points[3:6]], -2)  # q = 2 is not a batch of single points: BoTorch's own check
    with pytest.raises(Exception, match="q=1|single|1 x d|q-batch"):
        ucb(model, 2.0)(two)


def _recorded(path):
    from pathlib import Path

    from torchrl_fpo.bo.model import FPOInputs as Layout

    data = torch.load(Path(__file__).resolve().parents[1] / "data" / path, weights_only=True)
    layout = Layout(*data["layout"].tolist())
    model = make_fpo_gp(data["X"], data["Y"], layout, data["psi_bounds"])
    model.load_state_dict(data["gp"], strict=False)
    model.eval()
    return model, layout, data


@pytest.mark.parametrize("path", ["bo_half_cheetah_sre.pt", "bo_cliff_walker.pt"])
def test_proposals_on_recorded_runs_match_botorch_ucbs(path):
    """The GP of a real FPO-UCB(S) run (its data and hyperparameters, benchmarks/bo_record.py): at the contexts of
    its last iterations, the ψ our UCB proposes scores as high as BoTorch's own UCB's proposal, to within the
    acquisition's flatness; where the two differ, ours is the higher."""
    model, layout, data = _recorded(path)
    bounds = data["psi_bounds"]
    ours, ref = ucb(model, 2.0), UpperConfidenceBound(model, beta=4.0)
    scale = float(data["Y"].std())
    same = 0
    for i in range(1, 7):
        ctx = data["X"][-i, layout.psi_dim :]
        p_ours, v_ours = maximize_over_psi(ours, layout, bounds, ctx, seed=i)
        p_ref, v_ref = maximize_over_psi(ref, layout, bounds, ctx, seed=i)
        assert v_ours >= v_ref - 1e-6 * scale, (i, p_ours, p_ref)
        same += bool(torch.allclose(p_ours, p_ref, atol=1e-4 * float((bounds[1] - bounds[0]).max())))
    assert same >= 4  # mostly the very same ψ


def test_grid_search_finds_the_maximum_a_brute_force_grid_finds():
    """Against 2,001 evenly spaced ψ (and every 100th of them evaluated point by point), on the
    contextual model's interior maxima and a box that clips them."""
    from torchrl_fpo.bo.proposal import maximize_over_psi_on_grid

    model = _contextual_model()
    acq = ucb(model, 2.0)
    for bounds in (BOUNDS, torch.tensor([[0.3], [0.4]], dtype=torch.float64)):
        for m in (-1.0, 1.0):
            ctx = torch.tensor([0.5, m, 1.0], dtype=torch.float64)
            psi, value = maximize_over_psi_on_grid(acq, LAYOUT, bounds, ctx)
            ff = fix_context(acq, LAYOUT, ctx)
            fine = bounds[0] + (bounds[1] - bounds[0]) * torch.linspace(0, 1, 2_001, dtype=torch.float64)
            with torch.no_grad():
                brute = torch.stack([ff(x.reshape(1, 1, 1)).reshape(()) for x in fine[::100]])
                dense = ff(fine.reshape(-1, 1, 1))
            assert torch.allclose(dense[::100], brute, atol=1e-9)  # the batch equals point-by-point calls
            assert value >= float(dense.max()) - 1e-9
            assert abs(psi.item() - fine[int(dense.argmax())].item()) < 2e-3
            assert bounds[0].item() <= psi.item() <= bounds[1].item()
            with torch.no_grad():
                assert float(ff(psi.reshape(1, 1, 1))) == pytest.approx(value, abs=1e-9)


@pytest.mark.parametrize("n", [200, 500, 1000])
def test_grid_search_on_a_recorded_run_matches_the_multistart_search(n):
    """HalfCheetah SRE's one-dimensional ψ (benchmarks/bo_record.py): the GP on the run's first n points, at the
    contexts of its next iterations; the grid's ψ scores as high as the multi-start search's."""
    from torchrl_fpo.bo.model import FPOInputs as Layout
    from torchrl_fpo.bo.proposal import maximize_over_psi_on_grid

    data = torch.load(Path(__file__).resolve().parents[1] / "data" / "bo_half_cheetah_sre.pt", weights_only=True)
    layout = Layout(*data["layout"].tolist())
    X, Y, bounds = data["X"], data["Y"].reshape(-1, 1), data["psi_bounds"]
    model = make_fpo_gp(X[: n - 6], Y[: n - 6], layout, bounds)
    model.load_state_dict(data["gp"], strict=False)
    model.eval()
    acq, scale, same = ucb(model, 2.0), float(Y.std()), 0
    for k in range(6):
        ctx = X[n - 6 + k, layout.psi_dim :]
        p_grid, v_grid = maximize_over_psi_on_grid(acq, layout, bounds, ctx)
        p_ms, v_ms = maximize_over_psi(acq, layout, bounds, ctx, seed=k)
        assert v_grid >= v_ms - 1e-6 * scale, (k, p_grid, p_ms)
        same += bool(torch.allclose(p_grid, p_ms, atol=1e-3))
    assert same >= 5


def test_grid_search_and_search_names_are_checked():
    from torchrl_fpo.bo.proposal import maximize_over_psi_on_grid, search_psi

    model = _contextual_model(n=10)
    ctx = torch.tensor([0.5, 1.0, 1.0])
    with pytest.raises(ValueError, match="points must be an int >= 2"):
        maximize_over_psi_on_grid(ucb(model), LAYOUT, BOUNDS, ctx, points=1)
    with pytest.raises(ValueError, match="needs a one-dimensional psi"):
        maximize_over_psi_on_grid(ucb(model), FPOInputs(psi_dim=2, fingerprint_dim=1), BOUNDS, ctx)
    with pytest.raises(ValueError, match="search must be one of"):
        search_psi("dense", ucb(model), LAYOUT, BOUNDS, ctx, num_restarts=2, raw_samples=8, seed=0, maxiter=10)
    a = search_psi("auto", ucb(model), LAYOUT, BOUNDS, ctx, num_restarts=2, raw_samples=64, seed=0, maxiter=50)
    b = maximize_over_psi_on_grid(ucb(model), LAYOUT, BOUNDS, ctx, points=64, maxiter=50)
    assert torch.equal(a[0], b[0]) and a[1] == b[1]  # auto: the grid for a one-dimensional ψ


def test_fpo_gps_take_the_dense_posterior_and_it_equals_gpytorchs(monkeypatch):
    from torchrl_fpo.bo import proposal

    model, layout, _, X = _fingerprint_model()
    points = X[:25].clone().unsqueeze(-2)
    dense = ucb(model, 2.0)
    v_dense = dense(points)
    assert dense._dense is not None  # the FPO GP goes the dense way
    monkeypatch.setattr(proposal._DensePosterior, "supports", staticmethod(lambda m: False))
    gp = ucb(model, 2.0)
    v_gp = gp(points)
    assert gp._dense is None
    assert torch.allclose(v_dense, v_gp, rtol=1e-12, atol=1e-10)


def test_the_dense_posterior_follows_a_change_of_hyperparameters():
    model, layout, _, X = _fingerprint_model()
    points = X[:10].clone().unsqueeze(-2)
    acq = ucb(model, 2.0)
    before = acq(points)
    with torch.no_grad():
        model.covar_module.outputscale = 2.0 * model.covar_module.outputscale
    after = acq(points)
    assert not torch.allclose(before, after)
    model.train()  # GPyTorch's own posterior caches are dropped only on a change of mode
    model.eval()
    assert torch.allclose(after, UpperConfidenceBound(model, beta=4.0)(points), rtol=0, atol=1e-10)


@pytest.mark.parametrize("path", ["bo_half_cheetah_sre.pt", "bo_cliff_walker.pt"])
def test_proposals_with_the_dense_posterior_are_gpytorchs(path, monkeypatch):
    """On a real run's GP the searches propose the same ψ whichever way the posterior is computed."""
    from torchrl_fpo.bo import proposal
    from torchrl_fpo.bo.proposal import search_psi

    model, layout, data = _recorded(path)
    bounds = data["psi_bounds"]
    search = "grid" if layout.psi_dim == 1 else "multistart"
    contexts = [data["X"][-i, layout.psi_dim :] for i in range(1, 5)]
    kw = dict(num_restarts=8, raw_samples=256, maxiter=200)
    dense = [search_psi(search, ucb(model, 2.0), layout, bounds, c, seed=i, **kw) for i, c in enumerate(contexts)]
    monkeypatch.setattr(proposal._DensePosterior, "supports", staticmethod(lambda m: False))
    gp = [search_psi(search, ucb(model, 2.0), layout, bounds, c, seed=i, **kw) for i, c in enumerate(contexts)]
    scale = float(data["Y"].std())
    for (p_d, v_d), (p_g, v_g) in zip(dense, gp):
        assert torch.allclose(p_d, p_g, rtol=0, atol=1e-6) and abs(v_d - v_g) <= 1e-9 * scale


@pytest.mark.parametrize("low,high", [(0.3, 0.9), (0.1, 0.7), (1e-3, 0.05)])
def test_grid_search_never_leaves_custom_bounds(low, high):
    """lo + (hi − lo)·1 can round above hi (0.3 + 0.6 = 0.9000000000000001): the grid's ψ stays in the box, here
    exactly at its upper end, where the local refinement cannot improve on the grid."""
    from botorch.acquisition import AcquisitionFunction

    from torchrl_fpo.bo.proposal import maximize_over_psi_on_grid

    class Increasing(AcquisitionFunction):
        def __init__(self):
            super().__init__(model=None)

        def forward(self, X):
            return X[..., 0, 0]

    bounds = torch.tensor([[low], [high]], dtype=torch.float64)
    psi, value = maximize_over_psi_on_grid(Increasing(), LAYOUT, bounds, torch.tensor([0.5, 1.0, 1.0]))
    assert psi.item() <= high and psi.item() == pytest.approx(high, abs=1e-12)
