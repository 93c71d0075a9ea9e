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


def test_arriving_early_and_leaving_passes_reached_but_not_sustained() -> None:
    time_s, distances = _series(0)
    distances[:500] = 5.0  # near the source early, gone later
    metrics = deployment_metrics(time_s, distances)
    assert metrics["success"] is True  # the paper's reading: at some time during the run
    assert metrics["success_sustained"] is False
    assert metrics["first_success_s"] == 0.0


def test_search_and_sit_cycles_pass_reached_and_fail_sustained() -> None:
    # 8 robots come within 20 um for 100 s of every 1000 s, drift back to 40 um in between
    time_s = np.arange(0.0, 7201.0)
    distances = np.full((time_s.size, 10), 60.0)
    phase = time_s % 1000.0
    visiting = (phase >= 500.0) & (phase < 600.0)
    distances[:, :8] = np.where(visiting, 8.0, 40.0)[:, None]
    metrics = deployment_metrics(time_s, distances)
    assert metrics["success"] is True and metrics["success_sustained"] is False
    assert metrics["first_success_s"] == 500.0
    assert metrics["max_robots_within_20um"] == 8.0
    assert metrics["robots_within_20um"] == 0.0


@pytest.mark.parametrize(("hold_s", "expected", "first"),
                         [(0.0, True, 500.0), (99.0, True, 500.0), (150.0, False, None)])
def test_success_held_for_a_stated_time(hold_s: float, expected: bool, first) -> None:
    time_s = np.arange(0.0, 7201.0)
    distances = np.full((time_s.size, 10), 60.0)
    visiting = (time_s % 1000.0 >= 500.0) & (time_s % 1000.0 < 600.0)  # 100-s visits
    distances[:, :8] = np.where(visiting, 8.0, 40.0)[:, None]
    metrics = deployment_metrics(time_s, distances, MetricsConfig(success_hold_s=hold_s))
    assert metrics["success"] is expected
    if first is None:
        assert np.isnan(metrics["first_success_s"])
    else:
        assert metrics["first_success_s"] == first


def test_first_held_time_finds_the_first_long_enough_run() -> None:
    from taichi_capillary.deployment.metrics import first_held_time

    time_s = np.arange(10.0)
    condition = np.array([0, 1, 0, 1, 1, 1, 0, 1, 1, 1], dtype=bool)
    assert first_held_time(time_s, condition, 0.0) == 1.0
    assert first_held_time(time_s, condition, 2.0) == 3.0
    assert np.isnan(first_held_time(time_s, condition, 3.0))


def test_equilibrium_distance_is_over_the_robots_that_arrived() -> None:
    # 8 robots settle at 5 um, 2 are stranded 80 um away: the all-robot mean would say 20 um
    time_s, distances = _series(8)
    metrics = deployment_metrics(time_s, distances)
    assert metrics["arrived_robots"] == 8
    assert metrics["equilibrium_distance_um"] == pytest.approx(5.0)
    assert metrics["equilibrium_distance_all_um"] == pytest.approx(20.0)


def test_no_arrivals_give_no_equilibrium_distance() -> None:
    metrics = deployment_metrics(*_series(0))
    assert metrics["success"] is False and metrics["arrived_robots"] == 0
    assert np.isnan(metrics["equilibrium_distance_um"])
    assert np.isnan(metrics["time_to_equilibrium_s"])
    assert metrics["equilibrium_distance_all_um"] == pytest.approx(80.0)


def test_exponential_approach_gives_tau_ln10() -> None:
    tau, d_eq, d0 = 300.0, 12.0, 112.0
    time_s = np.linspace(0.0, 7200.0, 72001)
    mean = d_eq + (d0 - d_eq) * np.exp(-time_s / tau)
    distances = np.repeat(mean[:, None], 10, axis=1)
    distances[:, 8:] = 90.0  # two lost robots: not in the arrived robots' statistic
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
    for b, sustained in zip(block, (True, False, False), strict=True):
        b["success_sustained"] = sustained
    combined = combine_repeats(block)
    assert combined["success_sustained"] is False
    assert combined["success_sustained_fraction"] == pytest.approx(1 / 3)
    assert combined["success"] is True
    assert combined["robots_within_20um"] == 8.0
    assert combined["equilibrium_distance_um"] == 12.0
    assert combined["time_to_equilibrium_s"] == 200.0
    assert combined["success_fraction"] == pytest.approx(2 / 3)
    tie = combine_repeats(block[:2])
    assert tie["success"] is True and tie["success_fraction"] == 0.5  # "at least half"
