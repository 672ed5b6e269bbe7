"""What a certificate covers: delay ranges and model uncertainty, and the checks of its inputs."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from controllers.base import DelayBounds

__all__ = ["DelayRanges", "Uncertainty"]


def _matrix(value: object, name: str, shape: tuple[int | None, int | None]) -> np.ndarray:
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: must be a numeric matrix") from None
    if arr.ndim == 1 and shape[0] == 1:
        arr = arr[None, :]
    if arr.ndim == 1 and shape[1] == 1:
        arr = arr[:, None]
    if arr.ndim != 2 or any(
        s is not None and s != a for s, a in zip(shape, arr.shape, strict=True)
    ):
        want = tuple("*" if s is None else s for s in shape)
        raise ValueError(f"{name}: must have shape {want}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: every entry must be finite")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class DelayRanges:
    """Both delay ranges of Theorem 1, each as the controllers take it [control steps].

    Attributes:
        output: [h1^O, h2^O] of the output (uplink, sensor -> cloud) delay d^O.
        input: [h1^I, h2^I] of the input (downlink, cloud -> actuator) delay d^I.
    """

    output: DelayBounds
    input: DelayBounds

    def __post_init__(self) -> None:
        for name in ("output", "input"):
            value = getattr(self, name)
            if not isinstance(value, DelayBounds):
                raise ValueError(f"{name}: must be a DelayBounds(low, high) [steps], got {value!r}")

    @property
    def tau(self) -> int:
        """Width of the input-delay range τ = h2^I - h1^I [steps]."""
        return self.input.high - self.input.low

    def describe(self) -> str:
        """The ranges as text, e.g. ``d^O in [4, 7], d^I in [3, 5]``."""
        o, i = self.output, self.input
        return f"d^O in [{o.low}, {o.high}], d^I in [{i.low}, {i.high}]"


@dataclass(frozen=True)
class Uncertainty:
    """Model uncertainty (ΔA, ΔB) = γ E Δ (H_A, H_B), ‖Δ‖ ≤ 1, and its averaged copy for ep.

    Attributes:
        E: (n, p) left structure.
        H_A: (q, n) right structure of ΔA.
        H_B: (q, m) right structure of ΔB.
        gamma: size γ >= 0.
        E_tilde: (n, n_e) left structure of the averaged uncertainty of the prediction error;
            None means the identity.
        gamma_tilde: its size γ̃ >= 0; None means γ.
    """

    E: np.ndarray
    H_A: np.ndarray
    H_B: np.ndarray
    gamma: float
    E_tilde: np.ndarray | None = None
    gamma_tilde: float | None = None

    def __post_init__(self) -> None:
        e = _matrix(self.E, "E", (None, None))
        n, p = e.shape
        ha = _matrix(self.H_A, "H_A", (None, n))
        hb = _matrix(self.H_B, "H_B", (ha.shape[0], None))
        if p != ha.shape[0] and p == 0:
            raise ValueError("E: must have at least one column")
        et = np.eye(n) if self.E_tilde is None else _matrix(self.E_tilde, "E_tilde", (n, None))
        et.setflags(write=False)
        for name, value in (("gamma", self.gamma), ("gamma_tilde", self.gamma_tilde)):
            if value is not None and (not np.isfinite(value) or value < 0):
                raise ValueError(f"{name}: must be a finite number >= 0, got {value!r}")
        object.__setattr__(self, "E", e)
        object.__setattr__(self, "H_A", ha)
        object.__setattr__(self, "H_B", hb)
        object.__setattr__(self, "E_tilde", et)
        object.__setattr__(self, "gamma", float(self.gamma))
        gt = self.gamma if self.gamma_tilde is None else self.gamma_tilde
        object.__setattr__(self, "gamma_tilde", float(gt))

    @classmethod
    def none(cls, n: int, m: int = 1) -> Uncertainty:
        """No model uncertainty (γ = γ̃ = 0) for an n-state, m-input model."""
        return cls(E=np.eye(n), H_A=np.zeros((n, n)), H_B=np.zeros((n, m)), gamma=0.0)

    @classmethod
    def from_directions(cls, dA: np.ndarray, dB: np.ndarray, band: float) -> Uncertainty:
        """Uncertainty (ΔA, ΔB) = δ·band·(dA, dB) for a scalar |δ| ≤ 1, widened to a full block.

        With E = I and (H_A, H_B) = (dA, dB), {Δ (dA, dB) : ‖Δ‖ ≤ 1} contains every δ (dA, dB)
        with |δ| ≤ 1 (take Δ = δ I), and E = I makes the averaged copy for ep exact (R6).

        Args:
            dA: (n, n) change of A per unit relative change of the uncertain parameter(s).
            dB: (n,) or (n, m) change of B.
            band: relative band, e.g. 0.1 for ±10 %.
        """
        dA = _matrix(dA, "dA", (None, None))
        dB = (
            _matrix(dB, "dB", (dA.shape[0], 1))
            if np.ndim(dB) == 1
            else _matrix(dB, "dB", (dA.shape[0], None))
        )
        return cls(E=np.eye(dA.shape[0]), H_A=dA, H_B=dB, gamma=float(band))


def _check_model(A: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    A = _matrix(A, "A", (None, None))
    n = A.shape[0]
    if A.shape != (n, n):
        raise ValueError(f"A: must be square, got {A.shape}")
    B = _matrix(B, "B", (n, 1)) if np.ndim(B) == 1 else _matrix(B, "B", (n, None))
    if np.linalg.cond(A) > 1e12:
        raise ValueError(
            "A: singular or nearly so (the predictor needs A^{-1}); check dt and the model"
        )
    return A, B
