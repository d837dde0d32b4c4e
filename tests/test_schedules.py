import pytest
import torch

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
