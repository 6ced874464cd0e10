"""The real demonstrations shipped with jaxtele (pbdlib-python, Idiap, MIT licence; see data/README.md).

- ``load_reach()``: 9 mouse-drawn 2-D reaching motions (72 to 92 samples) with two task frames each
  (start, target),
  the TP-HSMM example of paper 000 at small scale. Positions are in the tens (about -50..55).
- ``load_letters()``: the 2-D handwritten letters A-Z, 10 to 16 demonstrations of 200 samples each
  (data/README.md says 10; the file holds 10-16 per letter).

Arrays are float64 NumPy; convert with ``jnp.asarray`` (which follows jax's x64 setting).
"""

from __future__ import annotations

import io
import string
from collections.abc import Iterable
from importlib import resources
from typing import NamedTuple

import numpy as np

from jaxtele.core import _validate
from jaxtele.core.tphsmm import Frames

__all__ = ["ReachData", "load_reach", "load_letters"]


class ReachData(NamedTuple):
    """demos: (N, T_max, 2) positions, each padded after its length with its last sample;
    lengths: (N,) int32 valid lengths; frames: Frames(A (N, P=2, 2, 2), b (N, P=2, 2)), frame 0 at
    the start position, frame 1 at the target (oriented: A is a rotation for some demonstrations)."""

    demos: np.ndarray
    lengths: np.ndarray
    frames: Frames


def _npz(name: str):
    data = resources.files("jaxtele.data").joinpath(name).read_bytes()
    return np.load(io.BytesIO(data))


def load_reach() -> ReachData:
    """The reach-to-target demonstrations, padded to a common length.

    Upstream stores the frames at every time step; they do not move during a demonstration, so
    step 0 is taken. Use ``lengths`` in fits: padding is only there to make one array.
    """
    d = _npz("reach_target.npz")
    n = len([k for k in d.files if k.startswith("x_")])
    xs = [np.asarray(d[f"x_{i}"], dtype=np.float64) for i in range(n)]
    lengths = np.array([len(x) for x in xs], dtype=np.int32)
    t_max = int(lengths.max())
    # Edge padding keeps the padded tail finite and on the trajectory (harmless if a mask is missed).
    demos = np.stack([np.pad(x, ((0, t_max - len(x)), (0, 0)), mode="edge") for x in xs])
    A = np.stack([np.asarray(d[f"A_{i}"][0], dtype=np.float64) for i in range(n)])
    b = np.stack([np.asarray(d[f"b_{i}"][0], dtype=np.float64) for i in range(n)])
    return ReachData(demos, lengths, Frames(A, b))


def _resample(x: np.ndarray, n_samples: int) -> np.ndarray:
    """Linear resampling in time of x (..., T, D) to (..., n_samples, D), keeping both ends."""
    t_old = np.linspace(0.0, 1.0, x.shape[-2])
    t_new = np.linspace(0.0, 1.0, n_samples)
    flat = x.reshape(-1, x.shape[-2], x.shape[-1])
    out = np.stack(
        [np.stack([np.interp(t_new, t_old, seq[:, k]) for k in range(seq.shape[1])], axis=-1) for seq in flat]
    )
    return out.reshape(x.shape[:-2] + (n_samples, x.shape[-1]))


def load_letters(letters: Iterable[str] | None = None, n_samples: int | None = None) -> dict[str, np.ndarray]:
    """Handwritten 2-D letters: {letter: (N_letter, n_samples or 200, 2)}, N_letter in 10..16.

    letters: an iterable of upper-case letters (e.g. "ABC" or ["A", "B"]); None means A-Z.
    n_samples: resample each demonstration linearly in time to this many samples (ends kept).
    """
    d = _npz("letters2d.npz")
    available = [c for c in string.ascii_uppercase if f"{c}_pos" in d.files]
    if letters is None:
        wanted = available
    else:
        if isinstance(letters, str):
            wanted = list(letters)
        else:
            try:
                wanted = list(letters)
            except TypeError:
                raise ValueError(f"letters: expected a string or an iterable of letters, got {letters!r}") from None
        bad = [c for c in wanted if not isinstance(c, str) or c not in available]
        if bad or not wanted:
            raise ValueError(f"letters: expected letters among {''.join(available)}, got {letters!r}")
    if n_samples is not None:
        n_samples = _validate.positive_int("n_samples", n_samples, minimum=2)
    out = {}
    for c in wanted:
        x = np.asarray(d[f"{c}_pos"], dtype=np.float64)
        out[c] = x if n_samples is None or n_samples == x.shape[1] else _resample(x, int(n_samples))
    return out
