"""PI baseline speed controller (paper, sec. 5)."""
from .pi import ANTIWINDUP, PI_CONFIGS, PIController, PIParams, pi_params_for

__all__ = ["PIController", "PIParams", "ANTIWINDUP", "PI_CONFIGS", "pi_params_for"]
