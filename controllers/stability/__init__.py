"""Stability certificate of the predictor-observer loop (Theorem 1 + Lemma 1) and CCL gain design.

One module per seam (docs/certificate.md):

* :mod:`controllers.stability.ranges`: what a certificate covers (delay ranges, model uncertainty).
* :mod:`controllers.stability.theorem1`: Theorem 1's interconnection M_s for one output delay.
* :mod:`controllers.stability.lemma1`: Lemma 1's LMI, decay-rate bisection, eigvalsh re-check.
* :mod:`controllers.stability.ccl`: gain design by cone complementarity linearisation.
"""

from controllers.stability.ccl import (
    Design,
    DesignInfeasible,
    RangeDesign,
    design_ccl,
    design_largest_range,
)
from controllers.stability.lemma1 import Certificate, certify, lemma1_matrix, recheck
from controllers.stability.ranges import DelayRanges, Uncertainty
from controllers.stability.theorem1 import (
    Channel,
    Interconnection,
    drop_unread_states,
    interconnection,
    predictor_scaling,
    predictor_scaling_inv,
    restrict,
)

__all__ = [
    "Certificate",
    "Channel",
    "DelayRanges",
    "Design",
    "DesignInfeasible",
    "Interconnection",
    "RangeDesign",
    "Uncertainty",
    "certify",
    "design_ccl",
    "design_largest_range",
    "drop_unread_states",
    "interconnection",
    "lemma1_matrix",
    "predictor_scaling",
    "predictor_scaling_inv",
    "recheck",
    "restrict",
]
