"""Deterministic generator of the default capillary bed (docs/model.md#geometry).

The bed is drawn in "depth" coordinates (µm below the top edge, flow in +depth), then flipped to
the project's ``[j, i]`` layout with ``j = 0`` at the bottom. Its parts, in drawing order:

1. a vertical feeder at ``inlet_x_um`` that enters through the top edge and splits at
   ``feeder_length_um`` below it;
2. an arterial binary tree of ``generations`` levels whose diameters follow Murray's cube law,
   ``d_g = d_0 / 2^(g / 3)`` (10 → 7.94 → 6.30 µm for ``d_0 = 10 µm``); split levels are evenly
   spaced down to ``tree_depth_um``; terminals are spread evenly over the width inside the side
   margins with a uniform jitter, and each parent sits at the mean x of its two children; every
   segment is a quadratic Bézier curve whose control point is pushed sideways (tortuosity);
3. one wavy capillary per terminal down to the venous tree, and a few straight cross-links
   (anastomoses) between neighbouring capillaries;
4. the venous tree, the arterial tree mirrored in depth (split levels jittered), merging into a
   drainer at ``inlet_x_um`` that leaves through the bottom edge.

Feeder and drainer share x and diameter and are painted across the seam with the row index taken
modulo the height, so the mask is exactly periodic in y: the drainer continues as the feeder.
A cell is fluid when its centre lies within half the local diameter of a centreline (the exact
distance to each polyline segment, not stamped discs), so straight vertical vessels are exact
strips. All random draws come from one ``numpy.random.Generator(PCG64(seed))`` in a fixed order.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from taichi_capillary.config import require

Curve = tuple[np.ndarray, float]
"""A centreline as an [n, 2] array of (x_um, depth_um) points, and its diameter in µm."""


@dataclass(frozen=True)
class BedConfig:
    """Parameters of the default capillary-bed generator (defaults give the shipped bed)."""

    seed: int = 1
    """Seed of the numpy PCG64 generator that draws jitter, tortuosity, waves and links."""
    width_px: int = 504
    """Grid width (number of cells in x)."""
    height_px: int = 464
    """Grid height (number of cells in y)."""
    width_um: float = 200.0
    """Domain width in µm; the cell size is ``width_um / width_px``."""
    inlet_x_um: float = 119.0
    """x of the feeder (top) and drainer (bottom) vessel, in µm."""
    generations: int = 2
    """Number of binary splits between the feeder and the capillaries (2 gives 4 capillaries)."""
    root_diameter_um: float = 10.0
    """Diameter of the feeder and drainer (Murray generation 0), in µm."""
    murray_exponent: float = 3.0
    """Murray's law exponent k in d_parent^k = sum d_child^k (3 = cube law)."""
    feeder_length_um: float = 10.0
    """Depth of the first split below the top edge (and of the last merge above the bottom)."""
    tree_depth_um: float = 62.0
    """Depth below the top edge where the arterial terminals (capillary starts) lie."""
    margin_um: float = 12.0
    """Wall margin kept free at x = 0 and x = width; terminals are spread over the rest."""
    terminal_jitter_fraction: float = 0.15
    """Uniform jitter of terminal x, as a fraction of the terminal spacing (±)."""
    tortuosity_um: float = 3.0
    """Standard deviation of the sideways offset of each tree segment's Bézier control point."""
    wave_amplitude_um: tuple[float, float] = (1.5, 3.5)
    """Range of the capillaries' sinusoidal sideways amplitude, in µm (uniform draw)."""
    wave_periods: tuple[float, float] = (0.7, 1.6)
    """Range of the number of wave periods along each capillary (uniform draw)."""
    n_anastomoses: int = 4
    """Number of straight cross-links between neighbouring capillaries."""
    anastomosis_diameter_um: float = 5.4
    """Diameter of the cross-links, in µm."""
    anastomosis_zone: tuple[float, float] = (0.1, 0.9)
    """Where along the capillary zone (0 = top, 1 = bottom) cross-links may attach."""
    link_free_band_um: tuple[float, float] = (84.0, 96.0)
    """Band of heights y (µm, y up) that cross-links avoid, so that a horizontal line in it
    crosses only the parallel capillaries (docs/model.md#geometry: 4 branches at y = 90 µm)."""
    venous_level_jitter_um: float = 4.0
    """Uniform jitter (±) of the mirrored venous split levels, in µm."""
    step_um: float = 0.25
    """Centreline sampling step in µm (polyline segment length)."""

    def __post_init__(self) -> None:
        require(self.width_px >= 16 and self.height_px >= 16,
                f"grid must be at least 16 x 16 cells, got {self.width_px} x {self.height_px}")
        require(self.width_um > 0, f"width_um must be positive, got {self.width_um}")
        require(0 < self.inlet_x_um < self.width_um,
                f"inlet_x_um must lie inside (0, {self.width_um}), got {self.inlet_x_um}")
        require(self.generations >= 1, f"generations must be >= 1, got {self.generations}")
        require(self.root_diameter_um > 0 and self.anastomosis_diameter_um > 0,
                "vessel diameters must be positive")
        require(self.murray_exponent > 0,
                f"murray_exponent must be > 0, got {self.murray_exponent}")
        height_um = self.height_px * self.width_um / self.width_px
        require(0 < self.feeder_length_um < self.tree_depth_um < height_um / 2,
                "need 0 < feeder_length_um < tree_depth_um < half the domain height "
                f"({height_um / 2:.2f} µm), got {self.feeder_length_um}, {self.tree_depth_um}")
        require(0 <= self.margin_um < self.width_um / 2,
                f"margin_um must be in [0, {self.width_um / 2}), got {self.margin_um}")
        require(0 <= self.terminal_jitter_fraction < 0.5,
                "terminal_jitter_fraction must be in [0, 0.5) so terminals keep their order")
        require(self.tortuosity_um >= 0, "tortuosity_um must be >= 0")
        for name in ("wave_amplitude_um", "wave_periods", "anastomosis_zone"):
            low, high = getattr(self, name)
            require(0 <= low <= high, f"{name} must be (low, high) with 0 <= low <= high")
        require(self.anastomosis_zone[1] <= 1, "anastomosis_zone must lie within [0, 1]")
        low, high = self.link_free_band_um
        require(low <= high, "link_free_band_um must be (low, high) with low <= high")
        require(self.n_anastomoses >= 0, "n_anastomoses must be >= 0")
        require(0 <= self.venous_level_jitter_um, "venous_level_jitter_um must be >= 0")
        require(0 < self.step_um <= 1, f"step_um must be in (0, 1] µm, got {self.step_um}")

    @property
    def dx_um(self) -> float:
        """Cell size in µm."""
        return self.width_um / self.width_px

    @property
    def height_um(self) -> float:
        """Domain height in µm."""
        return self.height_px * self.dx_um

    def diameter_um(self, generation: int) -> float:
        """Murray's-law diameter of a vessel of the given generation (0 = feeder)."""
        return self.root_diameter_um / 2.0 ** (generation / self.murray_exponent)


def _bezier(start: np.ndarray, control: np.ndarray, end: np.ndarray, step_um: float) -> np.ndarray:
    """Points of the quadratic Bézier curve start → end, about ``step_um`` apart."""
    rough = np.linalg.norm(control - start) + np.linalg.norm(end - control)
    count = max(2, int(np.ceil(rough / step_um)) + 1)
    t = np.linspace(0.0, 1.0, count)[:, None]
    return (1 - t) ** 2 * start + 2 * (1 - t) * t * control + t**2 * end


def _line(start: np.ndarray, end: np.ndarray, step_um: float) -> np.ndarray:
    count = max(2, int(np.ceil(np.linalg.norm(end - start) / step_um)) + 1)
    t = np.linspace(0.0, 1.0, count)[:, None]
    return (1 - t) * start + t * end


def _tree_segment(start, end, config: BedConfig, rng: np.random.Generator) -> np.ndarray:
    """A tortuous segment: Bézier with its control point offset along the segment normal."""
    start, end = np.asarray(start, float), np.asarray(end, float)
    direction = end - start
    normal = np.array([-direction[1], direction[0]]) / np.linalg.norm(direction)
    control = 0.5 * (start + end) + rng.normal(0.0, config.tortuosity_um) * normal
    return _bezier(start, control, end, config.step_um)


def _terminal_x(config: BedConfig, rng: np.random.Generator) -> np.ndarray:
    count = 2**config.generations
    spacing = (config.width_um - 2 * config.margin_um) / count
    centres = config.margin_um + (np.arange(count) + 0.5) * spacing
    jitter = rng.uniform(-1.0, 1.0, count) * config.terminal_jitter_fraction * spacing
    return centres + jitter


def _tree(terminal_x: np.ndarray, levels: np.ndarray, config: BedConfig,
          rng: np.random.Generator) -> list[Curve]:
    """Segments of a binary tree from the root (level 0) to the terminals (last level).

    Node x at generation g is the mean x of its descendants, except the root, which sits at the
    inlet. Segment from generation g to g+1 has the Murray diameter of generation g+1.
    """
    curves: list[Curve] = []
    xs = [terminal_x]
    for _ in range(config.generations):
        xs.insert(0, xs[0].reshape(-1, 2).mean(axis=1))
    xs[0] = np.array([config.inlet_x_um])
    for generation in range(config.generations):
        for parent, x_parent in enumerate(xs[generation]):
            for child in (2 * parent, 2 * parent + 1):
                points = _tree_segment((x_parent, levels[generation]),
                                       (xs[generation + 1][child], levels[generation + 1]),
                                       config, rng)
                curves.append((points, config.diameter_um(generation + 1)))
    return curves


def _capillary(x_um: float, top_um: float, bottom_um: float, config: BedConfig,
               rng: np.random.Generator) -> np.ndarray:
    """A wavy vertical capillary from (x, top) to (x, bottom), pinned at both ends."""
    amplitude = rng.uniform(*config.wave_amplitude_um)
    periods = rng.uniform(*config.wave_periods)
    phase = rng.uniform(0.0, 2 * np.pi)
    count = max(2, int(np.ceil((bottom_um - top_um) / config.step_um)) + 1)
    t = np.linspace(0.0, 1.0, count)
    wave = amplitude * np.sin(2 * np.pi * periods * t + phase)
    wave -= (1 - t) * wave[0] + t * wave[-1]  # pin both ends to the terminals
    return np.stack([x_um + wave, top_um + t * (bottom_um - top_um)], axis=1)


def _anastomoses(capillaries: list[np.ndarray], top_um: float, bottom_um: float,
                 config: BedConfig, rng: np.random.Generator) -> list[Curve]:
    """Straight cross-links between neighbouring capillaries at random heights.

    Pairs of neighbours are drawn without repetition while unused pairs remain; each end of a link
    attaches at its own random depth within one interval of the allowed zone (the zone minus
    the link-free band), so links may be oblique but never cross the band.
    """
    curves: list[Curve] = []
    pairs = list(range(len(capillaries) - 1))
    available: list[int] = []
    span = bottom_um - top_um
    zone = (top_um + span * config.anastomosis_zone[0], top_um + span * config.anastomosis_zone[1])
    band_y = config.link_free_band_um
    # The band in depth, widened by the link radius so the link's lumen stays out of it.
    margin = 0.5 * config.anastomosis_diameter_um
    band = (config.height_um - band_y[1] - margin, config.height_um - band_y[0] + margin)
    intervals = [(zone[0], min(zone[1], band[0])), (max(zone[0], band[1]), zone[1])]
    intervals = [(a, b) for a, b in intervals if b > a]
    if config.n_anastomoses and not intervals:
        raise ValueError("the link-free band covers the whole anastomosis zone; "
                         "narrow link_free_band_um or widen anastomosis_zone")
    lengths = np.array([b - a for a, b in intervals])
    for _ in range(config.n_anastomoses):
        if not available:
            available = list(pairs)
        left = available.pop(int(rng.integers(len(available))))
        # Both ends in one interval, so no link crosses the link-free band.
        which = int(rng.choice(len(intervals), p=lengths / lengths.sum()))
        ends = []
        for index in (left, left + 1):
            depth = rng.uniform(*intervals[which])
            line = capillaries[index]
            ends.append(line[int(np.argmin(np.abs(line[:, 1] - depth)))])
        curves.append((_line(ends[0], ends[1], config.step_um), config.anastomosis_diameter_um))
    return curves


def bed_centrelines(config: BedConfig = BedConfig()) -> list[Curve]:
    """All vessel centrelines of the bed in (x_um, depth_um) coordinates, with diameters.

    Depth is measured down from the top edge; curves may extend past the edges (they wrap).
    """
    rng = np.random.default_rng(np.random.PCG64(config.seed))
    height = config.height_um
    root = config.root_diameter_um
    arterial_levels = np.linspace(config.feeder_length_um, config.tree_depth_um,
                                  config.generations + 1)
    terminal_x = _terminal_x(config, rng)
    curves: list[Curve] = []
    # Feeder and drainer overlap across the seam so both edge rows are the same exact strip.
    inlet = config.inlet_x_um
    curves.append((_line(np.array([inlet, -config.feeder_length_um]),
                         np.array([inlet, config.feeder_length_um]), config.step_um), root))
    curves += _tree(terminal_x, arterial_levels, config, rng)
    jitter = rng.uniform(-1.0, 1.0, config.generations + 1) * config.venous_level_jitter_um
    jitter[0] = 0.0  # the last merge stays at feeder_length_um above the bottom edge
    venous_levels = height - arterial_levels + jitter
    capillaries = [_capillary(x, arterial_levels[-1], venous_levels[-1], config, rng)
                   for x in terminal_x]
    curves += [(line, config.diameter_um(config.generations)) for line in capillaries]
    curves += _anastomoses(capillaries, arterial_levels[-1], venous_levels[-1], config, rng)
    curves += _tree(terminal_x, venous_levels, config, rng)
    curves.append((_line(np.array([inlet, height - config.feeder_length_um]),
                         np.array([inlet, height + config.feeder_length_um]), config.step_um),
                   root))
    return curves


def rasterise(curves: list[Curve], config: BedConfig) -> np.ndarray:
    """Paint the curves on the grid in image order (row 0 = top), rows wrapping periodically.

    A cell is fluid when its centre is within diameter/2 of a polyline segment of a curve.
    """
    dx = config.dx_um
    image = np.zeros((config.height_px, config.width_px), dtype=bool)
    for points, diameter in curves:
        radius = 0.5 * diameter
        starts, ends = points[:-1], points[1:]
        low = np.minimum(starts, ends).min(axis=0) - radius
        high = np.maximum(starts, ends).max(axis=0) + radius
        columns = np.arange(max(0, int(np.floor(low[0] / dx))),
                            min(config.width_px, int(np.ceil(high[0] / dx)) + 1))
        rows = np.arange(int(np.floor(low[1] / dx)), int(np.ceil(high[1] / dx)) + 1)
        cx, cy = np.meshgrid((columns + 0.5) * dx, (rows + 0.5) * dx)
        inside = np.zeros(cx.shape, dtype=bool)
        for start, end in zip(starts, ends, strict=True):
            seg = end - start
            length2 = float(seg @ seg)
            t = ((cx - start[0]) * seg[0] + (cy - start[1]) * seg[1]) / max(length2, 1e-300)
            t = np.clip(t, 0.0, 1.0)
            distance2 = (cx - start[0] - t * seg[0]) ** 2 + (cy - start[1] - t * seg[1]) ** 2
            inside |= distance2 <= radius * radius
        wrapped = np.mod(rows, config.height_px)
        # ufunc.at accumulates repeated rows (a curve longer than one period wraps onto itself).
        np.logical_or.at(image, (wrapped[:, None], columns[None, :]), inside)
    return image


def generate_default_bed(config: BedConfig = BedConfig()) -> np.ndarray:
    """The capillary-bed mask, uint8 ``[j, i]``, 1 = fluid, row ``j = 0`` at the bottom."""
    image = rasterise(bed_centrelines(config), config)
    return np.ascontiguousarray(image[::-1]).astype(np.uint8)
