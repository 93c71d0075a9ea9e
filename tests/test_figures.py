"""Every figure script draws from the tiny outputs: the expected panels, units on the axes of
physical quantities, and only the shared colour maps (readable in greyscale and by colour-blind
readers)."""

from __future__ import annotations

import importlib
import re
import sys
from pathlib import Path

import numpy as np
import pytest
from test_reproduce import tiny_reproduction_folder

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "figures"))

SHARED_MAPS = {"viridis", "cividis", "magma", "speed"}
"""style.SEQUENTIAL, DIVERGING_FREE, FIELD and the grey speed ramp of the movie."""
UNITS = {r"\bradius\b": "(µm)", r"\bspeed\b": ("(body lengths/s)", "/ mean"),
         r"^x\b|^y\b": "(µm)", r"\btime\b": ("(s)", "(min)"), r"\bdistance\b": "(µm)",
         r"^f = ": "(1/µm)"}
"""A label naming a physical quantity must carry its unit."""


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    return tiny_reproduction_folder(tmp_path_factory)


def draw(monkeypatch, script: str, arguments: list[str], out: Path) -> list[dict]:
    """Run ``figures/SCRIPT.py`` in this process; return what each of its axes shows."""
    import style

    module = importlib.import_module(script)
    drawn: list[list[dict]] = []
    save = style.save

    def capture(fig, path) -> None:
        drawn.append([{"title": ax.get_title(), "x": ax.get_xlabel(), "y": ax.get_ylabel(),
                       "visible": ax.axison, "ticks": len(ax.get_xticks()) > 0,
                       "maps": [m.get_cmap().name for m in [*ax.get_images(), *ax.collections]
                                if getattr(m, "get_array", lambda: None)() is not None],
                       "stars": [tuple(float(v) for v in (line.get_xdata()[0],
                                                          line.get_ydata()[0]))
                                 for line in ax.get_lines() if line.get_marker() == "*"]}
                      for ax in fig.axes])
        save(fig, path)

    monkeypatch.setattr(style, "save", capture)
    monkeypatch.setattr(sys, "argv", [f"{script}.py", *arguments, "--out", str(out)])
    module.main()
    assert len(drawn) == 1, "the script must save exactly one figure through style.save"
    from PIL import Image

    with Image.open(out) as image:
        assert min(image.size) > 300
        pixels = np.asarray(image.convert("L"), dtype=float)
    assert pixels.std() > 10  # not a blank picture
    return drawn[0]


def check_axes(axes: list[dict]) -> None:
    for ax in axes:
        for label in (ax["x"], ax["y"]):
            for pattern, units in UNITS.items():
                units = (units,) if isinstance(units, str) else units
                if re.search(pattern, label):
                    assert any(u in label for u in units), f"{label!r} lacks its unit {units}"
        if ax["visible"] and ax["maps"]:
            # a map panel or a colour bar: only shared colour maps; a bar says what it shows
            assert set(ax["maps"]) <= SHARED_MAPS, ax
            assert ax["title"] or ax["x"] or ax["y"], ax


def titles(axes: list[dict]) -> list[str]:
    return [ax["title"] for ax in axes if ax["visible"] and ax["title"]]


def letters(axes: list[dict]) -> list[str]:
    return [t[0] for t in titles(axes) if re.match(r"^[a-z]\) ", t)]


def test_fig1_shows_bed_field_snapshot_and_actions(tiny, monkeypatch, tmp_path) -> None:
    axes = draw(monkeypatch, "fig1_system", [str(tiny / "deployment")], tmp_path / "f.png")
    assert letters(axes) == ["a", "b", "c", "d"]
    found = titles(axes)
    assert "flow" in found[0] and "chemical field" in found[1]
    assert "robots and RBCs at t = 4 s" in found[2] and "actions" in found[3]
    assert axes[1]["maps"] == ["magma"] and axes[0]["maps"] == ["viridis"]
    check_axes(axes)


def test_fig1_takes_the_snapshot_at_the_asked_time(tiny, monkeypatch, tmp_path) -> None:
    axes = draw(monkeypatch, "fig1_system", [str(tiny / "deployment"), "--time-s", "2.2"],
                tmp_path / "f.png")
    assert "at t = 2 s" in titles(axes)[2]


def test_fig2_phase_diagram_has_its_six_panels(tiny, monkeypatch, tmp_path) -> None:
    axes = draw(monkeypatch, "fig2_phase_diagram", [str(tiny / "phase_diagram")],
                tmp_path / "f.png")
    assert letters(axes) == ["a", "b", "c", "d", "e", "f"]
    assert "reached" in titles(axes)[0] and "sustained" in titles(axes)[1]
    assert "run-and-rotate" in titles(axes)[2]
    assert [ax["y"] for ax in axes[6:]] == ["success probability"] * 3 + [
        "reward summed over episodes", "distance to the source (µm)", "time (s)"]
    check_axes(axes)


def test_fig2_transfer_sets_the_one_policy_beside_the_trained_ones(tiny, monkeypatch,
                                                                   tmp_path) -> None:
    axes = draw(monkeypatch, "fig2_transfer", [str(tiny / "transfer"), "--trained",
                                               str(tiny / "phase_diagram")], tmp_path / "f.png")
    found = titles(axes)
    assert len(found) == 2 and found[0].startswith("one policy (trained at a = ")
    assert found[1] == "policies trained at each point"
    check_axes(axes)
    # the star sits in the training point's cell (categorical axes: cell indices)
    import json

    import h5py

    trained = json.loads((tiny / "transfer" / "transfer.json").read_text())["trained_task"]
    with h5py.File(tiny / "transfer" / "phase_diagram.h5", "r") as handle:
        radii, speeds = list(handle["radius_um"][...]), list(handle["speed_bl_per_s"][...])
    i = int(np.argmin(np.abs(np.asarray(radii) - trained["radius_um"])))
    j = int(np.argmin(np.abs(np.asarray(speeds) - trained["speed_bl_per_s"])))
    assert np.isclose(radii[i], trained["radius_um"])
    (x, y), = axes[0]["stars"]
    assert abs(x - i) < 0.5 and abs(y - j) < 0.5


def test_fig2_peclet_plots_success_against_both_numbers(tiny, monkeypatch, tmp_path) -> None:
    axes = draw(monkeypatch, "fig2_peclet", [str(tiny / "phase_diagram")], tmp_path / "f.png")
    assert [ax["x"] for ax in axes[:2]] == ["Pe_t = v·2a / D_t (water)",
                                            "Pe_r = v / (2a·D_r) (water)"]
    assert axes[2]["y"] == "robot radius a (µm)"
    check_axes(axes)


def test_fig3_strategies_shows_embedding_clusters_and_policies(tiny, monkeypatch,
                                                               tmp_path) -> None:
    import json

    k = int(json.loads((tiny / "strategies" / "summary.json").read_text())["k"])
    axes = draw(monkeypatch, "fig3_strategies", [str(tiny / "strategies")], tmp_path / "f.png")
    # a-d, one policy panel per cluster (e..., at most six), k and l
    assert letters(axes) == ["a", "b", "c", "d", *"efghij"[:min(k, 6)], "k", "l"]
    check_axes(axes)


def test_environment_figure_draws_flow_and_field(default_scene, monkeypatch,
                                                 tmp_path) -> None:
    from taichi_capillary.field import FieldConfig, save_field
    from taichi_capillary.flow import save_flow

    save_flow(tmp_path / "flow.h5", default_scene.flow)
    save_field(tmp_path / "field.h5", default_scene.field, FieldConfig())
    axes = draw(monkeypatch, "environment", [str(tmp_path / "flow.h5"),
                                             str(tmp_path / "field.h5")], tmp_path / "e.png")
    assert letters(axes) == ["a", "b"]
    check_axes(axes)


def test_axis_check_catches_a_missing_unit() -> None:
    with pytest.raises(AssertionError, match="lacks its unit"):
        check_axes([{"title": "", "x": "robot radius a", "y": "", "visible": True,
                     "ticks": True, "maps": []}])
    with pytest.raises(AssertionError):
        check_axes([{"title": "t", "x": "x (µm)", "y": "y (µm)", "visible": True,
                     "ticks": True, "maps": ["jet"]}])
