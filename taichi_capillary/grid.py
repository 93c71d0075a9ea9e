"""The square lattice every component lives on (docs/model.md#units).

One ``Grid`` value (cell counts, cell size, periodicity) is held by the geometry, the flow, the
chemical field and the particle engine, so that sizes, cell centres and the minimum image are
written once. Arrays on the grid are indexed ``[j, i]`` (row ``j`` = y, column ``i`` = x), row
``j = 0`` at the bottom of the domain, so ``Grid.shape == (ny, nx)`` matches ``Geometry.mask``.

``minimum_image_um`` is the NumPy version; ``minimum_image`` is its ``@ti.func`` twin for kernels
(``from taichi_capillary.grid import minimum_image``). Taichi is imported only when that twin is
first asked for, so the geometry, flow and field modules load without it; ``ti.init`` is never
called here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property, lru_cache
from typing import Any

import numpy as np


class GridError(ValueError):
    """A grid description is unusable; the message says what is wrong and how to fix it."""


@dataclass(frozen=True)
class Grid:
    """A rectangular lattice of ``nx`` × ``ny`` square cells of side ``dx_um``."""

    nx: int
    """Cells along x (columns, index i)."""
    ny: int
    """Cells along y (rows, index j)."""
    dx_um: float
    """Cell side (lattice spacing) in µm."""
    periodic_x: bool = False
    """Whether x wraps around (capillary beds: no, walls bound x)."""
    periodic_y: bool = True
    """Whether y wraps around (capillary beds: yes, the seam joins top and bottom)."""

    def __post_init__(self) -> None:
        for name in ("nx", "ny"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise GridError(f"{name} must be a positive whole number of cells, got {value!r}")
            object.__setattr__(self, name, int(value))
        if not (isinstance(self.dx_um, (int, float, np.floating)) and math.isfinite(self.dx_um)
                and self.dx_um > 0):
            raise GridError(f"dx_um must be a positive finite cell size in µm, got {self.dx_um!r}")
        object.__setattr__(self, "dx_um", float(self.dx_um))
        for name in ("periodic_x", "periodic_y"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise GridError(f"{name} must be True or False, got {getattr(self, name)!r}")
            object.__setattr__(self, name, bool(getattr(self, name)))

    @staticmethod
    def of_shape(shape: tuple[int, ...], dx_um: float, periodic_x: bool = False,
                 periodic_y: bool = True) -> Grid:
        """The grid of a ``[j, i]`` array of this shape (``(ny, nx)``)."""
        if len(shape) != 2:
            raise GridError(f"a grid array must be 2-D [j, i], got shape {tuple(shape)}")
        return Grid(int(shape[1]), int(shape[0]), dx_um, periodic_x, periodic_y)

    @property
    def shape(self) -> tuple[int, int]:
        """``(ny, nx)``: the shape of arrays indexed ``[j, i]``."""
        return (self.ny, self.nx)

    @property
    def width_um(self) -> float:
        """Domain extent along x in µm (nx · dx)."""
        return self.nx * self.dx_um

    @property
    def height_um(self) -> float:
        """Domain extent along y in µm (ny · dx)."""
        return self.ny * self.dx_um

    @property
    def area_um2(self) -> float:
        """Domain area in µm²."""
        return self.width_um * self.height_um

    @property
    def periods_um(self) -> tuple[float, float]:
        """``(width_um, height_um)``, the periods used by the minimum image."""
        return (self.width_um, self.height_um)

    def cell_centre_um(self, i: np.ndarray | int, j: np.ndarray | int) -> tuple:
        """Centre of cell (i, j): ((i + 1/2) dx, (j + 1/2) dx)."""
        return ((np.asarray(i) + 0.5) * self.dx_um, (np.asarray(j) + 0.5) * self.dx_um)

    def cell_centres_um(self) -> tuple[np.ndarray, np.ndarray]:
        """x and y of every cell centre as two ``[j, i]`` arrays of shape ``(ny, nx)``."""
        j, i = np.indices(self.shape)
        return self.cell_centre_um(i, j)

    def cell_of_um(self, x_um: np.ndarray | float, y_um: np.ndarray | float) -> tuple:
        """Indices (i, j) of the cell containing each point (periodic axes wrapped, others
        clipped to the grid)."""
        i = np.floor(np.asarray(x_um, dtype=np.float64) / self.dx_um).astype(np.int64)
        j = np.floor(np.asarray(y_um, dtype=np.float64) / self.dx_um).astype(np.int64)
        i = np.mod(i, self.nx) if self.periodic_x else np.clip(i, 0, self.nx - 1)
        j = np.mod(j, self.ny) if self.periodic_y else np.clip(j, 0, self.ny - 1)
        return i, j

    def minimum_image_um(self, delta_um: np.ndarray) -> np.ndarray:
        """Shortest periodic separation of displacement vectors ``delta_um[..., 2]`` (x, y).

        Periodic axes are folded into [-period/2, period/2]; bounded axes are unchanged.
        """
        delta = np.array(delta_um, dtype=np.float64, copy=True)
        if delta.ndim == 0 or delta.shape[-1] != 2:
            raise GridError(f"displacements must have a last axis of length 2 (x, y), "
                            f"got shape {delta.shape}")
        for axis, (periodic, period) in enumerate(zip((self.periodic_x, self.periodic_y),
                                                      self.periods_um, strict=True)):
            if periodic:
                delta[..., axis] = minimum_image_along(delta[..., axis], period)
        return delta

    def wrap_um(self, position_um: np.ndarray) -> np.ndarray:
        """Positions ``[..., 2]`` wrapped into [0, period) along the periodic axes."""
        position = np.array(position_um, dtype=np.float64, copy=True)
        for axis, (periodic, period) in enumerate(zip((self.periodic_x, self.periodic_y),
                                                      self.periods_um, strict=True)):
            if periodic:
                position[..., axis] = np.mod(position[..., axis], period)
        return position


def minimum_image_along(delta: np.ndarray | float, period: float) -> np.ndarray:
    """Shortest periodic separation along one axis: ``delta - period · round(delta / period)``
    (in the dtype of ``delta``: float32 displacements stay float32)."""
    delta = np.asarray(delta)
    return delta - period * np.round(delta / period)


@lru_cache(maxsize=1)
def _taichi_minimum_image() -> Any:
    import taichi as ti

    @ti.func
    def minimum_image(d, period):
        """Kernel twin of :func:`minimum_image_along`: ``d - period · round(d / period)``."""
        return d - period * ti.round(d / period)

    return minimum_image


@lru_cache(maxsize=1)
def _taichi_minimum_image_within() -> Any:
    import taichi as ti

    @ti.func
    def minimum_image_within(d, period, periodic):
        """Kernel form for the separation of two positions inside the domain (|d| < period,
        as for wrapped particle positions): one fold by a whole period, no division (the
        particle pair loops call it for every pair); ``d`` unchanged when ``periodic`` is 0.
        Equals :func:`minimum_image_along` there, but at exact half-period ties."""
        result = d
        if periodic != 0:
            half = 0.5 * period
            if result > half:
                result -= period
            elif result < -half:
                result += period
        return result

    return minimum_image_within


def __getattr__(name: str) -> Any:
    # ``minimum_image``, ``minimum_image_within``: the @ti.func twins, built (importing taichi)
    # on first use.
    if name == "minimum_image":
        return _taichi_minimum_image()
    if name == "minimum_image_within":
        return _taichi_minimum_image_within()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


class OnGrid:
    """Sizes of a value laid out on a :class:`Grid` (geometry, flow, chemical field).

    A class mixes this in and has ``mask`` ([j, i]) and ``dx_um``; its ``grid`` (walls in x,
    periodic in y) and ``nx``, ``ny``, ``shape``, ``width_um``, ``height_um`` and
    ``cell_centre_um`` are then read from it, written once here.
    """

    @cached_property
    def grid(self) -> Grid:
        """The lattice: ``mask.shape == grid.shape``, walls in x, periodic in y."""
        return Grid.of_shape(self.mask.shape, self.dx_um, periodic_x=False, periodic_y=True)

    @property
    def nx(self) -> int:
        """Cells along x (columns)."""
        return self.grid.nx

    @property
    def ny(self) -> int:
        """Cells along y (rows)."""
        return self.grid.ny

    @property
    def shape(self) -> tuple[int, int]:
        """``(ny, nx)``, the shape of its ``[j, i]`` arrays."""
        return self.grid.shape

    @property
    def width_um(self) -> float:
        """Domain width in µm."""
        return self.grid.width_um

    @property
    def height_um(self) -> float:
        """Domain height (the y period) in µm."""
        return self.grid.height_um

    def cell_centre_um(self, i: np.ndarray | int, j: np.ndarray | int) -> tuple:
        """Centre of cell (i, j): ((i + 1/2) dx, (j + 1/2) dx)."""
        return self.grid.cell_centre_um(i, j)
