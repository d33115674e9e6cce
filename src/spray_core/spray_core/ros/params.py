"""Parameter declaration with descriptors, detection of unknown overrides, and a YAML loader for scripts.

    PARAMS = [
        ParamSpec("rate", 30.0, "frame rate, Hz", range=(1.0, 120.0)),
        ParamSpec("encoding", "rgb8", "image encoding", choices=("rgb8", "bgr8")),
        ("frame_id", "hand_camera_optical", "frame of the published images"),   # tuples work too
        ("threshold", 0.5, "segmentation threshold", (0.0, 1.0)),              # 4th item: range or choices
    ]
    p = declare_parameters(node, PARAMS)          # p.rate, p["encoding"]
    check_unknown_parameters(node, p.names(), diagnostics=diag)

A float parameter given an integer in YAML (`rate: 30`) is accepted as 30.0 (rclpy would refuse it as a type
mismatch). An out-of-range or not-allowed value raises `ParameterError` (a ValueError) naming the parameter;
later `set_parameters` calls outside the range or choices are refused by the node.

A node whose settings are a typed configuration (`spray_core.config`: dataclass fields with unit, range and
description) declares them all from the class and gets the instance back:

    self.config = declare_config(self, PlannerConfig)     # every setting of PlannerConfig, with descriptors
    check_unknown_parameters(self, diagnostics=self.diag)
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.parameter import Parameter

from spray_core.config import ConfigError, describe, from_values, params_file_values


class ParameterError(ConfigError):
    """A parameter specification or value is invalid (a ConfigError, so a ValueError)."""


@dataclass(frozen=True)
class ParamSpec:
    name: str
    default: object
    description: str = ""
    range: tuple | None = None  # (min, max) for int/float parameters, inclusive
    choices: tuple | None = None  # allowed values
    read_only: bool = False
    step: float = 0.0  # range step, 0 = any value in the range

    def __post_init__(self):
        if not self.name:
            raise ParameterError("a parameter needs a name")
        if self.range is not None and self.choices is not None:
            raise ParameterError(f"parameter {self.name!r}: give a range or choices, not both")
        if self.range is not None:
            if len(self.range) != 2 or not all(_is_number(v) for v in self.range):
                raise ParameterError(f"parameter {self.name!r}: range must be (min, max), got {self.range!r}")
            if not _is_number(self.default):
                raise ParameterError(f"parameter {self.name!r}: a range needs a numeric default")
            if self.range[0] > self.range[1]:
                raise ParameterError(f"parameter {self.name!r}: range min > max: {self.range!r}")
        if self.choices is not None:
            object.__setattr__(self, "choices", tuple(self.choices))
            if self.default not in self.choices:
                raise ParameterError(
                    f"parameter {self.name!r}: default {self.default!r} is not one of {list(self.choices)}"
                )


class Params(dict):
    """The declared values: `p["name"]` or `p.name` (dots in names: use `p["a.b"]`)."""

    def __getattr__(self, name):
        try:
            return self[name]
        except KeyError:
            raise AttributeError(f"no parameter {name!r}; declared: {sorted(self)}") from None

    def names(self) -> list[str]:
        return list(self)


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _to_spec(item, name: str | None = None) -> ParamSpec:
    if isinstance(item, ParamSpec):
        return item
    if isinstance(item, Mapping):
        return ParamSpec(name=item.get("name", name), **{k: v for k, v in item.items() if k != "name"})
    if isinstance(item, Sequence) and not isinstance(item, str):
        items = list(item) if name is None else [name, *item]
        if not 2 <= len(items) <= 5:
            raise ParameterError(
                f"parameter spec must be (name, default, description[, range|choices[, read_only]]): {item!r}"
            )
        spec_name, default, *rest = items
        description = rest[0] if rest else ""
        constraint = rest[1] if len(rest) > 1 else None
        read_only = bool(rest[2]) if len(rest) > 2 else False
        if constraint is None:
            return ParamSpec(spec_name, default, description, read_only=read_only)
        if isinstance(constraint, tuple) and len(constraint) == 2 and all(_is_number(v) for v in constraint):
            return ParamSpec(spec_name, default, description, range=constraint, read_only=read_only)
        if isinstance(constraint, (list, set, frozenset, tuple)):
            return ParamSpec(spec_name, default, description, choices=tuple(constraint), read_only=read_only)
        raise ParameterError(f"parameter {spec_name!r}: constraint must be a (min, max) tuple or a list of choices")
    raise ParameterError(f"cannot read a parameter spec from {item!r}")


def to_specs(specs) -> list[ParamSpec]:
    """A list of ParamSpec / tuples / dicts, or a dict name -> (default, description[, constraint])."""
    if isinstance(specs, Mapping):
        return [_to_spec(v, name=k) for k, v in specs.items()]
    return [_to_spec(s) for s in specs]


def _descriptor(spec: ParamSpec) -> ParameterDescriptor:
    d = ParameterDescriptor(description=spec.description, read_only=spec.read_only)
    if spec.range is not None:
        lo, hi = spec.range
        if isinstance(spec.default, float):
            d.floating_point_range = [
                FloatingPointRange(from_value=float(lo), to_value=float(hi), step=float(spec.step))
            ]
        else:
            d.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=int(spec.step))]
    if spec.choices is not None:
        d.additional_constraints = "one of: " + ", ".join(repr(c) for c in spec.choices)
    return d


def declare_parameters(node, specs) -> Params:
    """Declare every parameter with a ParameterDescriptor and return their values (overrides applied).

    Raises ParameterError naming the parameter when an override has the wrong type, lies outside the range or
    is not one of the choices.
    """
    specs = to_specs(specs)
    overrides = getattr(node, "_parameter_overrides", {})
    values = Params()
    choices = {}
    for spec in specs:
        if isinstance(spec.default, float) and spec.name in overrides:
            given = overrides[spec.name].value
            if isinstance(given, int) and not isinstance(given, bool):  # YAML "rate: 30" for a float
                overrides[spec.name] = Parameter(spec.name, Parameter.Type.DOUBLE, float(given))
        try:
            param = node.declare_parameter(spec.name, spec.default, _descriptor(spec))
        except InvalidParameterTypeException as exc:
            raise ParameterError(
                f"parameter {spec.name!r} of node {node.get_name()!r}: wrong type ({exc}); "
                f"expected {type(spec.default).__name__} like the default {spec.default!r}"
            ) from exc
        except InvalidParameterValueException as exc:
            raise ParameterError(
                f"parameter {spec.name!r} of node {node.get_name()!r}: invalid value ({exc}); "
                f"allowed range {spec.range}"
            ) from exc
        if spec.choices is not None:
            if param.value not in spec.choices:
                raise ParameterError(
                    f"parameter {spec.name!r} of node {node.get_name()!r}: {param.value!r} is not one of "
                    f"{list(spec.choices)}"
                )
            choices[spec.name] = spec.choices
        values[spec.name] = param.value
    if choices:

        def _check_choices(parameters):
            for p in parameters:
                if p.name in choices and p.value not in choices[p.name]:
                    return SetParametersResult(
                        successful=False,
                        reason=f"{p.name} must be one of {list(choices[p.name])}, got {p.value!r}",
                    )
            return SetParametersResult(successful=True)

        node.add_on_set_parameters_callback(_check_choices)
    return values


def unknown_parameters(node, declared_names: Iterable[str] = ()) -> list[str]:
    """Names of the overrides given to the node (params file, -p, constructor) that nothing declared."""
    declared = set(declared_names)
    overrides = getattr(node, "_parameter_overrides", {})
    return sorted(n for n in overrides if n not in declared and not node.has_parameter(n))


def check_unknown_parameters(node, declared_names: Iterable[str] = (), diagnostics=None) -> list[str]:
    """Log an error (and a diagnostics error when a DiagnosticsReporter is given) naming every override
    that was not declared: rclpy silently ignores those, so a misspelt YAML key would go unnoticed.
    Returns the unknown names.
    """
    unknown = unknown_parameters(node, declared_names)
    if unknown:
        message = f"unknown parameters (not declared by {node.get_name()}, ignored): {', '.join(unknown)}"
        # The reporter logs what it publishes; log here when there is none or it suppressed a repeat.
        if diagnostics is None or not diagnostics.error(message, unknown=", ".join(unknown)):
            node.get_logger().error(message)
    return unknown


def declare_config(node, cls):
    """Declare every setting of the config class `cls` (`spray_core.config.describe`) as a parameter with its
    descriptor (description with unit, range, choices) and return the instance built from the values the node
    got (params files, -p, constructor overrides) with `from_values`, the same function that builds it from the
    graph without ROS. Raises ParameterError naming the parameter for a wrong type, range or choice.
    """
    settings = describe(cls)
    specs = [
        ParamSpec(s.name, list(s.default) if s.type is tuple else s.default, s.text, range=s.range, choices=s.choices)
        for s in settings
    ]
    values = declare_parameters(node, specs)
    for s in settings:
        if s.type is tuple and not values[s.name]:
            values[s.name] = ()  # a YAML [] arrives unset (rclpy cannot type an empty list)
    try:
        return from_values(cls, values, where=f"node {node.get_name()!r}")
    except ConfigError as exc:
        raise ParameterError(str(exc)) from exc


def load_yaml_parameters(path, node_name: str) -> dict:
    """Read the `ros__parameters` of `node_name` from a ROS 2 params YAML file (for core-only scripts).

    Merges, in the order rcl applies them: `/**` (every node), then the node's own entry, with or without a
    leading slash or namespace (`/ns/node_name`). Nested dicts are flattened to dotted names like rcl does
    (`camera: {fx: 1}` -> `camera.fx`). Raises ParameterError for a missing file, a malformed layout, or a
    file with neither an entry for the node nor `/**`. (`spray_core.config.params_file_values` without rclpy.)
    """
    try:
        return params_file_values(path, node_name)
    except ConfigError as exc:
        raise ParameterError(str(exc)) from exc
