"""``capillary movie``: frames are sampled as asked, particles are drawn where they are, and
GIF and MP4 files hold the frames at the asked rate."""

from __future__ import annotations

import numpy as np
import pytest

from taichi_capillary.deployment.policies import RunAndRotatePolicy
from taichi_capillary.deployment.runner import DeployConfig
from taichi_capillary.deployment.service import deploy_groups
from taichi_capillary.envs.chemotaxis import ChemotaxisConfig
from taichi_capillary.movie import (
    MACRO_BLOCK,
    MovieConfig,
    MovieRenderer,
    format_clock,
    frame_indices,
    load_movie_data,
    make_movie,
)


def _deploy(scene, out, particles_every_s):
    config = DeployConfig(duration_s=4.0, record_every_s=0.2, trajectory_envs=1, seed=2,
                          task=ChemotaxisConfig(n_robots=4),
                          record_particles_every_s=particles_every_s)
    groups = {"run-and-rotate": {"policy": RunAndRotatePolicy(), "names": ["run-and-rotate"]}}
    deploy_groups(groups, scene, config, "cpu", out, progress=False)
    return out


@pytest.fixture(scope="module")
def deployment(default_scene, tmp_path_factory):
    return _deploy(default_scene, tmp_path_factory.mktemp("movie") / "deploy", 0.2)


def test_frames_are_spread_evenly_from_first_to_last() -> None:
    indices = frame_indices(101, fps=10, seconds=2.1)  # 21 frames: every fifth
    np.testing.assert_array_equal(indices, np.arange(0, 101, 5))
    np.testing.assert_array_equal(frame_indices(7, fps=10, seconds=2.0), np.arange(7))
    assert len(frame_indices(1000, fps=15, seconds=10.0)) == 150
    with pytest.raises(ValueError, match="no recorded frames"):
        frame_indices(0, 10, 1.0)


def test_clock_reads_minutes_and_seconds() -> None:
    assert format_clock(125.25) == "t = 2:05.2 min"
    assert format_clock(0.0) == "t = 0:00.0 min"


def test_particles_are_drawn_at_their_recorded_positions(deployment) -> None:
    data = load_movie_data(deployment)
    assert data.rbc_position_um is not None and len(data.time_s) == 21
    renderer = MovieRenderer(data, MovieConfig(dpi=200))
    try:
        frame = renderer.draw(10).astype(int)
        assert frame.shape[0] % MACRO_BLOCK == 0 and frame.shape[1] % MACRO_BLOCK == 0
        red, green, blue = (frame[..., k] for k in range(3))
        rbcs = data.rbc_position_um[10]
        robots = data.robot_position_um[10]
        # RBCs at least 4 um from every other particle: their centre pixel is theirs alone
        others = np.concatenate([rbcs, robots])
        gaps = np.linalg.norm(rbcs[:, None] - others[None], axis=-1)
        gaps[np.arange(len(rbcs)), np.arange(len(rbcs))] = np.inf
        lonely = np.nonzero(gaps.min(axis=1) > 4.0)[0][:20]
        assert len(lonely) >= 5
        for k in lonely:
            row, column = renderer.pixel_of(*rbcs[k])
            assert red[row, column] > green[row, column] + 40, (k, frame[row, column])
            assert red[row, column] > blue[row, column] + 60, (k, frame[row, column])
        robot_gaps = np.linalg.norm(robots[:, None] - others[None], axis=-1)
        robot_gaps[np.arange(len(robots)), len(rbcs) + np.arange(len(robots))] = np.inf
        angle = data.robot_orientation_rad[10]
        behind = robots - 0.6 * data.robot_radius_um * np.stack([np.cos(angle),
                                                                 np.sin(angle)], -1)
        apart = np.nonzero(robot_gaps.min(axis=1) > 4.0)[0]
        assert len(apart) >= 1  # at least one robot pixel is checked
        for k in apart:  # away from the black tick
            row, column = renderer.pixel_of(*behind[k])
            assert blue[row, column] > red[row, column] + 40, (k, frame[row, column])
        # frames differ as the particles move
        assert np.abs(renderer.draw(0).astype(int) - renderer.draw(20).astype(int)).sum() > 0
    finally:
        renderer.close()


def test_gif_holds_the_sampled_frames_at_the_asked_rate(deployment, tmp_path) -> None:
    from PIL import Image

    shown = make_movie(deployment, tmp_path / "movie.gif", MovieConfig(fps=5, seconds=2.0),
                       progress=False)
    assert shown["frames"] == 10 and shown["rbcs_recorded"]
    assert shown["first_time_s"] == 0.0 and shown["last_time_s"] == pytest.approx(4.0)
    with Image.open(tmp_path / "movie.gif") as image:
        assert image.n_frames == 10
        assert image.info["duration"] == 200
        assert image.size[0] % MACRO_BLOCK == 0 and image.size[1] % MACRO_BLOCK == 0


def test_mp4_holds_the_sampled_frames(deployment, tmp_path) -> None:
    import imageio.v3 as imageio  # the movie extra, part of the test extra
    path = tmp_path / "movie.mp4"
    make_movie(deployment, path, MovieConfig(fps=8, seconds=1.0, width_in=6.0),
               progress=False)
    frames = imageio.imread(path, plugin="FFMPEG", index=None)
    assert frames.shape[0] == 8
    assert frames.shape[1] % MACRO_BLOCK == 0 and frames.shape[2] % MACRO_BLOCK == 0
    assert not list(tmp_path.glob(".movie.mp4.*"))  # the temporary file was renamed


def test_movie_without_recorded_particles_shows_robots_and_says_so(default_scene,
                                                                   tmp_path) -> None:
    folder = _deploy(default_scene, tmp_path / "plain", None)
    data = load_movie_data(folder)
    assert data.rbc_position_um is None and "RBCs not recorded" in data.title
    shown = make_movie(folder, tmp_path / "plain.gif", MovieConfig(fps=4, seconds=1.0),
                       progress=False)
    assert shown["frames"] == 4 and not shown["rbcs_recorded"]
    with pytest.raises(ValueError, match=r"\.gif or \.mp4"):
        make_movie(folder, tmp_path / "plain.avi", MovieConfig(fps=4, seconds=1.0))
