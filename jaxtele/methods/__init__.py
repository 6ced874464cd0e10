"""The papers' methods: goal predictors, arbiters, assistance, intent classifiers, one module each.

Submodules load on first use.
"""

from jaxtele.core import lazy_submodules

__getattr__ = lazy_submodules(__name__)
