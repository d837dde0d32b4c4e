import pytest
import torch

import torchrl_fpo.bo.model as model_mod
from torchrl_fpo.bo.model import FPOInputs, fit_fpo_gp, gp_hyperparameters, make_fpo_gp

LAYOUT = FPOInputs(psi_dim=2, fingerprint_dim=1)
BOUNDS = torch.tensor([[0.1, 0.1], [5.0, 5.0]], dtype=torch.float64)


def _data(n, seed=0):
    g = torch.Generator().manual_seed(seed)
    psi = 0.1 + 4.9 * torch.rand(n, 2, generator=g, dtype=torch.float64)
    it = torch.rand(n, 1, generator=g, dtype=torch.float64)
    fp = torch.cat(
        [
            torch.rand(n, 1, generator=g, dtype=torch.float64),
            0.1 + 0.5 * torch.rand(n, 1, generator=g, dtype=torch.float64),
        ],
        -1,
    )
    X = torch.cat([psi, it, fp], -1)
    f = -((psi[:, :1] - 2.0) ** 2) + 4.0 * fp[:, :1] + 2.0 * it
    Y = 300.0 + 50.0 * f + 5.0 * torch.randn(n, 1, generator=g, dtype=torch.float64)
    return X, Y, f


def test_layout():
    assert LAYOUT.psi_cols == [0, 1] and LAYOUT.iteration_col == 2 and LAYOUT.fingerprint_cols == [3, 4]
    assert LAYOUT.context_cols == [2, 3, 4] and LAYOUT.dim == 5


def test_inputs_and_outputs_are_transformed_as_specified():
    X, Y, _ = _data(30)
    m = make_fpo_gp(X, Y, LAYOUT, BOUNDS)
    assert all(p.dtype == torch.float64 for p in m.parameters())
    Xt = m.input_transform(X)
    assert torch.allclose(Xt[:, :2], (X[:, :2] - 0.1) / 4.9)  # ψ to the unit cube
    assert torch.equal(Xt[:, 2:], X[:, 2:])  # n/N and the fingerprint left raw
    m.eval()
    assert m.train_targets.mean().abs() < 1e-10 and m.train_targets.std().item() == pytest.approx(1.0, rel=1e-6)


def test_fit_predicts_held_out_points():
    X, Y, f = _data(120)
    m, ok = fit_fpo_gp(make_fpo_gp(X[:100], Y[:100], LAYOUT, BOUNDS))
    assert ok
    with torch.no_grad():
        pred = m.posterior(X[100:]).mean
    rmse = (pred - Y[100:]).square().mean().sqrt()
    assert rmse < 0.3 * Y[100:].std()
    hp = gp_hyperparameters(m, LAYOUT, ["psi_alpha", "psi_beta"])
    assert set(hp) == {
        "gp_ls_psi_alpha",
        "gp_ls_psi_beta",
        "gp_ls_iteration",
        "gp_ls_fingerprint",
        "gp_outputscale",
        "gp_noise",
    }
    assert all(v > 0 for v in hp.values())


def test_warm_start_begins_from_previous_hyperparameters():
    X, Y, _ = _data(60)
    m1, _ = fit_fpo_gp(make_fpo_gp(X[:50], Y[:50], LAYOUT, BOUNDS))

    calls = []

    def spy(mll, **kw):
        calls.append(gp_hyperparameters(mll.model, LAYOUT))
        return mll

    orig = model_mod.fit_gpytorch_mll
    model_mod.fit_gpytorch_mll = spy
    try:
        fit_fpo_gp(make_fpo_gp(X, Y, LAYOUT, BOUNDS), previous=m1)
    finally:
        model_mod.fit_gpytorch_mll = orig
    assert calls[0] == pytest.approx(gp_hyperparameters(m1, LAYOUT))


def test_failed_fit_keeps_previous_hyperparameters_and_warns(monkeypatch, caplog):
    X, Y, _ = _data(40)
    m1, ok = fit_fpo_gp(make_fpo_gp(X[:30], Y[:30], LAYOUT, BOUNDS))
    assert ok
    tries = []

    def boom(mll, **kw):
        tries.append(1)
        raise RuntimeError("not positive definite")

    monkeypatch.setattr(model_mod, "fit_gpytorch_mll", boom)
    with pytest.warns(RuntimeWarning, match="keeping the previous hyperparameters"):
        m2, ok2 = fit_fpo_gp(make_fpo_gp(X, Y, LAYOUT, BOUNDS), previous=m1)
    assert not ok2 and len(tries) == 3  # one try per jitter level
    assert gp_hyperparameters(m2, LAYOUT) == pytest.approx(gp_hyperparameters(m1, LAYOUT))
    with torch.no_grad():
        assert torch.isfinite(m2.posterior(X[:5]).mean).all()  # still usable


def test_bad_shapes():
    X, Y, _ = _data(5)
    with pytest.raises(ValueError, match="train_X"):
        make_fpo_gp(X[:, :4], Y, LAYOUT, BOUNDS)
    with pytest.raises(ValueError, match="train_Y"):
        make_fpo_gp(X, Y[:4], LAYOUT, BOUNDS)


def test_fit_on_a_window_equals_a_fit_on_those_points_standardised_by_all():
    X, Y, _ = _data(60, seed=3)
    m, ok = fit_fpo_gp(make_fpo_gp(X, Y, LAYOUT, BOUNDS), max_points=25)
    assert ok and m.train_targets.shape == (60,)  # conditions on every point
    # the same fit done by hand: the last 25 points, outputs standardised with all 60 points' mean and std
    Ys = (Y - Y.mean()) / Y.std()
    ref, ok_ref = fit_fpo_gp(make_fpo_gp(X[-25:], Ys[-25:], LAYOUT, BOUNDS, standardize=False))
    assert ok_ref
    a, b = gp_hyperparameters(m, LAYOUT), gp_hyperparameters(ref, LAYOUT)
    assert a.keys() == b.keys() and all(a[k] == pytest.approx(b[k], rel=1e-6) for k in a)
    assert float(m.mean_module.constant.detach()) == pytest.approx(
        float(ref.mean_module.constant.detach()), rel=1e-6, abs=1e-9
    )
    # the full model predicts on the original scale, also at the points outside the window
    assert torch.allclose(m.posterior(X[:5]).mean, Y[:5], atol=0.2 * float(Y.std()))


def test_fit_window_no_larger_than_the_data_is_the_plain_fit():
    X, Y, _ = _data(30, seed=4)
    a, _ = fit_fpo_gp(make_fpo_gp(X, Y, LAYOUT, BOUNDS), max_points=30)
    b, _ = fit_fpo_gp(make_fpo_gp(X, Y, LAYOUT, BOUNDS))
    assert gp_hyperparameters(a, LAYOUT) == gp_hyperparameters(b, LAYOUT)


@pytest.mark.parametrize("bad", [0, 1, 2.5, True, "100"])
def test_fit_window_bad_argument(bad):
    X, Y, _ = _data(10)
    with pytest.raises(ValueError, match="max_points"):
        fit_fpo_gp(make_fpo_gp(X, Y, LAYOUT, BOUNDS), max_points=bad)


def test_inherited_kernel_cache_leaves_the_fit_unchanged():
    from torchrl_fpo.bo.kernels import HellingerKernel

    X, Y, _ = _data(40, seed=5)
    prev, _ = fit_fpo_gp(make_fpo_gp(X[:-1], Y[:-1], LAYOUT, BOUNDS))
    prev.posterior(X[:3])
    warm, _ = fit_fpo_gp(make_fpo_gp(X, Y, LAYOUT, BOUNDS), previous=prev)
    fp = next(m for m in warm.modules() if isinstance(m, HellingerKernel))
    assert fp._h2_cache[2].shape == (40, 40)
    no_cache = make_fpo_gp(X, Y, LAYOUT, BOUNDS)
    no_cache.load_state_dict(model_mod.hyperparameter_state(prev), strict=False)
    ref, _ = fit_fpo_gp(no_cache)
    a, b = gp_hyperparameters(warm, LAYOUT), gp_hyperparameters(ref, LAYOUT)
    assert all(a[k] == pytest.approx(b[k], rel=1e-9) for k in a)


def test_window_hyperparameters_that_fail_on_all_points_fall_back_to_the_previous(monkeypatch):
    X, Y, _ = _data(60, seed=6)
    prev, _ = fit_fpo_gp(make_fpo_gp(X[:-1], Y[:-1], LAYOUT, BOUNDS))
    # the window (25 points) fits fine; the full model (60) is made to look ill-conditioned
    monkeypatch.setattr(model_mod, "_posterior_is_finite", lambda m: m.train_targets.shape[-1] <= 25)
    with pytest.warns(RuntimeWarning, match="window"):
        m, ok = fit_fpo_gp(make_fpo_gp(X, Y, LAYOUT, BOUNDS), previous=prev, max_points=25)
    assert not ok and m.train_targets.shape == (60,)
    assert gp_hyperparameters(m, LAYOUT) == gp_hyperparameters(prev, LAYOUT)
