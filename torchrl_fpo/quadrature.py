"""The G7–K15 Gauss–Kronrod rules, adaptive Gauss–Kronrod quadrature, their tensor products over a box and
randomised quasi-Monte Carlo (scrambled Sobol replicates): pure functions of torch tensors, no envs.
:class:`~torchrl_fpo.evaluation.ExpectedReturn` integrates J(π) over a continuous θ with them."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import torch

__all__ = [
    "QuadratureResult",
    "adaptive_gauss_kronrod",
    "gauss_kronrod_15",
    "kronrod_interval",
    "tensor_product_rule",
    "sobol_rule",
    "replicate_interval",
]

# Gauss–Kronrod (7, 15) on [-1, 1] (QUADPACK's qk15): Kronrod nodes x_k ≥ 0 and
# weights; the Gauss nodes are x_1, x_3, x_5, x_7 (and their negatives).
_XGK = (
    0.991455371120812639206854697526329,
    0.949107912342758524526189684047851,
    0.864864423359769072789712788640926,
    0.741531185599394439863864773280788,
    0.586087235467691130294144845693013,
    0.405845151377397166906606412076961,
    0.207784955007898467600689403773245,
    0.000000000000000000000000000000000,
)
_WGK = (
    0.022935322010529224963732008058970,
    0.063092092629978553290700663189204,
    0.104790010322250183839876322541518,
    0.140653259715525918745189590510238,
    0.169004726639267902826583426598550,
    0.190350578064785409913256402421014,
    0.204432940075298892414161999234649,
    0.209482141084727828012999174891714,
)
_WG = (
    0.129484966168869693270611432679082,
    0.279705391489276667901467771423780,
    0.381830050505118944950369775488975,
    0.417959183673469387755102040816327,
)


def gauss_kronrod_15() -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The G7–K15 rule on [-1, 1].

    Returns:
        ``(nodes, kronrod_weights, gauss_weights)``: three ``15`` float64 tensors,
        nodes ascending; ``gauss_weights`` is zero at the 8 Kronrod-only nodes.
        K15 is exact for polynomials of degree ≤ 22, G7 for degree ≤ 13.
    """
    x = torch.tensor(_XGK, dtype=torch.float64)
    wk = torch.tensor(_WGK, dtype=torch.float64)
    wg_half = torch.zeros(8, dtype=torch.float64)
    wg_half[1::2] = torch.tensor(_WG, dtype=torch.float64)
    nodes = torch.cat([-x[:-1], x.flip(0)])
    kw = torch.cat([wk[:-1], wk.flip(0)])
    gw = torch.cat([wg_half[:-1], wg_half.flip(0)])
    return nodes, kw, gw


def kronrod_interval(a: float, b: float) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The G7–K15 nodes and weights mapped to ``[a, b]``: ``∫_a^b f ≈ Σ w_k f(x_k)``."""
    nodes, kw, gw = gauss_kronrod_15()
    c, h = 0.5 * (a + b), 0.5 * (b - a)
    return c + h * nodes, h * kw, h * gw


def tensor_product_rule(bounds: list[tuple[float, float]]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The tensor product of the G7–K15 rule over the box ``bounds`` (``c`` intervals ``(lo, hi)``): ``15^c`` nodes.

    Returns:
        ``(nodes, kronrod_weights, gauss_weights)``: ``15^c x c`` and two ``15^c`` float64 tensors, with
        ``∫_box f ≈ Σ_k w_k f(x_k)``; the product of the Kronrod rules is exact for polynomials of degree ≤ 22 in
        each variable, that of the Gauss rules (zero weight off the 7^c Gauss nodes) for degree ≤ 13, and the
        difference of the two sums is the error estimate.
    """
    if not bounds:
        raise ValueError("bounds must name at least one interval")
    rules = [kronrod_interval(float(lo), float(hi)) for lo, hi in bounds]
    c = len(rules)
    x = torch.cartesian_prod(*[r[0] for r in rules]).reshape(-1, c)
    wk = torch.cartesian_prod(*[r[1] for r in rules]).reshape(-1, c).prod(1)
    wg = torch.cartesian_prod(*[r[2] for r in rules]).reshape(-1, c).prod(1)
    return x, wk, wg


def sobol_rule(
    lo: torch.Tensor, hi: torch.Tensor, points: int, replicates: int, seed: int
) -> tuple[torch.Tensor, float]:
    """Randomised quasi-Monte Carlo on the box ``[lo, hi]`` (``c`` float64 tensors): ``replicates`` independently
    scrambled Sobol sets of ``points`` points each (replicate r scrambled by ``seed + r``), uniform on the box.

    Returns:
        ``(nodes, weight)``: ``replicates·points x c`` nodes, replicate by replicate, and the weight of each node
        within its replicate, vol(box) / ``points``: ``Σ_{k in replicate r} weight·f(x_k)`` is replicate r's
        unbiased estimate of ``∫_box f`` (:func:`replicate_interval` turns the replicates into an estimate and
        an interval).
    """
    from torch.quasirandom import SobolEngine

    lo, hi = torch.as_tensor(lo, dtype=torch.float64), torch.as_tensor(hi, dtype=torch.float64)
    if lo.ndim != 1 or lo.shape != hi.shape or not bool((hi > lo).all()):
        raise ValueError(f"lo and hi must be 1-D tensors of one length with hi > lo, got {lo.tolist()}, {hi.tolist()}")
    if isinstance(points, bool) or not isinstance(points, int) or points < 1:
        raise ValueError(f"points must be a positive int, got {points!r}")
    if isinstance(replicates, bool) or not isinstance(replicates, int) or replicates < 1:
        raise ValueError(f"replicates must be a positive int, got {replicates!r}")
    c = lo.numel()
    u = torch.cat(
        [SobolEngine(c, scramble=True, seed=seed + r).draw(points, dtype=torch.float64) for r in range(replicates)]
    )
    return lo + (hi - lo) * u, float(torch.prod(hi - lo)) / points


def replicate_interval(estimates: torch.Tensor, level: float = 0.95) -> tuple[float, float]:
    """The mean of independent replicate estimates (``R ≥ 2``) and the half-width of its Student-t interval at
    ``level``: ``t_{(1+level)/2, R−1} · s / √R``."""
    from scipy.stats import t as student_t

    estimates = torch.as_tensor(estimates, dtype=torch.float64).reshape(-1)
    R = estimates.numel()
    if R < 2:
        raise ValueError(f"an interval needs at least two replicate estimates, got {R}")
    return (
        float(estimates.mean()),
        float(student_t.ppf(0.5 + 0.5 * level, R - 1) * estimates.std(unbiased=True) / math.sqrt(R)),
    )


@dataclass
class QuadratureResult:
    """What :func:`adaptive_gauss_kronrod` returns.

    Attributes:
        value: Σ over the final intervals of their K15 sums.
        error: Σ over the final intervals of |K15 − G7|.
        intervals: The final intervals ``(a, b)``, in order along ``[a, b]``.
        nodes, weights, values: The final intervals' nodes, K15 weights and integrand values
            (``15 · len(intervals)`` each, interval by interval).
        sources: For each final interval, ``(call, offset)``: which call of ``f`` evaluated it and
            where its 15 nodes start in that call's batch.
        calls: How many times ``f`` was called (1 + one per bisection).
    """

    value: float
    error: float
    intervals: list[tuple[float, float]]
    nodes: torch.Tensor
    weights: torch.Tensor
    values: torch.Tensor
    sources: list[tuple[int, int]]
    calls: int


def adaptive_gauss_kronrod(
    f: Callable[[torch.Tensor], torch.Tensor], a: float, b: float, *, max_nodes: int = 45, tol: float = 0.0
) -> QuadratureResult:
    """∫_a^b f by adaptive G7–K15: start with one interval, then bisect the interval with the largest
    ``|K15 − G7|`` (both halves evaluated in one call of ``f``) until the summed error is ≤ ``tol`` or
    another bisection would exceed ``max_nodes`` evaluations.

    Args:
        f: The integrand, called on a 1-D float64 tensor of nodes (15 or 30 per call) and returning
            their values (a batched ``f``, e.g. one batched rollout per call).
        a, b: The interval, ``a < b``.
        max_nodes: The budget of evaluations: 15 + 30·k.
        tol: Stop when the error estimate is at most this (0: spend the budget).
    """
    if not (math.isfinite(a) and math.isfinite(b) and a < b):
        raise ValueError(f"the interval must be finite with a < b, got [{a}, {b}]")
    if not isinstance(max_nodes, int) or isinstance(max_nodes, bool) or max_nodes < 15 or (max_nodes - 15) % 30:
        raise ValueError(
            f"max_nodes must be 15 + 30·k (k ≥ 0: one interval, then two per bisection), got {max_nodes!r}"
        )
    if not tol >= 0:
        raise ValueError(f"tol must be >= 0, got {tol}")
    calls = 0

    def evaluate(intervals):
        nonlocal calls
        rules = [kronrod_interval(lo, hi) for lo, hi in intervals]
        fx = f(torch.cat([r[0] for r in rules]))
        parts = []
        for i, (x, kw, gw) in enumerate(rules):
            fi = fx[15 * i : 15 * (i + 1)]
            parts.append(
                dict(
                    interval=intervals[i],
                    nodes=x,
                    kw=kw,
                    values=fi,
                    source=(calls, 15 * i),
                    K=float((kw * fi).sum()),
                    G=float((gw * fi).sum()),
                )
            )
        calls += 1
        return parts

    parts = evaluate([(float(a), float(b))])
    used = 15
    while True:
        err = sum(abs(p["K"] - p["G"]) for p in parts)
        if err <= tol or used + 30 > max_nodes:
            break
        worst = max(range(len(parts)), key=lambda i: abs(parts[i]["K"] - parts[i]["G"]))
        lo, hi = parts[worst]["interval"]
        mid = 0.5 * (lo + hi)
        parts = parts[:worst] + evaluate([(lo, mid), (mid, hi)]) + parts[worst + 1 :]
        used += 30
    return QuadratureResult(
        value=sum(p["K"] for p in parts),
        error=err,
        intervals=[p["interval"] for p in parts],
        nodes=torch.cat([p["nodes"] for p in parts]),
        weights=torch.cat([p["kw"] for p in parts]),
        values=torch.cat([p["values"] for p in parts]),
        sources=[p["source"] for p in parts],
        calls=calls,
    )
