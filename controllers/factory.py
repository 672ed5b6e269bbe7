"""Build a controller by its name (the names of docs/architecture.md §7)."""

from __future__ import annotations

import numpy as np

from controllers.base import Controller, DelayBounds, LinearModelData
from controllers.lqr import LQRController
from controllers.mpc import DelayAwareMPC, MPCConfig, MPCController
from controllers.predictor_observer import (
    ControlLaw,
    Formulation,
    GonzalezController,
    PredictorObserver,
)

__all__ = ["CONTROLLER_NAMES", "make_controller"]

CONTROLLER_NAMES = ("lqr", "mpc", "mpc-delay-aware", "gonzalez", "proposed")


def make_controller(
    name: str,
    model: LinearModelData,
    K_lqr: np.ndarray,
    K: np.ndarray,
    L: np.ndarray,
    output_bounds: DelayBounds,
    input_bounds: DelayBounds,
    mpc: MPCConfig | None = None,
    law: ControlLaw = "s-inverse",
    u_max: float | None = None,
    formulation: Formulation = "state",
) -> Controller:
    """A controller by name.

    Args:
        name: one of ``lqr``, ``mpc``, ``mpc-delay-aware``, ``gonzalez``, ``proposed``.
        model: the controllers' nominal discrete model.
        K_lqr: (1, n) gain of the LQR.
        K: (1, n) gain of the predictor-observers.
        L: (n, n) observer gain.
        output_bounds: [h1^O, h2^O] as the controllers are told.
        input_bounds: [h1^I, h2^I] as the controllers are told.
        mpc: MPC design parameters (Table 3 by default).
        law: the predictor-observers' control law.
        u_max: steering saturation of LQR and the predictor-observers [rad] (None: none).
        formulation: the predictor-observers' arithmetic, ``paper`` or ``state``.

    Raises:
        ValueError: for an unknown name (listing the allowed ones) or bad gains.
    """
    if name == "lqr":
        return LQRController(K_lqr, u_max=u_max)
    if name == "mpc":
        return MPCController(model, mpc)
    if name == "mpc-delay-aware":
        return DelayAwareMPC(model, input_bounds, mpc, max_output_delay=max(output_bounds.high, 1))
    if name == "proposed":
        return PredictorObserver(model, K, L, output_bounds, input_bounds, law, u_max, formulation)
    if name == "gonzalez":
        return GonzalezController(model, K, L, output_bounds, input_bounds, law, u_max, formulation)
    raise ValueError(f"controller: unknown name {name!r}; allowed: {', '.join(CONTROLLER_NAMES)}")
