"""Colours people compare runs by: the codemap image (the paper's Fig. 5) and a stable colour per behavior name."""

from __future__ import annotations

import zlib
from collections.abc import Sequence

import numpy as np

__all__ = ["symbol_palette", "codemap_image", "codemap_order", "behavior_palette", "extend_palette", "behavior_colors"]

_BEHAVIOR_COLOURS = (
    *((31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189)),
    *((140, 86, 75), (227, 119, 194), (188, 189, 34), (23, 190, 207)),
    *((174, 199, 232), (255, 187, 120), (152, 223, 138), (255, 152, 150), (197, 176, 213)),
    *((196, 156, 148), (247, 182, 210), (219, 219, 141), (158, 218, 229)),
)
"""Matplotlib's tab20 without its greys (grey is "no behavior"): dark hues, then their light ones."""
_NONE = (150, 150, 150)


def symbol_palette(base: int) -> np.ndarray:
    """RGB (base, 3) uint8: row 0 (null / padding) black, row 1 (t, straight on) light grey, turns in hues."""
    k = int(base)
    pal = np.zeros((k, 3), dtype=np.uint8)
    pal[1] = (215, 215, 215)
    n = k - 2
    hues = (np.arange(n) * 0.618033988749895) % 1.0  # golden-ratio hues: neighbours differ
    sat = np.where(np.arange(n) % 2 == 0, 0.85, 0.6)
    val = np.where(np.arange(n) % 3 == 0, 0.95, 0.75)
    h6 = hues * 6
    i = np.floor(h6).astype(int) % 6
    f = h6 - np.floor(h6)
    p, q, t = val * (1 - sat), val * (1 - f * sat), val * (1 - (1 - f) * sat)
    rgb = np.choose(
        i[:, None].repeat(3, 1),
        [np.c_[val, t, p], np.c_[q, val, p], np.c_[p, val, t], np.c_[p, q, val], np.c_[t, p, val], np.c_[val, p, q]],
    )
    pal[2:] = np.round(rgb * 255).astype(np.uint8)
    return pal


def codemap_image(rows: Sequence[np.ndarray], base: int) -> np.ndarray:
    """The paper's colour-coded map: (runs, longest grammar, 3) uint8, one row per run, black padding."""
    width = max((len(r) for r in rows), default=0) or 1
    pal = symbol_palette(base)
    ids = np.zeros((len(rows), width), dtype=np.int64)
    for i, r in enumerate(rows):
        ids[i, : len(r)] = r
    return pal[ids]


def codemap_order(outcomes: Sequence[str | None], sources: Sequence[str], run_ids: Sequence[str]) -> list[int]:
    """Row order of a codemap: successes, then failures, then unknown; by set and run id within."""
    rank = {"success": 0, "failure": 1}
    return sorted(range(len(run_ids)), key=lambda i: (rank.get(outcomes[i] or "", 2), sources[i], run_ids[i]))


def _slot(name: str) -> int:
    return zlib.crc32(name.encode()) % len(_BEHAVIOR_COLOURS)


def behavior_palette(names: Sequence[str]) -> dict[str, tuple[int, int, int]]:
    """A colour per behavior name, chosen by the name (a CRC-32 of it picks one of 18), so a name
    has the same colour in every task where no other name of the task took it first (in sorted
    order, the next free colour then); the names of one task always differ in colour (up to 18);
    ``""`` (none) is grey."""
    pal: dict[str, tuple[int, int, int]] = {"": _NONE}
    for n in sorted({n for n in names if n}):
        extend_palette(pal, n)
    return pal


def extend_palette(palette: dict[str, tuple[int, int, int]], name: str) -> tuple[int, int, int]:
    """The colour of ``name``, adding it when new (its own colour, or the next one not yet in
    ``palette``): a behavior first seen live gets a colour and earlier ones keep theirs."""
    if name not in palette:
        used = set(palette.values())
        k = len(_BEHAVIOR_COLOURS)
        free = [_BEHAVIOR_COLOURS[(_slot(name) + i) % k] for i in range(k)]
        palette[name] = next((c for c in free if c not in used), free[0])
    return palette[name]


def behavior_colors(names: Sequence[str], palette: dict[str, tuple[int, int, int]] | None = None) -> np.ndarray:
    """RGB (n, 3) uint8 for behavior names (``palette`` from ``behavior_palette``; default: these names')."""
    pal = palette or behavior_palette(names)
    return np.array([pal.get(b, _NONE) for b in names], dtype=np.uint8).reshape(-1, 3)
