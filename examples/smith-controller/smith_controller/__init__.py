"""A Smith-predictor-style lateral controller, packaged outside the testbed."""

from smith_controller.smith import SmithPredictor

__all__ = ["SmithPredictor"]
