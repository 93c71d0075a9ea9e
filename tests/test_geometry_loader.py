"""Image loading and clean-up: orientation, options, what changed, and clear errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from taichi_capillary.cli import main
from taichi_capillary.config import ConfigError
from taichi_capillary.geometry import (
    DEFAULT_DX_UM,
    GeometryError,
    LoaderConfig,
    clean_mask,
    default_geometry,
    load_image_mask,
    resolve_geometry,
)


def _save(path: Path, image_rows: np.ndarray, mode: str | None = None) -> Path:
    """Save an image given in image order (row 0 = top); values 0..255 unless a mode says."""
    Image.fromarray(image_rows if mode else image_rows.astype(np.uint8)).save(path)
    return path


def _vessel_image(ny: int = 24, nx: int = 20) -> np.ndarray:
    image = np.zeros((ny, nx), dtype=np.uint8)
    image[:, 6:11] = 255          # periodic vertical vessel
    image[2:6, 11:15] = 255       # a side pocket near the top (image row 0), same component
    return image


def test_image_row_zero_becomes_the_top_and_width_sets_the_cell_size(tmp_path) -> None:
    path = _save(tmp_path / "vessel.png", _vessel_image())
    geometry, report = load_image_mask(path, LoaderConfig(width_um=10.0))
    assert geometry.dx_um == pytest.approx(0.5) and geometry.name == str(path)
    assert geometry.mask[-3, 12] == 1 and geometry.mask[2, 12] == 0  # pocket at the top (y up)
    assert np.array_equal(geometry.to_image_rows(), _vessel_image() > 127)
    assert not report.changed
    assert load_image_mask(path, LoaderConfig(um_per_px=0.25))[0].dx_um == 0.25
    assert load_image_mask(path)[0].dx_um == pytest.approx(DEFAULT_DX_UM)


def test_threshold_is_a_fraction_of_full_grey_and_invert_swaps(tmp_path) -> None:
    image = np.full((16, 12), 40, dtype=np.uint8)   # dark grey background
    image[:, 4:8] = 160                             # mid grey vessel (0.63 of full grey)
    path = _save(tmp_path / "grey.png", image)
    assert load_image_mask(path)[0].mask[:, 4:8].all()
    with pytest.raises(GeometryError, match="all wall"):
        load_image_mask(path, LoaderConfig(threshold=0.7))
    inverted = 255 - image
    inverted[:, [0, -1]] = 0                        # keep the walls at the x edges dark
    path = _save(tmp_path / "inverted.png", inverted)
    mask = load_image_mask(path, LoaderConfig(invert=True))[0].mask
    assert mask[:, 4:8].all() and mask.sum() == 16 * 4


def test_sixteen_bit_and_rgb_images_load_like_eight_bit(tmp_path) -> None:
    image = _vessel_image()
    expected = load_image_mask(_save(tmp_path / "a.png", image))[0].mask
    sixteen = _save(tmp_path / "b.png", image.astype(np.uint16) * 257, mode="I;16")
    rgb = _save(tmp_path / "c.png", np.stack([image] * 3, axis=-1), mode="RGB")
    assert np.array_equal(load_image_mask(sixteen)[0].mask, expected)
    assert np.array_equal(load_image_mask(rgb)[0].mask, expected)


def test_clean_up_drops_islands_fills_specks_walls_edges_and_reports_it() -> None:
    mask = np.zeros((30, 24), dtype=np.uint8)
    mask[:, 5:15] = 1          # percolating vessel
    mask[12, 9] = 0            # a one-cell wall speck inside it
    mask[10:14, 19:22] = 1     # an island: 12 cells
    mask[20:23, 0:2] = 1       # another island touching the x edge: 6 cells, 3 on the edge
    cleaned, report = clean_mask(mask)
    expected = np.zeros_like(mask)
    expected[:, 5:15] = 1
    assert np.array_equal(cleaned, expected)
    assert (report.specks_filled, report.speck_pixels_filled) == (1, 1)
    assert report.edge_pixels_walled == 3
    assert (report.components_before, report.components_dropped) == (3, 2)
    assert report.pixels_dropped == 12 + 3
    assert (report.fluid_before, report.fluid_after) == (299 + 12 + 6, 300)
    assert report.changed and any("components dropped: 2 of 3" in x for x in report.lines())


def test_a_small_seam_mismatch_is_walled_to_match_and_counted() -> None:
    mask = np.zeros((30, 60), dtype=np.uint8)
    mask[:, 10:50] = 1
    mask[-1, 49] = 0           # 1 of 40 seam columns differs: within the 5 % tolerance
    cleaned, report = clean_mask(mask)
    assert np.array_equal(cleaned[0], cleaned[-1]) and cleaned[0, 49] == 0
    assert (report.seam_mismatch_columns, report.seam_pixels_walled) == (1, 1)
    with pytest.raises(GeometryError, match="seam mismatch"):
        clean_mask(mask, LoaderConfig(seam_tolerance=0.0))


def test_mirror_stacking_makes_a_non_periodic_image_periodic(tmp_path) -> None:
    image = np.zeros((20, 16), dtype=np.uint8)
    for row in range(20):
        image[row, 3 + row // 4: 7 + row // 4] = 255  # drifts right: top and bottom differ
    path = _save(tmp_path / "drift.png", image)
    with pytest.raises(GeometryError, match="seam mismatch"):
        load_image_mask(path)
    geometry, _ = load_image_mask(path, LoaderConfig(mirror=True))
    assert geometry.ny == 40 and np.array_equal(geometry.mask[0], geometry.mask[-1])


def _bad_inputs(tmp_path: Path) -> dict[str, tuple[Path, str]]:
    horizontal = np.zeros((20, 20), dtype=np.uint8)
    horizontal[8:12, 2:18] = 255
    shifted = np.zeros((20, 20), dtype=np.uint8)
    shifted[:10, 3:7] = 255
    shifted[10:, 12:16] = 255
    shifted[9:11, 3:16] = 255  # an S bend: bottom row and top row at different x
    (tmp_path / "folder.png").mkdir(exist_ok=True)
    return {
        "missing": (tmp_path / "missing.png", "does not exist"),
        "directory": (tmp_path / "folder.png", "is a directory"),
        "not an image": (tmp_path / "notes.png", "not a readable image"),
        "all wall": (_save(tmp_path / "black.png", np.zeros((20, 20))), "all wall"),
        "nothing percolates": (_save(tmp_path / "h.png", horizontal), "nothing percolates"),
        "seam mismatch": (_save(tmp_path / "s.png", shifted), "seam mismatch"),
        "too small": (_save(tmp_path / "tiny.png", np.full((3, 3), 255)), "between 4 and"),
        "too large": (_save(tmp_path / "huge.png", np.zeros((4, 8200))), "between 4 and 8192"),
    }


@pytest.mark.parametrize("case", ["missing", "directory", "not an image", "all wall",
                                  "nothing percolates", "seam mismatch", "too small",
                                  "too large"])
def test_bad_input_fails_with_a_clear_error_and_writes_nothing(tmp_path, capsys, case) -> None:
    (tmp_path / "notes.png").write_text("this is not an image\n")
    path, message = _bad_inputs(tmp_path)[case]
    with pytest.raises(GeometryError, match=message):
        load_image_mask(path)
    before = sorted(p.name for p in tmp_path.iterdir())
    out = tmp_path / "cleaned.png"
    assert main(["geometry", "clean", str(path), "--out", str(out)]) == 2
    assert message in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # no output, no temp file


def test_error_messages_say_how_to_fix_the_input(tmp_path) -> None:
    path, _ = _bad_inputs(tmp_path)["all wall"]
    with pytest.raises(GeometryError, match="--invert"):
        load_image_mask(path)
    path, _ = _bad_inputs(tmp_path)["seam mismatch"]
    with pytest.raises(GeometryError, match="mirror"):
        load_image_mask(path)


def test_loader_config_rejects_contradictions() -> None:
    with pytest.raises(ConfigError, match="not both"):
        LoaderConfig(width_um=200.0, um_per_px=0.5)
    with pytest.raises(ConfigError, match="threshold"):
        LoaderConfig(threshold=1.5)


def test_resolve_geometry_gives_default_or_a_loaded_image(tmp_path) -> None:
    assert resolve_geometry().name == "default"
    path = _save(tmp_path / "vessel.png", _vessel_image())
    geometry = resolve_geometry(str(path), width_um=20.0)
    assert geometry.dx_um == pytest.approx(1.0) and geometry.mask.sum() > 0
    with pytest.raises(GeometryError, match="fixed size"):
        resolve_geometry("default", width_um=100.0)


def test_cli_default_writes_the_shipped_bed(tmp_path, capsys) -> None:
    out = tmp_path / "bed.png"
    assert main(["geometry", "default", "--out", str(out)]) == 0
    with Image.open(out) as image:
        assert image.mode == "1" and image.size == (504, 464)
        assert "seed" in image.text["config"]
        written = np.asarray(image)
    assert np.array_equal(written, default_geometry().to_image_rows() > 0)
    assert "4 vessels crossing y = 90" in capsys.readouterr().out


def test_cli_info_prints_the_statistics_table(tmp_path, capsys) -> None:
    assert main(["geometry", "info", "default", "--y-um", "90"]) == 0
    text = capsys.readouterr().out
    assert "fluid fraction" in text and "1 (1 percolating" in text
    assert "vessels crossing y = 90 µm  4:" in text
    path = _save(tmp_path / "vessel.png", _vessel_image())
    assert main(["geometry", "info", str(path), "--um-per-px", "0.5"]) == 0
    text = capsys.readouterr().out
    assert "20 x 24 px" in text and "nothing changed" in text


def test_geometry_help_lists_the_loader_options(capsys) -> None:
    with pytest.raises(SystemExit):
        main(["geometry", "info", "--help"])
    text = capsys.readouterr().out
    for option in ("--y-um", "--width-um", "--um-per-px", "--threshold", "--invert", "--mirror"):
        assert option in text
    assert main(["geometry"]) == 2 and "default" in capsys.readouterr().out


def test_info_suggests_invert_when_the_x_edges_are_fluid(tmp_path, capsys) -> None:
    image = np.full((16, 20), 255, dtype=np.uint8)
    image[:, 8:12] = 0   # a dark vessel on a light background, loaded without --invert
    assert main(["geometry", "info", str(_save(tmp_path / "dark.png", image))]) == 0
    assert "pass --invert" in capsys.readouterr().out
