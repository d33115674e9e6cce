"""spray_core.config: typed settings over dataclasses, their dotted names, checks and errors."""

from dataclasses import dataclass, field

import numpy as np
import pytest

from spray_core.config import (
    ConfigError,
    describe,
    from_values,
    group,
    params_file_values,
    setting,
    to_values,
)


@dataclass(frozen=True)
class Inner:
    rate: float = setting(30.0, "frame rate", unit="Hz", range=(1.0, 120.0))
    scale: int = setting(1, "segment at 1/scale resolution", range=(1, 8))
    limits: np.ndarray = field(default_factory=lambda: np.zeros(4))  # no setting: not a parameter


@dataclass(frozen=True)
class Outer:
    mode: str = setting("lockstep", "how the clock runs", choices=("lockstep", "realtime"))
    topics: tuple = setting(["/a"], "ack topics")
    enabled: bool = setting(True, "do it")
    inner: Inner = group(Inner)
    flat: Inner = group(Inner, prefix="", defaults={"scale": 2})
    gains: tuple = setting((1.0, 2.0), "gains", unit="1/s")


def test_describe_lists_dotted_names_types_units_and_group_defaults():
    s = {x.name: x for x in describe(Outer)}
    assert list(s) == ["mode", "topics", "enabled", "inner.rate", "inner.scale", "rate", "scale", "gains"]
    assert s["inner.rate"].type is float and s["inner.rate"].unit == "Hz" and s["inner.rate"].range == (1.0, 120.0)
    assert s["inner.rate"].text == "frame rate [Hz]"
    assert s["topics"].type is tuple and s["topics"].item_type is str and s["topics"].default == ("/a",)
    assert s["scale"].default == 2 and s["inner.scale"].default == 1  # the flattened group's own default
    assert s["mode"].choices == ("lockstep", "realtime")


def test_from_values_builds_nested_instances_and_keeps_plain_fields_default():
    cfg = from_values(Outer, {"inner.rate": 60, "rate": 10.5, "topics": ["/x", "/y"], "gains": [1, 3]})
    assert cfg.inner.rate == 60.0 and isinstance(cfg.inner.rate, float)  # int -> float, like YAML "rate: 60"
    assert cfg.flat.rate == 10.5 and cfg.flat.scale == 2 and cfg.inner.scale == 1
    assert cfg.topics == ("/x", "/y") and cfg.gains == (1.0, 3.0)
    assert np.array_equal(cfg.inner.limits, np.zeros(4))
    assert from_values(Outer, {}).mode == "lockstep"


def test_to_values_is_the_inverse_of_from_values():
    values = to_values(from_values(Outer, {"scale": 3, "mode": "realtime"}))
    assert values["scale"] == 3 and values["mode"] == "realtime" and values["inner.scale"] == 1
    assert to_values(from_values(Outer, values)) == values


@pytest.mark.parametrize(
    "key, value, words",
    [
        ("inner.rate", "fast", ["inner.rate", "expected float"]),
        ("inner.scale", 2.0, ["inner.scale", "expected int"]),  # rclpy refuses a double for an integer too
        ("enabled", 1, ["enabled", "expected bool"]),
        ("inner.rate", 500.0, ["inner.rate", "outside its range [1.0, 120.0] Hz"]),
        ("mode", "fast", ["mode", "not one of ['lockstep', 'realtime']"]),
        ("topics", "/a", ["topics", "expected a list of str"]),
        ("topics", ["/a", 3], ["topics", "expected a list of str"]),
    ],
)
def test_from_values_names_the_key_of_a_wrong_value(key, value, words):
    with pytest.raises(ConfigError) as exc:
        from_values(Outer, {key: value}, where="node 'x'")
    assert isinstance(exc.value, ValueError)
    for w in ["node 'x'", *words]:
        assert w in str(exc.value)


def test_an_unknown_key_fails_with_the_closest_known_name():
    with pytest.raises(ConfigError, match=r"unknown setting 'inner\.rat' \(did you mean 'inner\.rate'\?\)"):
        from_values(Outer, {"inner.rat": 1.0})
    assert from_values(Outer, {"use_sim_time": True}, ignore=("use_sim_time",)).mode == "lockstep"


def test_the_dataclass_own_validation_becomes_a_config_error():
    @dataclass(frozen=True)
    class Checked:
        lo: float = setting(0.0, "low")
        hi: float = setting(1.0, "high")

        def __post_init__(self):
            if self.lo >= self.hi:
                raise ValueError("need lo < hi")

    with pytest.raises(ConfigError, match="planner: Checked: need lo < hi"):
        from_values(Checked, {"lo": 2.0}, where="planner")


def test_invalid_definitions_are_refused():
    @dataclass
    class BadDefault:
        x: float = setting(5.0, "x", range=(0.0, 1.0))

    @dataclass
    class Twice:
        a: Inner = group(Inner, prefix="")
        b: Inner = group(Inner, prefix="")

    @dataclass
    class EmptyList:
        x: tuple = setting((), "nothing to type it by")

    for cls, words in (
        (BadDefault, "outside its range"),
        (Twice, "two settings are named 'rate'"),
        (EmptyList, "non-empty default"),
    ):
        with pytest.raises(ConfigError, match=words):
            describe(cls)
    with pytest.raises(ConfigError, match="unknown fields"):
        group(Inner, defaults={"nope": 1})


def test_params_file_values_merges_wildcard_then_node_entry(tmp_path):
    f = tmp_path / "p.yaml"
    f.write_text(
        "/**:\n  ros__parameters: {rate: 10.0, shared: 1}\n"
        "planner:\n  ros__parameters: {rate: 20.0, gains: {kp: 1.5}}\n"
    )
    assert params_file_values(f, "planner") == {"rate": 20.0, "shared": 1, "gains.kp": 1.5}
    assert params_file_values(f, "/ns/other") == {"rate": 10.0, "shared": 1}
    g = tmp_path / "q.yaml"
    g.write_text("planner:\n  ros__parameters: {rate: 20.0}\n")
    assert params_file_values(g, "driver", required=False) == {}
    with pytest.raises(ConfigError, match="no entry for node 'driver'"):
        params_file_values(g, "driver")
