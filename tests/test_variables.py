import pytest
import torch
from scipy import stats

from torchrl_fpo.variables import BetaVariable, DiscreteVariable


def test_beta_variable_interface():
    v = BetaVariable((2.0, 1.0))
    assert not v.is_discrete and v.psi_dim == 2
    assert torch.equal(v.true_psi, torch.tensor([2.0, 1.0], dtype=torch.float64))
    assert v.psi_bounds.shape == (2, 2)
    assert torch.allclose(v.psi_bounds, torch.tensor([[0.1, 0.1], [5.0, 5.0]], dtype=torch.float64))
    assert v.support == (0.0, 1.0)
    # the prior is Beta(2, 1): density 2θ
    x = torch.tensor([0.25, 0.5, 0.9], dtype=torch.float64)
    assert torch.allclose(v.prior.log_prob(x).exp(), 2 * x)
    q = v.proposal([0.5, 3.0])
    assert torch.allclose(q.log_prob(x), torch.tensor(stats.beta(0.5, 3.0).logpdf(x.numpy())))


@pytest.mark.parametrize(
    "psi,match",
    [
        ([0.05, 1.0], "outside the bounds"),
        ([1.0, 6.0], "outside the bounds"),
        ([1.0], r"shape \(2,\)"),
        ([[1.0, 1.0]], r"shape \(2,\)"),
        ([float("nan"), 1.0], "finite"),
        ("abc", "number"),
    ],
)
def test_beta_bad_psi(psi, match):
    v = BetaVariable()
    with pytest.raises(ValueError, match=match) as err:
        v.proposal(psi)
    assert "psi" in str(err.value)


def test_beta_bad_constructor():
    with pytest.raises(ValueError, match="prior_concentration"):
        BetaVariable((2.0, -1.0))
    with pytest.raises(ValueError, match="psi_low"):
        BetaVariable(psi_low=3.0, psi_high=1.0)
    with pytest.raises(ValueError, match="inside the psi domain"):
        BetaVariable((8.0, 1.0))


def test_sample_is_seeded_and_leaves_global_rng_alone():
    v = BetaVariable()
    torch.manual_seed(123)
    before = torch.get_rng_state()
    a = v.sample([0.5, 0.5], (1000,), generator=torch.Generator().manual_seed(7))
    assert torch.equal(torch.get_rng_state(), before)
    b = v.sample([0.5, 0.5], (1000,), generator=torch.Generator().manual_seed(7))
    assert a.shape == (1000, 1) and torch.equal(a, b)
    assert stats.kstest(a.squeeze(-1).numpy(), stats.beta(0.5, 0.5).cdf).pvalue > 0.01


def test_sample_draws_from_the_cpu_generator_seeded_by_the_given_one():
    # computed another way: the seed drawn from a copy of the generator, the draw made on the global RNG
    v = BetaVariable()
    gen = torch.Generator().manual_seed(11)
    seed = int(torch.randint(0, 2**62, (1,), generator=torch.Generator().manual_seed(11)))
    torch.manual_seed(seed)
    expected = v.proposal([2.0, 1.0]).sample((50,)).to(torch.float32).unsqueeze(-1)
    assert torch.equal(v.sample([2.0, 1.0], (50,), generator=gen), expected)


def test_discrete_binary():
    v = DiscreteVariable([2.0, 4.0], [0.98, 0.02])
    assert v.is_discrete and v.psi_dim == 1 and v.rare_index == 1
    assert torch.allclose(v.true_psi, torch.tensor([0.02], dtype=torch.float64))
    assert torch.allclose(v.probs_of([0.3]), torch.tensor([0.7, 0.3], dtype=torch.float64))
    s = v.support
    assert torch.equal(s.values, torch.tensor([2.0, 4.0], dtype=torch.float64))
    theta = v.sample([0.3], (20000,), generator=torch.Generator().manual_seed(0))
    assert set(theta.unique().tolist()) == {2.0, 4.0}
    frac = (theta == 4.0).double().mean().item()
    assert abs(frac - 0.3) < 4 * (0.3 * 0.7 / 20000) ** 0.5
    assert v.proposal([0.3]).log_prob(torch.tensor(4.0, dtype=torch.float64)).exp().item() == pytest.approx(0.3)
    with pytest.raises(ValueError, match="outside the bounds"):
        v.proposal([1.5])
    with pytest.raises(ValueError, match="take values in"):
        v.validate_theta([3.0])


def test_discrete_many_values():
    v = DiscreteVariable([0.0, 1.0, 2.0], [0.5, 0.3, 0.2])
    assert v.psi_dim == 3
    with pytest.raises(ValueError, match="summing to 1"):
        v.proposal([0.5, 0.5, 0.5])
    assert torch.allclose(v.probs_of([0.2, 0.2, 0.6]), torch.tensor([0.2, 0.2, 0.6], dtype=torch.float64))


@pytest.mark.parametrize(
    "kw,match",
    [
        (dict(values=[1.0], probs=[1.0]), "at least two"),
        (dict(values=[1.0, 1.0], probs=[0.5, 0.5]), "distinct"),
        (dict(values=[1.0, 2.0], probs=[0.5, 0.6]), "sum to 1"),
        (dict(values=[1.0, 2.0], probs=[0.5]), "one entry per value"),
        (dict(values=[1.0, 2.0], probs=[0.5, 0.5], rare_index=2), "rare_index"),
    ],
)
def test_discrete_bad_constructor(kw, match):
    with pytest.raises(ValueError, match=match):
        DiscreteVariable(**kw)


def test_constant_variable_has_no_psi_and_one_value():
    from torchrl_fpo.variables import ConstantVariable

    var = ConstantVariable(3.0)
    assert var.psi_dim == 0 and var.psi_names == [] and var.true_psi.shape == (0,)
    assert var.psi_bounds.shape == (2, 0)
    assert torch.equal(var.validate_psi([]), torch.zeros(0, dtype=torch.float64))
    theta = var.sample(var.true_psi, (4,), generator=torch.Generator().manual_seed(0))
    assert theta.shape == (4, 1) and (theta == 3.0).all()
    assert var.support.values.tolist() == [3.0] and var.support.probs.tolist() == [1.0]
    with pytest.raises(ValueError, match="must have shape"):
        var.validate_psi([0.5])
    with pytest.raises(ValueError, match="one number"):
        ConstantVariable([1.0, 2.0])
    with pytest.raises(ValueError, match="must take values in"):
        var.validate_theta(torch.tensor([[2.0]]))


def test_a_discrete_value_not_exact_in_float32_is_recognised():
    """θ travels as float32: 0.1 arrives as 0.10000000149..., and must still be the support's 0.1."""
    var = DiscreteVariable([0.1, 1.0], [0.05, 0.95], rare_index=0)
    theta = torch.tensor([[0.1], [1.0]], dtype=torch.float32)
    var.validate_theta(theta)
    lp = var.prior.log_prob(theta.double().flatten())
    assert torch.allclose(lp, torch.log(torch.tensor([0.05, 0.95], dtype=torch.float64)))
