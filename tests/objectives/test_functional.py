import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import AddStateIndependentNormalScale, TensorDictModule
from torch import nn
from torchrl.modules import IndependentNormal, ProbabilisticActor

from torchrl_fpo.objectives import TRPOLoss
from torchrl_fpo.objectives.functional import (
    conjugate_gradient,
    fisher_vector_product,
    flat_grad,
    flatten,
    unflatten_into,
)


def test_cg_matches_linalg_solve():
    g = torch.Generator().manual_seed(0)
    n = 25
    Q, _ = torch.linalg.qr(torch.randn(n, n, generator=g, dtype=torch.float64))
    A = Q @ torch.diag(torch.linspace(1.0, 10.0, n, dtype=torch.float64)) @ Q.T  # SPD, condition number 10
    b = torch.randn(n, generator=g, dtype=torch.float64)
    x = conjugate_gradient(lambda v: A @ v, b, iters=n, residual_tol=1e-30)
    assert torch.allclose(x, torch.linalg.solve(A, b), rtol=1e-8, atol=1e-8)


def test_cg_few_iterations_reduces_residual():
    g = torch.Generator().manual_seed(1)
    M = torch.randn(50, 50, generator=g, dtype=torch.float64)
    A = M @ M.T + torch.eye(50, dtype=torch.float64)
    b = torch.randn(50, generator=g, dtype=torch.float64)
    r = [(A @ conjugate_gradient(lambda v: A @ v, b, iters=k) - b).norm() for k in (1, 5, 20)]
    assert r[0] > r[1] > r[2]


def test_cg_bad_input():
    with pytest.raises(ValueError, match="b must be a 1-D"):
        conjugate_gradient(lambda v: v, torch.ones(2, 2))
    with pytest.raises(ValueError, match="iters"):
        conjugate_gradient(lambda v: v, torch.ones(2), iters=0)


def test_flatten_roundtrip():
    ts = [torch.zeros(2, 3), torch.zeros(4)]
    flat = torch.arange(10.0)
    unflatten_into(flat, ts)
    assert torch.equal(flatten(ts), flat)
    with pytest.raises(ValueError, match="entries"):
        unflatten_into(torch.arange(11.0), ts)


def _linear_gaussian_actor(s_dim, a_dim):
    torch.manual_seed(0)
    net = nn.Sequential(nn.Linear(s_dim, a_dim), AddStateIndependentNormalScale(a_dim, init_value=-0.3))
    return ProbabilisticActor(
        TensorDictModule(net, ["observation"], ["loc", "scale"]),
        in_keys=["loc", "scale"],
        distribution_class=IndependentNormal,
    )


def test_fisher_vector_product_matches_explicit_fisher():
    """F for μ = W s + b, log σ free: F_μμ = mean_s Jᵀ Σ⁻¹ J, F_logσ = 2·I, no cross terms."""
    s_dim, a_dim, N = 3, 2, 64
    actor = _linear_gaussian_actor(s_dim, a_dim)
    obs = torch.randn(N, s_dim, generator=torch.Generator().manual_seed(2))
    td = TensorDict({"observation": obs}, [N])
    with torch.no_grad():
        actor(td)
    params = list(actor.parameters())  # W (a×s), b (a), log σ (a)
    old = actor.build_dist_from_params(td.select("loc", "scale"))
    new = actor.get_dist(td.select("observation"))
    kl = TRPOLoss._kl(old, new).mean()
    kl_grad = flat_grad(kl, params, create_graph=True)
    n = sum(p.numel() for p in params)
    F_fvp = torch.stack([fisher_vector_product(kl_grad, params, torch.eye(n)[i]) for i in range(n)], 1)

    sigma2 = td["scale"][0] ** 2  # state-independent
    F = torch.zeros(n, n)
    for s in obs:
        J = torch.zeros(a_dim, n)  # ∂μ/∂(W, b)
        for k in range(a_dim):
            J[k, k * s_dim : (k + 1) * s_dim] = s
            J[k, a_dim * s_dim + k] = 1.0
        F += J.T @ torch.diag(1 / sigma2) @ J / N
    off = a_dim * s_dim + a_dim
    F[off:, off:] = 2 * torch.eye(a_dim)
    assert torch.allclose(F_fvp, F, atol=1e-5, rtol=1e-4)
    # damping adds a multiple of the identity
    v = torch.randn(n)
    assert torch.allclose(fisher_vector_product(kl_grad, params, v, damping=0.1), F @ v + 0.1 * v, atol=1e-5)
