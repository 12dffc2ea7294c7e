"""The one validation helper of configuration classes."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

import pytest

from services.validation import ConfigError, check_fields, from_mapping, need, to_mapping


@dataclass(frozen=True)
class Inner:
    _config_prefix: ClassVar[str] = "outer.inner"
    size: int = 3
    pair: tuple[float, float] = (0.0, 1.0)

    def __post_init__(self) -> None:
        check_fields(self)
        need(self, self.size >= 1, "size", ">= 1")


@dataclass(frozen=True)
class Outer:
    _config_prefix: ClassVar[str] = "outer"
    rate: float = 0.5
    name: str = "a"
    flag: bool = False
    limit: int | None = None
    heights: tuple[float, ...] = (1.0,)
    inner: Inner = field(default_factory=Inner)

    def __post_init__(self) -> None:
        check_fields(self)


def test_values_are_normalised():
    o = Outer(rate=1, heights=[1, 2], inner=Inner(pair=[3, 4]))
    assert isinstance(o.rate, float) and o.heights == (1.0, 2.0) and o.inner.pair == (3.0, 4.0)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"rate": True}, "outer.rate must be a finite number, got True"),
        ({"rate": float("inf")}, "outer.rate must be a finite number"),
        ({"name": 3}, "outer.name must be a string"),
        ({"flag": 1}, "outer.flag must be true or false, got 1"),
        ({"limit": 2.0}, "outer.limit must be an integer or null, got 2.0"),
        ({"heights": 3}, "outer.heights must be a list of numbers"),
        ({"heights": [1, "x"]}, r"outer.heights\[1\] must be a finite number"),
    ],
)
def test_types_are_checked_naming_the_field(kwargs, message):
    with pytest.raises(ConfigError, match=message):
        Outer(**kwargs)


def test_ranges_name_the_field_with_its_path():
    with pytest.raises(ConfigError, match=r"outer.inner.size must be >= 1, got 0"):
        Inner(size=0)
    with pytest.raises(ConfigError, match=r"outer.inner.pair must have 2 entries"):
        Inner(pair=(1.0,))


def test_from_mapping_builds_nested_configurations_and_refuses_unknown_keys():
    o = from_mapping(Outer, {"rate": 2, "inner": {"size": 5, "pair": [1, 2]}, "heights": [0.5]})
    assert o == Outer(rate=2.0, inner=Inner(size=5, pair=(1.0, 2.0)), heights=(0.5,))
    assert from_mapping(Outer, to_mapping(o)) == o
    assert to_mapping(o)["inner"] == {"size": 5, "pair": [1.0, 2.0]}
    with pytest.raises(ConfigError, match=r"unknown outer.inner parameter\(s\): sise; expected some of pair, size"):
        from_mapping(Outer, {"inner": {"sise": 1}})
    with pytest.raises(ConfigError, match="outer must be a JSON object, got list"):
        from_mapping(Outer, [1])
