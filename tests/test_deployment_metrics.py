"""The success rule and equilibrium estimators on synthetic distance series with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from taichi_capillary.deployment.metrics import (
    MetricsConfig,
    deployment_metrics,
    periodic_distance_um,
)


def _series(n_robots_near: int, n_frames: int = 2000, duration_s: float = 7200.0):
    time_s = np.linspace(0.0, duration_s, n_frames)
    distances = np.full((n_frames, 10), 80.0)
    distances[:, :n_robots_near] = 5.0
    return time_s, distances


@pytest.mark.parametrize(("near", "expected"), [(7, False), (8, True), (10, True)])
def test_success_needs_eight_of_ten_within_20um(near: int, expected: bool) -> None:
    metrics = deployment_metrics(*_series(near))
    assert metrics["success"] is expected
    assert metrics["robots_within_20um"] == near


def test_brief_excursion_does_not_change_the_count() -> None:
    time_s, distances = _series(8)
    distances[-20:, :8] = 50.0  # all leave for the last 1 % of frames
    assert deployment_metrics(time_s, distances)["success"] is True


def test_robots_arriving_only_at_the_start_do_not_count() -> None:
    time_s, distances = _series(0)
    distances[:500] = 5.0  # near the source early, gone later
    assert deployment_metrics(time_s, distances)["success"] is False


def test_exponential_approach_gives_tau_ln10() -> None:
    tau, d_eq, d0 = 300.0, 12.0, 112.0
    time_s = np.linspace(0.0, 7200.0, 72001)
    mean = d_eq + (d0 - d_eq) * np.exp(-time_s / tau)
    distances = np.repeat(mean[:, None], 10, axis=1)
    metrics = deployment_metrics(time_s, distances, MetricsConfig(smoothing_s=0.0))
    assert metrics["equilibrium_distance_um"] == pytest.approx(d_eq, abs=1e-6)
    assert metrics["time_to_equilibrium_s"] == pytest.approx(tau * np.log(10.0), abs=0.2)


def test_noisy_exponential_is_robust() -> None:
    rng = np.random.default_rng(5)
    tau, d_eq, d0 = 600.0, 20.0, 120.0
    time_s = np.linspace(0.0, 7200.0, 7201)
    mean = d_eq + (d0 - d_eq) * np.exp(-time_s / tau)
    distances = mean[:, None] + rng.normal(0.0, 3.0, size=(time_s.size, 10))
    metrics = deployment_metrics(time_s, distances)
    assert metrics["equilibrium_distance_um"] == pytest.approx(d_eq, abs=0.5)
    # Smoothing delays the crossing by at most about half the smoothing width.
    assert metrics["time_to_equilibrium_s"] == pytest.approx(tau * np.log(10.0), abs=40.0)


def test_distance_uses_minimum_image_in_y() -> None:
    positions = np.array([[119.0, 2.0], [119.0, 170.0], [125.0, 175.0]])
    distance = periodic_distance_um(positions, (119.0, 180.0), height_um=184.0)
    np.testing.assert_allclose(distance, [6.0, 10.0, np.hypot(6.0, 5.0)])


def test_bad_shapes_are_rejected() -> None:
    with pytest.raises(ValueError, match="frame, robot"):
        deployment_metrics(np.arange(5.0), np.zeros((4, 10)))


def test_smoothing_longer_than_the_run_is_clipped() -> None:
    time_s = np.arange(5.0)
    distances = np.repeat(np.linspace(50.0, 10.0, 5)[:, None], 10, axis=1)
    metrics = deployment_metrics(time_s, distances, MetricsConfig(smoothing_s=60.0))
    assert metrics["final_mean_distance_um"] == 10.0
    assert metrics["equilibrium_distance_um"] == pytest.approx(15.0)  # median of frames 3, 4


def test_running_mean_matches_a_naive_window() -> None:
    from taichi_capillary.deployment.metrics import running_mean

    series = np.random.default_rng(2).normal(size=23)
    for width in (1, 3, 5, 41):
        w = min(width, series.size)
        result = running_mean(series, width)
        assert result.shape == series.shape
        if w % 2 == 1:
            half = w // 2
            expected = [series[max(0, k - half):k + half + 1].mean() for k in range(series.size)]
            np.testing.assert_allclose(result, expected)


def test_estimator_names_the_rule_that_combines_repeats() -> None:
    text = MetricsConfig().describe()
    assert "nearest source" in text and "minimum image in y" in text
    assert "at least half of the repeats" in text
    for quantity, rule in (("robots_within_20um", "median"), ("equilibrium_distance_um", "median"),
                           ("time_to_equilibrium_s", "nanmedian"), ("success_fraction", "mean")):
        assert f"{quantity} = {rule} over the repeats" in text


def test_repeats_combine_as_the_estimator_says() -> None:
    from taichi_capillary.deployment.metrics import combine_repeats

    nan = float("nan")
    block = [{"success": s, "robots_within_20um": r, "equilibrium_distance_um": d,
              "time_to_equilibrium_s": t, "final_mean_distance_um": d}
             for s, r, d, t in ((True, 8.0, 10.0, 100.0), (False, 3.0, 50.0, nan),
                                (True, 9.0, 12.0, 300.0))]
    combined = combine_repeats(block)
    assert combined["success"] is True
    assert combined["robots_within_20um"] == 8.0
    assert combined["equilibrium_distance_um"] == 12.0
    assert combined["time_to_equilibrium_s"] == 200.0
    assert combined["success_fraction"] == pytest.approx(2 / 3)
    tie = combine_repeats(block[:2])
    assert tie["success"] is True and tie["success_fraction"] == 0.5  # "at least half"
