"""Random-number-generator states as plain data, for checkpoints read with ``weights_only=True``.

A ``torch.Generator`` is saved through ``get_state()`` / ``set_state()`` (a byte
tensor); a pickled generator does not load under ``weights_only``. A NumPy
``Generator``'s bit-generator state holds 128-bit integers, kept here as decimal
strings so that every serialiser (JSON included) carries them exactly.
"""

from __future__ import annotations

import numpy as np

__all__ = ["numpy_rng_state", "set_numpy_rng_state"]


def _stringify(value):
    if isinstance(value, dict):
        return {k: _stringify(v) for k, v in value.items()}
    if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
        return str(int(value))
    return value


def _integers(value):
    if isinstance(value, dict):
        return {k: _integers(v) for k, v in value.items()}
    if isinstance(value, str) and value.lstrip("-").isdigit():
        return int(value)
    return value


def numpy_rng_state(rng: np.random.Generator) -> dict:
    """The state of ``rng``'s bit generator, its integers as decimal strings."""
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    return _stringify(rng.bit_generator.state)


def set_numpy_rng_state(rng: np.random.Generator, state: dict) -> None:
    """Restores a state from :func:`numpy_rng_state` into ``rng`` (same bit generator)."""
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    if not isinstance(state, dict) or state.get("bit_generator") != type(rng.bit_generator).__name__:
        raise ValueError(
            f"state must be a {type(rng.bit_generator).__name__} state from numpy_rng_state, "
            f"got {state.get('bit_generator') if isinstance(state, dict) else type(state).__name__}"
        )
    rng.bit_generator.state = _integers(state)
