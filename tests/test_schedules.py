import pytest
import torch

import torchrl_fpo.bo.model as model_mod
from torchrl_fpo.schedules import FixedSchedule, NaiveSchedule, PsiSchedule, RandomSchedule, ScheduleContext
from torchrl_fpo.variables import BetaVariable, DiscreteVariable


def test_naive_is_true_psi():
    v = BetaVariable((2.0, 1.0))
    assert torch.equal(NaiveSchedule(v).propose(ScheduleContext(0, 10)), v.true_psi)
    d = DiscreteVariable([2.0, 4.0], [0.98, 0.02])
    assert torch.allclose(NaiveSchedule(d).propose(ScheduleContext(3, 10)), torch.tensor([0.02], dtype=torch.float64))


def test_fixed():
    v = BetaVariable()
    s = FixedSchedule(v, [0.5, 3.0])
    assert torch.allclose(s.propose(ScheduleContext(0, 1)), torch.tensor([0.5, 3.0], dtype=torch.float64))
    with pytest.raises(ValueError, match="psi"):
        FixedSchedule(v, [0.0, 3.0])


def test_random_uniform_in_bounds_and_seeded():
    v = BetaVariable()
    a = torch.stack([RandomSchedule(v, seed=1).propose(ScheduleContext(0, 1)) for _ in range(2)])
    assert torch.equal(a[0], a[1])  # same seed, same first draw
    s = RandomSchedule(v, seed=2)
    draws = torch.stack([s.propose(ScheduleContext(i, 1000)) for i in range(2000)])
    lo, hi = v.psi_bounds
    assert (draws >= lo).all() and (draws <= hi).all()
    assert torch.allclose(draws.mean(0), (lo + hi) / 2, atol=0.15)  # uniform: mean 2.55, sd of mean ~0.03
    assert len({tuple(d.tolist()) for d in draws}) == 2000  # redrawn every iteration


def test_random_on_simplex_for_many_values():
    v = DiscreteVariable([0.0, 1.0, 2.0], [0.5, 0.3, 0.2])
    s = RandomSchedule(v, seed=0)
    for i in range(20):
        v.validate_psi(s.propose(ScheduleContext(i, 20)))


def test_context_progress():
    assert ScheduleContext(5, 20).progress == 0.25


def test_bad_variable():
    with pytest.raises(ValueError, match="variable"):
        NaiveSchedule("x")

    class Custom(PsiSchedule):
        def propose(self, context):
            return self.variable.true_psi

    assert Custom(BetaVariable()).diagnostics() == {}


# -- BOSchedule ---------------------------------------------------------------------------
from tensordict import TensorDict  # noqa: E402

from torchrl_fpo.bo.surrogates import FITBOSurrogate, UCBSurrogate  # noqa: E402
from torchrl_fpo.evaluation import ExpectedReturnResult  # noqa: E402
from torchrl_fpo.schedules import BOSchedule  # noqa: E402


def _ctx(n, N, obs_mean, act_mean, seed=0):
    g = torch.Generator().manual_seed(seed)
    obs = obs_mean + 0.1 * torch.randn(3, 20, 1, generator=g)
    act = act_mean + 0.5 * torch.randn(3, 20, 1, generator=g)
    td = TensorDict({"observation": obs, "action": act, "mask": torch.ones(3, 20, dtype=torch.bool)}, [3, 20])
    ev = ExpectedReturnResult(0.0, 0.0, td, 60, torch.zeros(1), torch.zeros(1), torch.ones(1))
    return ScheduleContext(n, N, ev)


def test_bo_schedule_first_proposal_is_a_seeded_uniform_draw():
    v = BetaVariable()
    a = BOSchedule(v, seed=3).propose(_ctx(0, 10, 0.0, 0.0))
    b = BOSchedule(v, seed=3).propose(_ctx(0, 10, 0.0, 0.0))
    assert torch.equal(a, b)
    v.validate_psi(a)


@pytest.mark.parametrize("fingerprint,col", [("state", 3), ("action", 3)])
def test_bo_schedule_builds_its_data_from_the_context(fingerprint, col):
    v = BetaVariable()
    s = BOSchedule(v, fingerprint=fingerprint, seed=0, num_restarts=2, raw_samples=32)
    ctxs = [_ctx(i, 10, obs_mean=0.1 * i, act_mean=-1.0 * i, seed=i) for i in range(6)]
    for i, c in enumerate(ctxs):
        psi = s.propose(c)
        v.validate_psi(psi)
        s.observe(psi, c, float(100 + 10 * i))
    X = torch.stack(s.X)
    assert X.shape == (6, 2 + 1 + 2)
    assert torch.allclose(X[:, 2], torch.arange(6, dtype=torch.float64) / 10)  # n/N
    from torchrl_fpo.fingerprints import action_fingerprint, state_fingerprint

    fn = state_fingerprint if fingerprint == "state" else action_fingerprint
    expected = torch.stack([fn(c.evaluation.rollouts) for c in ctxs])
    assert torch.equal(X[:, 3:], expected)
    approx_mean = torch.tensor([0.1 * i if fingerprint == "state" else -1.0 * i for i in range(6)])
    assert torch.allclose(X[:, col], approx_mean.double(), atol=0.3)
    d = s.diagnostics()
    for key in ("bo_fit_s", "bo_acq_s", "bo_points", "gp_ls_psi_alpha", "gp_ls_fingerprint", "gp_noise"):
        assert key in d
    assert d["bo_points"] == 6.0


def test_bo_schedule_refit_every():
    v = DiscreteVariable([2.0, 4.0], [0.98, 0.02])
    s = BOSchedule(v, UCBSurrogate(refit_every=3), seed=0, num_restarts=2, raw_samples=32)
    refits = []
    for i in range(6):
        c = _ctx(i, 6, 0.0, 0.0, seed=i)
        s.observe(s.propose(c), c, float(i))
        refits.append(s.diagnostics()["bo_refit"])
    assert refits == [1.0, 0.0, 0.0, 1.0, 0.0, 0.0]


def test_bo_schedule_grid_search_proposes_the_grid_searchs_psi():
    from torchrl_fpo.bo.proposal import maximize_over_psi_on_grid

    v = DiscreteVariable([2.0, 4.0], [0.98, 0.02])
    s = BOSchedule(v, UCBSurrogate(), seed=0, raw_samples=64, psi_search="grid")
    for i in range(5):
        c = _ctx(i, 10, 0.1 * i, 0.0, seed=i)
        psi = s.propose(c)
        if i > 0:  # the first ψ is the seeded uniform draw
            ref, value = maximize_over_psi_on_grid(
                s.surrogate.acquisition(), s.layout, v.psi_bounds, s._context_vector(c), points=64
            )
            assert torch.equal(psi, ref) and s.diagnostics()["bo_acq_value"] == value
        s.observe(psi, c, float((psi.item() - 0.3) ** 2))


def test_bo_schedule_ucb_fit_window(monkeypatch):
    import torchrl_fpo.bo.surrogates as surrogates_mod

    fitted_on = []  # the training points of every model whose marginal likelihood was optimised
    real_mll_fit = model_mod.fit_gpytorch_mll
    monkeypatch.setattr(
        model_mod,
        "fit_gpytorch_mll",
        lambda mll, **kw: (fitted_on.append(mll.model.train_targets.shape[-1]), real_mll_fit(mll, **kw))[1],
    )
    assert surrogates_mod.fit_fpo_gp is model_mod.fit_fpo_gp
    v = DiscreteVariable([2.0, 4.0], [0.98, 0.02])
    s = BOSchedule(v, UCBSurrogate(fit_max_points=3), seed=0, num_restarts=2, raw_samples=32)
    points = []
    for i in range(5):
        c = _ctx(i, 5, 0.0, 0.0, seed=i)
        s.observe(s.propose(c), c, float(i) + 0.1 * i * i)
        points.append(s.diagnostics()["bo_fit_points"])
    assert points == [1.0, 2.0, 3.0, 3.0, 3.0]
    assert fitted_on == [1, 2, 3, 3, 3]
    assert s.model.train_targets.shape == (5,)  # the GP still conditions on every observation


def test_bo_schedule_bad_arguments():
    v = BetaVariable()
    with pytest.raises(ValueError, match="surrogate must be"):
        BOSchedule(v, "ei")
    with pytest.raises(ValueError, match="fingerprint"):
        BOSchedule(v, fingerprint="policy")
    with pytest.raises(ValueError, match="kappa"):
        UCBSurrogate(kappa=-1.0)
    with pytest.raises(ValueError, match="refit_every"):
        UCBSurrogate(refit_every=0)
    with pytest.raises(ValueError, match=r"output_warp must be one of \('none', 'bilog'\), got 'log'"):
        UCBSurrogate(output_warp="log")
    with pytest.raises(ValueError, match="fit_max_points"):
        UCBSurrogate(fit_max_points=1)
    with pytest.raises(ValueError, match="max_points"):
        FITBOSurrogate(max_points=0.5)
    with pytest.raises(ValueError, match=r"noise_prior_median must be a finite number > 0, got 0.0"):
        FITBOSurrogate(noise_prior_median=0.0)
    with pytest.raises(ValueError, match=r"noise_prior_log_var must be a finite number > 0, got inf"):
        FITBOSurrogate(noise_prior_log_var=float("inf"))
    with pytest.raises(ValueError, match="likelihood"):
        FITBOSurrogate(likelihood="exact")
    with pytest.raises(ValueError, match="num_restarts"):
        BOSchedule(v, num_restarts=0)
    with pytest.raises(ValueError, match="simplex"):
        BOSchedule(DiscreteVariable([0.0, 1.0, 2.0], [0.5, 0.3, 0.2]))
    with pytest.raises(ValueError, match="psi_search must be one of"):
        BOSchedule(v, psi_search="dense")
    with pytest.raises(ValueError, match="psi_search='grid' needs a one-dimensional psi"):
        BOSchedule(v, psi_search="grid")  # the Beta's ψ is two-dimensional
    with pytest.raises(ValueError, match="raw_samples .* must be >= 2"):
        BOSchedule(DiscreteVariable([2.0, 4.0], [0.98, 0.02]), psi_search="grid", raw_samples=1)
    s = BOSchedule(v)
    with pytest.raises(ValueError, match="evaluation"):
        s.propose(ScheduleContext(0, 1))
    with pytest.raises(ValueError, match="finite"):
        s.observe(v.true_psi, _ctx(0, 1, 0.0, 0.0), float("nan"))


def test_bo_schedule_with_fitbo():
    v = BetaVariable()
    s = BOSchedule(v, FITBOSurrogate(num_samples=4, burn_in=10, warm_burn_in=2), seed=0, num_restarts=2, raw_samples=32)
    for i in range(4):
        c = _ctx(i, 4, obs_mean=0.1 * i, act_mean=0.0, seed=i)
        psi = s.propose(c)
        v.validate_psi(psi)
        s.observe(psi, c, float(10 * i))
    d = s.diagnostics()
    for key in (
        "fitbo_ls_psi_alpha",
        "fitbo_ls_iteration",
        "fitbo_ls_fingerprint",
        "fitbo_xi",
        "fitbo_noise",
        "bo_fit_s",
        "bo_acq_s",
        "bo_acq_value",
    ):
        assert key in d, key
    assert d["bo_acq_value"] >= 0  # FITBO's information gain
    assert s.surrogate._sampler.calls == 4 and s.model.batch_shape == torch.Size([4])
    assert s.surrogate.seed == 0  # the schedule's seed, the surrogate having none of its own


def test_bo_schedule_fitbo_uses_the_recent_window():
    v = BetaVariable()
    s = BOSchedule(
        v,
        FITBOSurrogate(num_samples=2, burn_in=3, warm_burn_in=1, max_points=3),
        seed=0,
        num_restarts=2,
        raw_samples=16,
    )
    for i in range(5):
        c = _ctx(i, 5, obs_mean=0.1 * i, act_mean=0.0, seed=i)
        s.observe(s.propose(c), c, float(i))
    assert s.model.train_inputs[0].shape[-2] == 3  # the g-GPs condition on the last 3 points only
    assert len(s.X) == 5


def test_fingerprint_cache_follows_the_evaluation_object():
    """The fingerprint is cached per evaluation object, never returned for another (or for none)."""
    s = BOSchedule(BetaVariable(), seed=0)
    a, b = _ctx(0, 10, 0.0, 0.0, seed=0), _ctx(1, 10, 5.0, 0.0, seed=1)
    fa = s.fingerprint_of(a)
    assert s.fingerprint_of(a) is fa  # cached
    for _ in range(20):  # fresh evaluations, the old ones freed: each gets its own fingerprint
        c = _ctx(1, 10, 5.0, 0.0, seed=1)
        assert torch.allclose(s.fingerprint_of(c), s.fingerprint_of(b)) and not torch.allclose(s.fingerprint_of(c), fa)
    with pytest.raises(ValueError, match="evaluation"):
        s.fingerprint_of(ScheduleContext(0, 1))


def test_random_schedule_state_dict():
    v = BetaVariable()
    a = RandomSchedule(v, seed=1)
    a.propose(None)
    b = RandomSchedule(v, seed=2)
    b.load_state_dict(a.state_dict())
    assert torch.equal(a.propose(None), b.propose(None))
    with pytest.raises(ValueError, match="has no state"):
        NaiveSchedule(v).load_state_dict({"generator": None})


@pytest.mark.parametrize(
    "surrogate",
    [
        lambda: UCBSurrogate(),
        lambda: UCBSurrogate(fit_max_points=3),
        lambda: UCBSurrogate(output_warp="bilog"),
        lambda: FITBOSurrogate(num_samples=3, burn_in=5, warm_burn_in=2, max_points=4),
        lambda: FITBOSurrogate(
            num_samples=3, burn_in=5, warm_burn_in=2, max_points=4, noise_prior_median=0.1, noise_prior_log_var=1.5
        ),
    ],
)
def test_bo_schedule_state_dict_continues_exactly(surrogate):
    """A schedule restored mid-run proposes and observes exactly as the one it was saved from."""
    v = BetaVariable()
    make = lambda: BOSchedule(v, surrogate(), seed=0, num_restarts=2, raw_samples=32)  # noqa: E731
    live = make()
    ctxs = [_ctx(i, 10, obs_mean=0.1 * i, act_mean=0.0, seed=i) for i in range(8)]
    for i in range(5):
        live.observe(live.propose(ctxs[i]), ctxs[i], float(i * i))
    restored = make()
    restored.load_state_dict(live.state_dict())
    assert restored.diagnostics() == live.diagnostics()
    for i in range(5, 8):  # the global RNG the same for both (a failed fit retries from a prior draw)
        torch.manual_seed(i)
        a = live.propose(ctxs[i])
        torch.manual_seed(i)
        b = restored.propose(ctxs[i])
        assert torch.equal(a, b)
        torch.manual_seed(i)
        live.observe(a, ctxs[i], float(i))
        torch.manual_seed(i)
        restored.observe(b, ctxs[i], float(i))
    da, db = live.diagnostics(), restored.diagnostics()
    assert {k: v for k, v in da.items() if not k.endswith("_s")} == {
        k: v for k, v in db.items() if not k.endswith("_s")
    }
    with pytest.raises(ValueError, match="not of a BOSchedule with acquisition="):
        BOSchedule(v, "fitbo" if live.acquisition == "ucb" else "ucb").load_state_dict(live.state_dict())


def test_bilog_output_warp_is_monotone_robust_and_checked_by_hand():
    from torchrl_fpo.bo.surrogates import warp_outputs

    Y = torch.tensor([[300.0], [420.0], [455.0], [460.0], [470.0], [-2751.0]], dtype=torch.float64)
    assert torch.equal(warp_outputs(Y, "none"), Y)
    W = warp_outputs(Y, "bilog")
    med = 420.0  # torch's median of an even count: the lower middle value
    mad = 1.4826 * 40.0  # |Y - 420| = 120, 0, 35, 40, 50, 3171: median (lower middle) 40
    z = (Y - med) / mad
    assert torch.allclose(W, torch.sign(z) * torch.log1p(z.abs()), rtol=0, atol=1e-12)
    assert torch.equal(torch.argsort(W.flatten()), torch.argsort(Y.flatten()))  # the order is kept
    assert W.min() > -4.0 and (Y.min() - Y.mean()) / Y.std() < -2.0  # the catastrophe a few units down
    const = torch.full((3, 1), 5.0, dtype=torch.float64)
    assert torch.equal(warp_outputs(const, "bilog"), torch.zeros(3, 1, dtype=torch.float64))  # MAD 0, std 0
    with pytest.raises(ValueError, match="warp must be one of"):
        warp_outputs(Y, "rank")


def test_fitbo_noise_prior_reaches_the_sampler_and_moves_the_sampled_noise():
    """The surrogate's noise prior is the sampler's (the defaults are FITBOPriors' own), and on data whose
    noise is large (a standardised sine plus noise of variance ~0.25) a broad prior centred on 0.1 lets the
    sampled noise rise well above the tight default's."""
    import math

    from torchrl_fpo.bo.fitbo import FITBOPriors
    from torchrl_fpo.bo.model import FPOInputs

    layout = FPOInputs(1, 1)
    default = FITBOSurrogate()._new_sampler(layout)
    assert default.priors == FITBOPriors() and default.likelihood == "warped"
    broad = FITBOSurrogate(noise_prior_median=0.1, noise_prior_log_var=1.5)._new_sampler(layout)
    assert broad.priors.log_noise_mean == pytest.approx(math.log(0.1)) and broad.priors.log_noise_var == 1.5
    g = torch.Generator().manual_seed(0)
    n = 40
    X = torch.cat(
        [
            torch.rand(n, 1, generator=g, dtype=torch.float64),
            torch.linspace(0, 1, n, dtype=torch.float64)[:, None],
            torch.zeros(n, 1, dtype=torch.float64),
            torch.ones(n, 1, dtype=torch.float64),
        ],
        -1,
    )
    y = torch.sin(6 * X[:, 0]) + 0.5 * torch.randn(n, generator=g, dtype=torch.float64)
    y = (y - y.mean()) / y.std()
    noise = {}
    for name, s in (
        ("default", FITBOSurrogate(num_samples=8, burn_in=60)),
        ("broad", FITBOSurrogate(num_samples=8, burn_in=60, noise_prior_median=0.1, noise_prior_log_var=1.5)),
    ):
        noise[name] = float(s._new_sampler(layout).sample(X, y).log_noise.exp().median())
    assert noise["default"] < 3e-3 < 0.03 < noise["broad"], noise
