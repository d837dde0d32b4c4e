"""The paper's results (Paul, Osborne & Whiteson, ICML 2019): the quartiles of final return it reports, by task
and method, for a report to set beside its own."""

from __future__ import annotations

__all__ = ["PAPER"]


PAPER_CLIFF = {  # the paper's Table 2: Q1 / median / Q3 over 10 seeds
    "fpo_ucb_s": "427.1 / 441.5 / 450.0",
    "fpo_ucb_a": "335.2 / 432.6 / 440.4",
    "fpo_fitbo_s": "428.1 / 443.6 / 453.1",
    "fpo_fitbo_a": "372.2 / 438.2 / 451.5",
    "naive": "−1478.7 / −135.5 / 243",
    "epopt": "−44.4 / 282.1 / 354.4",
    "random": "345.8 / 358.9 / 373.4",
    "aloq": "33.5 / 57.2 / 77.2",
}


# The MuJoCo columns used the paper's own reward constants, which it does not give: only the ordering compares.
PAPER_CHEETAH = {
    "fpo_ucb_s": "3913.7 / 5464.0 / 5905.5",
    "fpo_ucb_a": "4435.6 / 5231.8 / 5897.6",
    "fpo_fitbo_s": "2973.9 / 3187.2 / 3923.7",
    "fpo_fitbo_a": "3686.2 / 4091.1 / 7247.3",
    "naive": "1059.9 / 1071.1 / 1086.0",
    "epopt": "803.6 / 4066.0 / 4421.0",
    "random": "1722.3 / 2132.6 / 2645.5",
    "enum": "2442.8 / 2796.0 / 3428.4",
    "offer": "1093.9 / 1097.4 / 1111.2",
}


PAPER_ANT = {
    "fpo_ucb_s": "490.6 / 674.2 / 713.3",
    "fpo_ucb_a": "408.1 / 519.4 / 629.7",
    "fpo_fitbo_s": "626.8 / 704.2 / 770.0",
    "fpo_fitbo_a": "455.7 / 533.1 / 707.0",
    "naive": "−1746.9 / −1669.4 / −1585.2",
    "epopt": "−1732.3 / −1606.6 / −1454.5",
    "random": "460.3 / 575.6 / 640.4",
    "enum": "255.7 / 273.4 / 285.6",
}


# The paper's FITBO is FITBO's own, with the linearised likelihood: its numbers stand beside both of ours.
for _paper in (PAPER_CLIFF, PAPER_CHEETAH, PAPER_ANT):
    _paper.update({f"{m}_linearised": _paper[m] for m in ("fpo_fitbo_s", "fpo_fitbo_a")})


PAPER = {"cliff_walker": PAPER_CLIFF, "half_cheetah_sre": PAPER_CHEETAH, "ant_sre": PAPER_ANT}
