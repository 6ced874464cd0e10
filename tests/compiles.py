"""Counting XLA compilations in tests (jax.monitoring's backend-compile event)."""
from __future__ import annotations

import contextlib

import jax

_EVENT = "/jax/core/compile/backend_compile_duration"
_total = [0]


def _listener(event, duration, **kwargs):
    if event == _EVENT:
        _total[0] += 1


jax.monitoring.register_event_duration_secs_listener(_listener)


@contextlib.contextmanager
def count_compiles():
    """with count_compiles() as c: ...; c["n"] is the number of XLA compilations in the block."""
    box = {"n": 0}
    start = _total[0]
    try:
        yield box
    finally:
        box["n"] = _total[0] - start


def assert_compiles_once(fn, *calls):
    """fn(*args) for every args in calls (the same shapes, other values): the first call may
    compile, the later ones must not. Returns the outputs."""
    outs = [fn(*calls[0])]
    with count_compiles() as c:
        outs += [fn(*args) for args in calls[1:]]
    assert c["n"] == 0, f"{getattr(fn, '__name__', fn)} compiled {c['n']} more times for new values of the same shapes"
    return outs
