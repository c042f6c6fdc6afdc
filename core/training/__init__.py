"""Training: the datasets, the shared loop and each model's windows, options and checkpoint config."""
from .loop import FitResult, TrainConfig, fit

__all__ = ["FitResult", "TrainConfig", "fit"]
