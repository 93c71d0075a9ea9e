"""Exact geodesic (shortest through-fluid) distances in channels built from rectangles.

A fluid domain here is a union of closed axis-aligned rectangles, optionally periodic in y with
period ``height_um``. The shortest path between two points of a polygonal domain is a polyline
whose interior vertices are reflex corners of the domain (here: crossings of rectangle edges),
and whose straight pieces stay in the fluid.
So the exact distance is a shortest path in the *visibility graph* of the source, the candidate
corners and the target (Lee & Preparata 1984, doi:10.1002/net.3230140304). Visibility of a segment
is decided exactly: the segment is clipped against every rectangle (Liang-Barsky) and it is inside
the union when the clipped parameter intervals cover [0, 1].

In a y-periodic domain the rectangles and the target are repeated at shifts ``-H, 0, +H``, so
paths that cross the seam at most once each way are found (enough for the channels used in tests).

``straight_channel_distance_um`` is the special case of one straight periodic channel (every pair
of points sees each other): the Euclidean distance with the minimum image in y.

Builders for the test channels (``straight_channel``, ``l_bend_channel``, ``u_bend_channel``)
return rectangles whose edges lie on cell boundaries of a grid with spacing ``dx_um``, so that the
rasterised mask (``rasterise_rectangles``) has exactly the same walls as the analytic domain.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.sparse.csgraph import shortest_path

_EPS = 1e-9


@dataclass(frozen=True)
class Rectangle:
    """A closed axis-aligned fluid rectangle [x0_um, x1_um] × [y0_um, y1_um]."""

    x0_um: float
    """Left edge in µm."""
    y0_um: float
    """Bottom edge in µm."""
    x1_um: float
    """Right edge in µm."""
    y1_um: float
    """Top edge in µm."""

    def __post_init__(self) -> None:
        if not (self.x1_um > self.x0_um and self.y1_um > self.y0_um):
            raise ValueError(f"rectangle needs x1 > x0 and y1 > y0, got {self}")

    def corners(self) -> np.ndarray:
        """The four corners, shape [4, 2] (µm)."""
        return np.array([[self.x0_um, self.y0_um], [self.x1_um, self.y0_um],
                         [self.x1_um, self.y1_um], [self.x0_um, self.y1_um]])


@dataclass(frozen=True)
class Channel:
    """A test channel: its rectangles, domain size and a source point inside it."""

    rectangles: tuple[Rectangle, ...]
    """Fluid rectangles (their union is the fluid)."""
    width_um: float
    """Domain width in µm (walls at x = 0 and x = width)."""
    height_um: float
    """Domain height in µm (the period in y)."""
    source_um: tuple[float, float]
    """A source point inside the fluid, (x, y) in µm."""
    bend_corners_um: tuple[tuple[float, float], ...] = ()
    """Reflex corners that geodesics wrap around (for excluding their neighbourhood in tests)."""


def straight_channel_distance_um(
    source_um: Sequence[float], points_um: np.ndarray, height_um: float | None = None
) -> np.ndarray:
    """Distance inside one straight channel: Euclidean, with the minimum image in y if periodic.

    Args:
        source_um: (x, y) of the source in µm.
        points_um: [..., 2] positions in µm.
        height_um: period in y, or None for a non-periodic domain.

    Returns:
        [...] distances in µm.
    """
    points = np.asarray(points_um, dtype=np.float64)
    delta_x = points[..., 0] - source_um[0]
    delta_y = points[..., 1] - source_um[1]
    if height_um is not None:
        delta_y = delta_y - height_um * np.round(delta_y / height_um)
    return np.hypot(delta_x, delta_y)


def _shifted(rectangles: Sequence[Rectangle], height_um: float | None) -> np.ndarray:
    """Rectangles as an array [m, 4] = (x0, y0, x1, y1), repeated at y shifts -H, 0, +H."""
    base = np.array([[r.x0_um, r.y0_um, r.x1_um, r.y1_um] for r in rectangles], dtype=np.float64)
    if height_um is None:
        return base
    copies = [base + np.array([0.0, s * height_um, 0.0, s * height_um]) for s in (-1, 0, 1)]
    return np.concatenate(copies)


def segments_inside(starts: np.ndarray, ends: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """Whether each segment start->end lies in the union of the closed boxes.

    Args:
        starts: [n, 2] segment starts.
        ends: [n, 2] segment ends.
        boxes: [m, 4] boxes (x0, y0, x1, y1).

    Returns:
        [n] booleans.
    """
    direction = ends - starts                                    # [n, 2]
    t_low = np.zeros((starts.shape[0], boxes.shape[0]))
    t_high = np.ones_like(t_low)
    for axis in (0, 1):
        lower = boxes[None, :, axis]
        upper = boxes[None, :, axis + 2]
        origin = starts[:, None, axis]
        step = direction[:, None, axis]
        moving = np.abs(step) > _EPS
        with np.errstate(divide="ignore", invalid="ignore"):
            t_a = (lower - origin) / step
            t_b = (upper - origin) / step
        enter = np.where(moving, np.minimum(t_a, t_b), -np.inf)
        leave = np.where(moving, np.maximum(t_a, t_b), np.inf)
        inside_slab = (origin >= lower - _EPS) & (origin <= upper + _EPS)
        enter = np.where(moving | inside_slab, enter, np.inf)    # parallel and outside: empty
        leave = np.where(moving | inside_slab, leave, -np.inf)
        t_low = np.maximum(t_low, enter)
        t_high = np.minimum(t_high, leave)
    empty = t_low > t_high + _EPS
    t_low = np.where(empty, np.inf, t_low)
    t_high = np.where(empty, -np.inf, t_high)
    order = np.argsort(t_low, axis=1)
    t_low = np.take_along_axis(t_low, order, axis=1)
    t_high = np.take_along_axis(t_high, order, axis=1)
    reach = np.maximum.accumulate(t_high, axis=1)
    covered = t_low[:, 0] <= _EPS
    gaps = (t_low[:, 1:] > reach[:, :-1] + _EPS) & (reach[:, :-1] < 1.0 - _EPS)
    covered &= ~gaps.any(axis=1)
    covered &= reach[:, -1] >= 1.0 - _EPS
    return covered


def _candidate_vertices(boxes: np.ndarray) -> np.ndarray:
    """Every (x edge, y edge) crossing that lies in the closed union: a superset of the reflex
    corners (which include edge intersections of overlapping rectangles, not only their corners).
    """
    xs = np.unique(np.concatenate([boxes[:, 0], boxes[:, 2]]))
    ys = np.unique(np.concatenate([boxes[:, 1], boxes[:, 3]]))
    grid = np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1).reshape(-1, 2)
    inside = ((grid[:, None, 0] >= boxes[None, :, 0] - _EPS)
              & (grid[:, None, 0] <= boxes[None, :, 2] + _EPS)
              & (grid[:, None, 1] >= boxes[None, :, 1] - _EPS)
              & (grid[:, None, 1] <= boxes[None, :, 3] + _EPS)).any(axis=1)
    return grid[inside]


def rectangle_geodesic_um(
    source_um: Sequence[float],
    points_um: np.ndarray,
    rectangles: Sequence[Rectangle],
    height_um: float | None = None,
    chunk: int = 256,
) -> tuple[np.ndarray, np.ndarray]:
    """Exact through-fluid distance from a source to points in a union of rectangles.

    Args:
        source_um: (x, y) of the source in µm, inside the fluid.
        points_um: [n, 2] target positions in µm, inside the fluid.
        rectangles: the fluid rectangles.
        height_um: period in y, or None for a non-periodic domain.
        chunk: targets processed at once (memory bound).

    Returns:
        ``(distance_um [n], direction [n, 2])``: the geodesic distance (inf where unreachable) and
        the unit gradient of the distance at each target (from the last bend point, or the source,
        towards the target).
    """
    boxes = _shifted(rectangles, height_um)
    corners = _candidate_vertices(boxes)
    nodes = np.concatenate([np.asarray(source_um, dtype=np.float64)[None, :], corners])
    count = nodes.shape[0]
    first, second = np.triu_indices(count, k=1)
    visible = segments_inside(nodes[first], nodes[second], boxes)
    lengths = np.linalg.norm(nodes[first] - nodes[second], axis=1)
    graph = np.zeros((count, count))
    graph[first[visible], second[visible]] = lengths[visible]
    graph = graph + graph.T
    from_source = shortest_path(graph, method="D", directed=False, indices=0)  # [count]

    points = np.asarray(points_um, dtype=np.float64).reshape(-1, 2)
    shifts = [0.0] if height_um is None else [-height_um, 0.0, height_um]
    best = np.full(points.shape[0], np.inf)
    direction = np.zeros((points.shape[0], 2))
    reachable_nodes = np.flatnonzero(np.isfinite(from_source))
    for begin in range(0, points.shape[0], chunk):
        block = points[begin:begin + chunk]
        for shift in shifts:
            image = block + [0.0, shift]
            starts = np.repeat(nodes[reachable_nodes], image.shape[0], axis=0)
            ends = np.tile(image, (reachable_nodes.size, 1))
            seen = segments_inside(starts, ends, boxes).reshape(reachable_nodes.size, -1)
            legs = np.linalg.norm(ends - starts, axis=1).reshape(reachable_nodes.size, -1)
            total = np.where(seen, from_source[reachable_nodes][:, None] + legs, np.inf)
            winner = np.argmin(total, axis=0)
            value = total[winner, np.arange(image.shape[0])]
            better = value < best[begin:begin + chunk]
            rows = np.arange(begin, begin + image.shape[0])[better]
            best[rows] = value[better]
            last = nodes[reachable_nodes[winner[better]]]
            offset = image[better] - last
            norm = np.linalg.norm(offset, axis=1, keepdims=True)
            direction[rows] = offset / np.where(norm > 0, norm, 1.0)
    return best, direction


def rasterise_rectangles(
    rectangles: Sequence[Rectangle], nx: int, ny: int, dx_um: float
) -> np.ndarray:
    """Fluid mask uint8 [j, i]: 1 where the cell centre lies inside a rectangle (mod the period)."""
    x = (np.arange(nx) + 0.5) * dx_um
    y = (np.arange(ny) + 0.5) * dx_um
    height_um = ny * dx_um
    mask = np.zeros((ny, nx), dtype=bool)
    for r in rectangles:
        inside_x = (x > r.x0_um) & (x < r.x1_um)
        for shift in (-height_um, 0.0, height_um):
            inside_y = (y > r.y0_um + shift) & (y < r.y1_um + shift)
            mask |= inside_y[:, None] & inside_x[None, :]
    return mask.astype(np.uint8)


def straight_channel() -> Channel:
    """A vertical channel 8 µm wide spanning the periodic height 60 µm; source on its axis."""
    return Channel(
        rectangles=(Rectangle(6.0, 0.0, 14.0, 60.0),),
        width_um=20.0, height_um=60.0, source_um=(10.0, 20.0),
    )


def l_bend_channel() -> Channel:
    """A periodic main channel with an L-shaped dead-end side branch; source at the L's far end.

    Main channel x in [4, 10], all y. The arm leaves it to the right at y in [10, 16] up to
    x = 30, then the leg turns up at x in [24, 30] to y = 40. The source sits near the top of the
    leg, so points in the arm are reached around the inner corner (24, 16).
    """
    return Channel(
        rectangles=(Rectangle(4.0, 0.0, 10.0, 50.0), Rectangle(10.0, 10.0, 30.0, 16.0),
                    Rectangle(24.0, 10.0, 30.0, 40.0)),
        width_um=34.0, height_um=50.0, source_um=(27.0, 37.0),
        bend_corners_um=((24.0, 16.0), (10.0, 16.0), (10.0, 10.0)),
    )


def u_bend_channel() -> Channel:
    """A periodic main channel with a U-shaped dead-end branch; source at the U's closed end.

    Main channel x in [4, 10]. The lower arm runs right at y in [10, 16] to x = 40, the bend goes
    up at x in [34, 40] to y = 36, and the upper arm returns left at y in [30, 36] to x = 14, where
    it ends 4 µm short of the main channel. A point in the lower arm just below the source is
    ~20 µm away in a straight line but ~60 µm along the fluid.
    """
    return Channel(
        rectangles=(Rectangle(4.0, 0.0, 10.0, 60.0), Rectangle(10.0, 10.0, 40.0, 16.0),
                    Rectangle(34.0, 10.0, 40.0, 36.0), Rectangle(14.0, 30.0, 40.0, 36.0)),
        width_um=44.0, height_um=60.0, source_um=(17.0, 33.0),
        bend_corners_um=((34.0, 30.0), (34.0, 16.0), (10.0, 16.0), (10.0, 10.0)),
    )
