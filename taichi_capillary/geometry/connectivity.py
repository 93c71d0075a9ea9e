"""Fluid components of a y-periodic mask and whether they percolate through the seam.

Connectivity is 4-neighbour throughout: two fluid cells that touch only at a corner form a
sub-pixel throat that the lattice does not resolve, so they count as separate.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from taichi_capillary.geometry.value import Geometry, as_fluid

FOUR_NEIGHBOURS = ndimage.generate_binary_structure(2, 1)
"""The 4-neighbour structuring element used for fluid connectivity."""
def label_with_winding(fluid: np.ndarray) -> tuple[np.ndarray, int, np.ndarray]:
    """Periodic-in-y components of ``fluid`` and whether each percolates.

    The non-periodic labels are joined across the seam (row 0 with row ny-1), each seam link
    carrying a shift of one period. A periodic component percolates (its copies in the infinite
    strip join into one unbounded cluster) exactly when some cycle of links has a nonzero total
    shift, found by giving every label a period offset while walking the link graph.

    Returns:
        labels (0 = wall, 1..n), n, and a bool array ``percolates[1..n]`` (index 0 unused).
    """
    raw, count = ndimage.label(fluid, structure=FOUR_NEIGHBOURS)
    links = np.nonzero(fluid[0] & fluid[-1])[0]
    pairs = np.unique(np.stack([raw[-1, links], raw[0, links]], axis=1), axis=0)
    neighbours: dict[int, list[tuple[int, int]]] = {}
    for top, bottom in pairs:  # going up from the top row re-enters at the bottom: shift +1
        neighbours.setdefault(int(top), []).append((int(bottom), 1))
        neighbours.setdefault(int(bottom), []).append((int(top), -1))
    root = np.arange(count + 1)
    offset = np.zeros(count + 1, dtype=np.int64)
    seen = np.zeros(count + 1, dtype=bool)
    winds: dict[int, bool] = {}
    for start in neighbours:
        if seen[start]:
            continue
        seen[start] = True
        stack, winding = [start], False
        while stack:
            label = stack.pop()
            root[label] = start
            for other, shift in neighbours.get(label, []):
                if not seen[other]:
                    seen[other] = True
                    offset[other] = offset[label] + shift
                    stack.append(other)
                elif offset[other] != offset[label] + shift:
                    winding = True
        winds[start] = winding
    roots = np.unique(root[1:])
    relabel = np.zeros(count + 1, dtype=np.int32)
    relabel[roots] = np.arange(1, roots.size + 1)
    labels = relabel[root][raw]
    percolates = np.zeros(roots.size + 1, dtype=bool)
    for start, winding in winds.items():
        percolates[relabel[start]] = winding
    return labels.astype(np.int32), int(roots.size), percolates


def periodic_components(mask: np.ndarray | Geometry) -> np.ndarray:
    """Labels of the fluid components with the y-seam joined (0 = wall, 1..n = ``labels.max()``)."""
    return label_with_winding(as_fluid(mask))[0]


def percolating_fluid(mask: np.ndarray | Geometry) -> np.ndarray:
    """Bool mask of the fluid whose component percolates through the periodic y-seam."""
    labels, _, percolates = label_with_winding(as_fluid(mask))
    return percolates[labels] & (labels > 0)
