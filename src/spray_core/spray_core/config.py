"""Typed configuration over dataclasses: each setting of a component is one field with its unit, range and a
one-line description, and its ROS parameter is declared from that field (no rclpy here; the ROS side is
`spray_core.ros.params.declare_config`).

    @dataclass(frozen=True)
    class SegmentationConfig:
        min_area: float = setting(30.0, "smallest blob kept (full resolution)", unit="px", range=(0.0, 1e7))
        scale: int = setting(1, "segment at 1/scale resolution", range=(1, 8))
        kernel: np.ndarray = ...                                   # no setting: not a parameter, keeps its default

    @dataclass(frozen=True)
    class ExtractorConfig:
        segmentation: SegmentationConfig = group(SegmentationConfig)          # parameters segmentation.min_area, ...
        driver: DriverConfig = group(DriverConfig, prefix="")                 # flattened: the parameters keep the
                                                                              # driver's own names
        scene: SegmentationConfig = group(SegmentationConfig, defaults={"scale": 2})   # other defaults

    describe(ExtractorConfig)       # [Setting(name="segmentation.min_area", default=30.0, type=float, ...), ...]
    cfg = from_values(ExtractorConfig, {"segmentation.scale": 2}, where="moment_extractor")
    to_values(cfg)                  # {"segmentation.min_area": 30.0, "segmentation.scale": 2, ...}

Decisions:
- A setting's type is its default's (bool, int, float, str, or a tuple of one of them, from a non-empty default):
  a ROS parameter is typed by the value it is declared with, so the default is the type, as in rclpy. Lists
  become tuples, so a frozen config stays hashable and compares by value.
- `from_values` coerces an int to a float setting (YAML `rate: 30`) and a list to a tuple, and nothing else: a
  float for an int, a string for a number or a number for a bool is an error, as rclpy would refuse it.
- Every error is a `ConfigError` (a ValueError) that names the key: a wrong type, a value outside the range
  (inclusive) or not among the choices, and an unknown key (with the closest known names), so a misspelt key
  fails instead of being ignored. Keys that are not settings but legitimately present (`use_sim_time`, which
  rclpy declares itself) are passed as `ignore`.
- Missing keys take the defaults: completeness of a shipped file is checked by a test, not here.
- A dataclass's own validation (`__post_init__`) still runs; its error is re-raised as a ConfigError naming the
  class and `where`.
- Fields without setting metadata are not parameters and keep their defaults (e.g. the joint limit arrays of the
  driver). A group's `defaults` may set those too (the planner's potential field with `dof=3`).

`params_file_values` reads one node's values from a ROS 2 params file the way rcl merges them (plain YAML, for
the code that resolves the graph without rclpy).
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

_SETTING = "spray_setting"
_GROUP = "spray_group"
_SCALARS = (bool, int, float, str)


class ConfigError(ValueError):
    """A configuration value, key or definition is invalid; the message names the key and why."""


@dataclass(frozen=True)
class _SettingMeta:
    description: str
    unit: str
    range: tuple | None
    choices: tuple | None


@dataclass(frozen=True)
class _GroupMeta:
    cls: type
    prefix: str | None  # None: the field's name
    defaults: tuple  # ((field name, value), ...)


@dataclass(frozen=True)
class Setting:
    """One setting of a configuration class, as `describe` lists it."""

    name: str  # dotted parameter name ("segmentation.min_area"; flattened groups add nothing)
    path: tuple  # attribute path in the config object ("segmentation", "min_area")
    default: object
    type: type  # bool, int, float, str or tuple
    item_type: type | None  # the items' type of a tuple setting
    description: str
    unit: str = ""
    range: tuple | None = None  # (min, max), inclusive
    choices: tuple | None = None

    @property
    def text(self) -> str:
        """The one-line description with its unit, e.g. "IBVS gain λ [1/s]" (the ROS descriptor's)."""
        return f"{self.description} [{self.unit}]" if self.unit else self.description

    def check(self, value, where: str = ""):
        """`value` as this setting's type (int -> float, list -> tuple), or ConfigError naming the key."""
        label = f"{where}: " if where else ""
        expected = self.type.__name__ if self.item_type is None else f"a list of {self.item_type.__name__}"
        if self.type is tuple:
            if not isinstance(value, (list, tuple)):
                raise ConfigError(
                    f"{label}{self.name} = {value!r}: expected {expected} like the default {list(self.default)!r}"
                )
            try:
                value = tuple(_scalar(v, self.item_type) for v in value)
            except TypeError:
                raise ConfigError(
                    f"{label}{self.name} = {value!r}: expected {expected} like the default {list(self.default)!r}"
                ) from None
        else:
            try:
                value = _scalar(value, self.type)
            except TypeError:
                raise ConfigError(
                    f"{label}{self.name} = {value!r}: expected {expected} like the default {self.default!r}"
                ) from None
        if self.range is not None and not self.range[0] <= value <= self.range[1]:
            unit = f" {self.unit}" if self.unit else ""
            raise ConfigError(
                f"{label}{self.name} = {value!r} is outside its range [{self.range[0]}, {self.range[1]}]{unit}"
            )
        if self.choices is not None and value not in self.choices:
            raise ConfigError(f"{label}{self.name} = {value!r} is not one of {list(self.choices)}")
        return value


def _scalar(value, kind: type):
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if kind in (int, float) and isinstance(value, bool):
        raise TypeError
    if not isinstance(value, kind):
        raise TypeError
    return value


def setting(default, description: str, unit: str = "", range: tuple | None = None, choices: Iterable | None = None):
    """A dataclass field that is a setting (a ROS parameter): its default, a one-line description, the unit
    (SI / REP-103; "px" for image quantities), an inclusive (min, max) range or the allowed choices."""
    if isinstance(default, list):
        default = tuple(default)
    meta = _SettingMeta(
        description, unit, tuple(range) if range is not None else None, tuple(choices) if choices is not None else None
    )
    return dataclasses.field(default=default, metadata={_SETTING: meta})


def group(cls: type, prefix: str | None = None, defaults: Mapping | None = None):
    """A dataclass field holding the nested config `cls`, whose settings become `<prefix>.<name>` (prefix: the
    field's name by default; "" flattens them into the parent's names). `defaults` replace some of `cls`'s
    defaults in this place (settings or plain fields)."""
    if not dataclasses.is_dataclass(cls):
        raise ConfigError(f"group({cls!r}): not a dataclass")
    given = dict(defaults or {})
    names = {f.name for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(given) - names)
    if unknown:
        raise ConfigError(f"group({cls.__name__}): defaults for unknown fields {unknown}")
    meta = _GroupMeta(cls, prefix, tuple(given.items()))
    return dataclasses.field(default_factory=functools.partial(cls, **given), metadata={_GROUP: meta})


def _setting_of(name: str, path: tuple, default, meta: _SettingMeta, owner: str) -> Setting:
    kind, item = type(default), None
    if isinstance(default, tuple):
        if not default or type(default[0]) not in _SCALARS or any(type(v) is not type(default[0]) for v in default):
            raise ConfigError(
                f"{owner}.{path[-1]}: a list setting needs a non-empty default of one scalar type, got {default!r}"
            )
        kind, item = tuple, type(default[0])
    elif kind not in _SCALARS:
        raise ConfigError(
            f"{owner}.{path[-1]}: a setting's default must be a bool, int, float, str or a list of "
            f"them, got {default!r}"
        )
    if meta.range is not None and meta.choices is not None:
        raise ConfigError(f"{owner}.{path[-1]}: give a range or choices, not both")
    if meta.range is not None and (
        kind not in (int, float) or len(meta.range) != 2 or not meta.range[0] <= meta.range[1]
    ):
        raise ConfigError(f"{owner}.{path[-1]}: a range is (min, max) of a numeric setting, got {meta.range!r}")
    s = Setting(name, path, default, kind, item, meta.description, meta.unit, meta.range, meta.choices)
    s.check(default, owner)  # the default itself must be valid
    return s


@functools.cache
def _describe(cls: type, prefix: str, path: tuple, defaults: tuple) -> tuple:
    if not dataclasses.is_dataclass(cls):
        raise ConfigError(f"{cls!r} is not a dataclass")
    given = dict(defaults)
    out = []
    for f in dataclasses.fields(cls):
        if _SETTING in f.metadata:
            default = given.get(f.name, f.default)
            if isinstance(default, list):
                default = tuple(default)
            out.append(_setting_of(prefix + f.name, (*path, f.name), default, f.metadata[_SETTING], cls.__name__))
        elif _GROUP in f.metadata:
            g = f.metadata[_GROUP]
            p = f.name if g.prefix is None else g.prefix
            out += _describe(g.cls, prefix + (f"{p}." if p else ""), (*path, f.name), g.defaults)
    return tuple(out)


def describe(cls: type) -> list[Setting]:
    """The settings of a config class, nested groups included, in field order; ConfigError for an invalid
    definition (a bad default, range or choices, two settings with one name)."""
    settings = list(_describe(cls, "", (), ()))
    seen = set()
    for s in settings:
        if s.name in seen:
            raise ConfigError(f"{cls.__name__}: two settings are named {s.name!r}")
        seen.add(s.name)
    return settings


def setting_names(cls: type) -> list[str]:
    return [s.name for s in describe(cls)]


def from_values(cls: type, values: Mapping, where: str = "", ignore: Iterable[str] = ()):
    """An instance of `cls` from dotted name -> value (missing names: the defaults), checked and coerced; a
    ConfigError naming the key for a wrong type, an out-of-range value, a value not among the choices or an
    unknown key (other than those in `ignore`)."""
    settings = {s.name: s for s in describe(cls)}
    label = where or cls.__name__
    ignored = set(ignore)
    unknown = [k for k in values if k not in settings and k not in ignored]
    if unknown:
        hints = []
        for k in unknown:
            close = difflib.get_close_matches(str(k), list(settings), n=1)
            hints.append(f"{k!r}" + (f" (did you mean {close[0]!r}?)" if close else ""))
        listing = "" if all("did you mean" in h for h in hints) else f"; {cls.__name__} has: {', '.join(settings)}"
        raise ConfigError(f"{label}: unknown setting{'s' if len(unknown) > 1 else ''} {', '.join(hints)}{listing}")
    checked = {k: settings[k].check(v, label) for k, v in values.items() if k in settings}
    return _build(cls, "", checked, {}, label)


def _build(cls: type, prefix: str, checked: dict, defaults: dict, label: str):
    kwargs = dict(defaults)
    for f in dataclasses.fields(cls):
        if _SETTING in f.metadata and prefix + f.name in checked:
            kwargs[f.name] = checked[prefix + f.name]
        elif _GROUP in f.metadata:
            g = f.metadata[_GROUP]
            p = f.name if g.prefix is None else g.prefix
            kwargs[f.name] = _build(g.cls, prefix + (f"{p}." if p else ""), checked, dict(g.defaults), label)
    try:
        return cls(**kwargs)
    except (ValueError, TypeError) as exc:
        raise ConfigError(f"{label}: {cls.__name__}: {exc}") from exc


def to_values(obj) -> dict:
    """Dotted name -> value of every setting of a config object (the inverse of `from_values`)."""
    out = {}
    for s in describe(type(obj)):
        value = obj
        for part in s.path:
            value = getattr(value, part)
        out[s.name] = value
    return out


# ------------------------------------------------------------------------------------------ params files
def flatten_parameters(params: Mapping, prefix: str = "") -> dict:
    """Nested parameter mappings as rcl flattens them: `{camera: {fx: 1}}` -> `{"camera.fx": 1}`."""
    out = {}
    for k, v in params.items():
        name = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(flatten_parameters(v, name + "."))
        else:
            out[name] = v
    return out


def load_yaml_file(path, what: str, error: type[Exception] = ConfigError):
    """The YAML document in `path`, or `error` with a clear message (`what` names the file's kind) for a missing or
    malformed file."""
    import yaml

    path = Path(path)
    try:
        return yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise error(f"{what} not found: {path}") from None
    except yaml.YAMLError as exc:
        raise error(f"{what} {path} is not valid YAML: {exc}") from exc


def params_file_values(path, node_name: str, required: bool = True) -> dict:
    """The `ros__parameters` of `node_name` in a ROS 2 params YAML file, flattened to dotted names.

    Merges, in the order rcl applies them: `/**` (every node), then the node's own entry, with or without a
    leading slash or namespace (`/ns/node_name`). ConfigError for a missing file, a malformed layout, or (when
    `required`) a file with neither an entry for the node nor `/**`; rcl itself ignores such a file.
    """
    path = Path(path)
    data = load_yaml_file(path, "parameter file", ConfigError)
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"parameter file {path}: top level must map node names to ros__parameters")
    bare = node_name.strip("/").rsplit("/", 1)[-1]
    result: dict = {}
    matched = False
    keys = [k for k in data if k in ("/**", "**")]
    keys += [k for k in data if k not in ("/**", "**") and str(k).strip("/").rsplit("/", 1)[-1] == bare]
    for key in keys:
        entry = data[key]
        if not isinstance(entry, dict) or "ros__parameters" not in entry:
            raise ConfigError(f"parameter file {path}: entry {key!r} has no 'ros__parameters' mapping")
        params = entry["ros__parameters"] or {}
        if not isinstance(params, dict):
            raise ConfigError(f"parameter file {path}: {key!r}.ros__parameters must be a mapping")
        result.update(flatten_parameters(params))
        matched = True
    if not matched and required:
        raise ConfigError(
            f"parameter file {path} has no entry for node {node_name!r} nor '/**' (entries: {list(data)})"
        )
    return result
