"""The run in progress: its progress lines and the demonstration sets its fits use.

Progress lines of the slow phases (recording, fitting, building a loop; ``say``) go to the print
function of the run in progress (``progress_to`` for a block, ``send_to`` for the rest of a
context: the head of a recipe's run); ``collect_demos()`` hands the demonstrations a fit used
(``keep_demos``) to its caller (``jaxtele.engine.pipeline`` saves them beside the model). Context
variables, so runs in threads or asyncio tasks keep their own.
"""

from __future__ import annotations

import contextlib
import contextvars
from collections.abc import Callable, Iterator
from typing import Any

__all__ = ["say", "progress_to", "send_to", "collect_demos", "keep_demos"]

_PROGRESS: contextvars.ContextVar = contextvars.ContextVar("jaxtele_progress", default=None)
_COLLECT: contextvars.ContextVar = contextvars.ContextVar("jaxtele_collect_demos", default=None)


def say(message: str) -> None:
    """A progress line to the print function of the run in progress (silent without one)."""
    fn = _PROGRESS.get()
    if fn is not None:
        fn(message)


def send_to(print_fn: Callable[[str], Any] | None) -> None:
    """Progress lines (``say``) go to print_fn (None: silent) from now on in this context."""
    _PROGRESS.set(print_fn)


@contextlib.contextmanager
def progress_to(print_fn: Callable[[str], Any] | None) -> Iterator[None]:
    """Progress lines (``say``) go to print_fn (None: silent) within the block."""
    token = _PROGRESS.set(print_fn)
    try:
        yield
    finally:
        _PROGRESS.reset(token)


@contextlib.contextmanager
def collect_demos() -> Iterator[list]:
    """Within the block, every demonstration set a fit uses (``keep_demos``) is appended to the
    yielded list."""
    got: list = []
    token = _COLLECT.set(got)
    try:
        yield got
    finally:
        _COLLECT.reset(token)


def keep_demos(demos: Any) -> None:
    """Hand a fit's demonstrations to the ``collect_demos`` block in progress (none: dropped)."""
    got = _COLLECT.get()
    if got is not None:
        got.append(demos)
