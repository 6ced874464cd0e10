"""Core models and numerics: Gaussians, HMM / HSMM / TP-HSMM, LQR, DTW, manifolds, checkpoints.

Submodules load on first use. ``lazy_submodules`` lives here, in the lowest layer of the package, so
that every folder above may give itself the same first-use loading.
"""

from collections.abc import Callable
from importlib import import_module as _import_module
from types import ModuleType


def lazy_submodules(package: str) -> Callable[[str], ModuleType]:
    """The module ``__getattr__`` (PEP 562) of a package whose submodules load on first use.

    ``package.name`` imports ``package.name``. A name that is no submodule raises AttributeError (so
    ``hasattr`` and ``getattr(..., default)`` work); a submodule whose own imports fail raises their
    error, never a misleading AttributeError.
    """

    def __getattr__(name: str) -> ModuleType:
        try:
            return _import_module(f"{package}.{name}")
        except ModuleNotFoundError as e:
            if e.name != f"{package}.{name}":
                raise
            raise AttributeError(f"module {package!r} has no attribute {name!r}") from None

    return __getattr__


__getattr__ = lazy_submodules(__name__)
