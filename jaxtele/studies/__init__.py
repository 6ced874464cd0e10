"""Studies over many runs: sweeps, gradient tuning, sensitivity, the predictor benchmark, the demo, benchmark timing.

Submodules load on first use.
"""

from jaxtele.core import lazy_submodules

__getattr__ = lazy_submodules(__name__)
