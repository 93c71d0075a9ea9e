"""Capillary geometry: a fluid mask on a square lattice (docs/model.md#units, #geometry), split
by job.

* ``value``: the ``Geometry`` value (mask ``[j, i]``, row 0 at the bottom, its ``Grid``), the
  default bed's size, ``mask_digest``;
* ``connectivity``: periodic fluid components and whether they percolate through the y seam;
* ``cleanup``: ``LoaderConfig``, ``clean_mask`` and its ``CleanReport``;
* ``loader``: ``load_image_mask``, ``default_geometry``, ``resolve_geometry``;
* ``measurements``: ``fluid_fraction``, ``vessel_width_percentiles``, ``vessel_runs``,
  ``vessels_crossing``.

Every public name is re-exported here, so ``from taichi_capillary.geometry import X`` works.
Connectivity is 4-neighbour throughout: two fluid cells that touch only at a corner form a
sub-pixel throat that the lattice does not resolve, so they count as separate.
"""

from taichi_capillary.geometry.cleanup import CleanReport, LoaderConfig, clean_mask
from taichi_capillary.geometry.connectivity import (
    label_with_winding,
    percolating_fluid,
    periodic_components,
)
from taichi_capillary.geometry.loader import default_geometry, load_image_mask, resolve_geometry
from taichi_capillary.geometry.measurements import (
    fluid_fraction,
    vessel_runs,
    vessel_width_percentiles,
    vessels_crossing,
)
from taichi_capillary.geometry.value import (
    DEFAULT_BED_RESOURCE,
    DEFAULT_DX_UM,
    DEFAULT_SOURCE_UM,
    DEFAULT_WIDTH_UM,
    Geometry,
    GeometryError,
    as_fluid,
    mask_digest,
)

__all__ = [
    "DEFAULT_BED_RESOURCE",
    "DEFAULT_DX_UM",
    "DEFAULT_SOURCE_UM",
    "DEFAULT_WIDTH_UM",
    "CleanReport",
    "Geometry",
    "GeometryError",
    "LoaderConfig",
    "as_fluid",
    "clean_mask",
    "default_geometry",
    "fluid_fraction",
    "label_with_winding",
    "load_image_mask",
    "mask_digest",
    "percolating_fluid",
    "periodic_components",
    "resolve_geometry",
    "vessel_runs",
    "vessel_width_percentiles",
    "vessels_crossing",
]
