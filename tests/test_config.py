"""Configuration dataclasses reject unknown keys and coerce simple values."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import pytest

from taichi_capillary.config import ConfigError, from_mapping, require_whole_multiple, to_dict


@dataclass(frozen=True)
class _Inner:
    rate_per_s: float = 1.0


@dataclass(frozen=True)
class _Outer:
    radius_um: float = 1.0
    count: int = 3
    inner: _Inner = _Inner()
    shape: tuple[int, int] = (1, 2)


def test_unknown_key_is_rejected_with_valid_keys_listed() -> None:
    with pytest.raises(ConfigError, match="radius_um"):
        from_mapping(_Outer, {"radius": 2.0})


def test_nested_mapping_and_coercion() -> None:
    config = from_mapping(_Outer, {"radius_um": 2, "inner": {"rate_per_s": 3}, "shape": [4, 5]})
    assert config.radius_um == 2.0 and isinstance(config.radius_um, float)
    assert config.inner == _Inner(3.0)
    assert config.shape == (4, 5)
    assert to_dict(config)["inner"] == {"rate_per_s": 3.0}


@dataclass(frozen=True)
class _WithFactory:
    inner: _Inner = dataclasses.field(default_factory=lambda: _Inner(rate_per_s=5.0))
    other: _Outer = _Outer(count=9)


def test_nested_mapping_merges_into_the_field_default() -> None:
    config = from_mapping(_WithFactory, {"other": {"radius_um": 3.0}, "inner": {}})
    assert config.inner.rate_per_s == 5.0  # the factory's value, not the class default 1.0
    assert (config.other.radius_um, config.other.count) == (3.0, 9)
    with pytest.raises(ConfigError, match="rate_per_s"):
        from_mapping(_WithFactory, {"inner": {"rate": 1.0}})


def test_none_override_keeps_file_value() -> None:
    config = from_mapping(_Outer, {"count": 7}, count=None, radius_um=4.0)
    assert config.count == 7 and config.radius_um == 4.0


def test_whole_multiples_of_an_interval_are_counted_and_others_named() -> None:
    assert require_whole_multiple("duration_s", 0.3, "decision interval", 0.1) == 3
    assert require_whole_multiple("duration_s", 600.0, "decision interval", 0.1) == 6000
    with pytest.raises(ConfigError, match=r"duration_s \(0.25\) must be a whole multiple of "
                                          r"the decision interval \(0.1 s\)"):
        require_whole_multiple("duration_s", 0.25, "decision interval", 0.1)
    with pytest.raises(ConfigError, match="at least 2 of them"):
        require_whole_multiple("duration_s", 0.1, "decision interval", 0.1, at_least=2)
    with pytest.raises(ConfigError, match="whole multiple"):
        require_whole_multiple("duration_s", 0.0, "decision interval", 0.1)
