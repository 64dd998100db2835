"""Input validation shared by the verification checks (private)."""

from __future__ import annotations

from typing import Any

import numpy as np

__all__: list[str] = []


def real_vector(value: Any, name: str) -> np.ndarray:
    """Return ``value`` as a finite 1-D float array or raise ValueError."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a 1-D sequence of real numbers, got {value!r}") from exc
    if arr.ndim == 0:
        arr = arr.reshape(1)
    if arr.ndim != 1:
        raise ValueError(f"{name} must be 1-D, got an array of shape {arr.shape}")
    if arr.size == 0:
        raise ValueError(f"{name} must have at least one coefficient, got an empty sequence")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    return arr
