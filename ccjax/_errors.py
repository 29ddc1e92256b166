"""Errors raised for bad meshes and bad input. Every message names the offending elements."""

import enum

import numpy as np

__all__ = ["TopologyError", "TopologyErrorCode", "InputError"]

_MAX_LISTED = 10


class TopologyErrorCode(enum.Enum):
    """What is wrong with a mesh's connectivity."""

    EMPTY_MESH = "mesh has no faces"
    INDEX_OUT_OF_RANGE = "vertex index out of range"
    DEGENERATE_FACE = "face with fewer than 3 vertices"
    REPEATED_VERTEX = "face uses the same vertex more than once"
    NON_MANIFOLD_EDGE = "edge shared by more than two faces"
    INCONSISTENT_ORIENTATION = "edge used twice in the same direction (faces not consistently oriented)"
    NON_MANIFOLD_VERTEX = "vertex whose faces form more than one fan"
    BAD_TAG = "invalid crease, corner or hole tag"


class TopologyError(ValueError):
    """A mesh whose connectivity ccjax cannot subdivide.

    **Attributes:**

    - `code`: a `TopologyErrorCode`.
    - `indices`: `(k,)` or `(k, m)` int array of every offending element (faces, edges as vertex pairs or
      vertices, as the message says).
    """

    def __init__(self, code: TopologyErrorCode, indices, detail: str, hint: str = ""):
        self.code = code
        self.indices = np.asarray(indices)
        message = f"{code.name}: {code.value}: {detail}"
        if hint:
            message += f". {hint}"
        super().__init__(message)


class InputError(ValueError):
    """Bad numeric input: positions with NaN/Inf, wrong shapes, parameters out of range."""


def list_some(items, max_listed: int = _MAX_LISTED) -> str:
    """Formats the first few items of a sequence, saying how many more there are."""
    items = [_plain(item) for item in items]
    shown = ", ".join(str(item) for item in items[:max_listed])
    more = len(items) - max_listed
    return shown + (f" (and {more} more)" if more > 0 else "")


def _plain(item):
    array = np.asarray(item)
    if array.ndim == 0:
        return array.item()
    return tuple(array.tolist())
