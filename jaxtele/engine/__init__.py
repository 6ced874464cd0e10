"""The config engine and the pipeline: configs, fit-build-evaluate, results folders, reports.

Submodules load on first use.
"""

from jaxtele.core import lazy_submodules

__getattr__ = lazy_submodules(__name__)
