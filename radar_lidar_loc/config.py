"""Dataclass configurations loaded from YAML or dicts, with errors that name the bad field."""

from __future__ import annotations

import dataclasses
import re
import typing
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import yaml

from radar_lidar_loc.errors import BadInputError

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

T = TypeVar("T", bound="DataclassInstance")


def _coerce(name: str, value: Any, ftype: Any) -> Any:
    """Convert a YAML value to the field's declared type, or raise naming the field."""
    origin = typing.get_origin(ftype)
    if isinstance(ftype, type) and dataclasses.is_dataclass(ftype) and isinstance(value, dict):
        return load_config(ftype, value, prefix=f"{name}.")
    if ftype is bool:
        if isinstance(value, bool):
            return value
        raise BadInputError(f"parameter '{name}' must be true or false, got {value!r}")
    if ftype in (int, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise BadInputError(f"parameter '{name}' must be a number, got {value!r}")
        if ftype is int and float(value) != int(value):
            raise BadInputError(f"parameter '{name}' must be an integer, got {value!r}")
        return ftype(value)
    if ftype is str:
        if not isinstance(value, str):
            raise BadInputError(f"parameter '{name}' must be a string, got {value!r}")
        return value
    if origin in (list, tuple):
        if not isinstance(value, (list, tuple)):
            raise BadInputError(f"parameter '{name}' must be a list, got {value!r}")
        args = typing.get_args(ftype)
        inner = args[0] if args else Any
        items = [_coerce(f"{name}[{i}]", v, inner) if inner is not Any else v for i, v in enumerate(value)]
        return tuple(items) if origin is tuple else items
    return value


def load_config(cls: type[T], source: str | Path | dict | None = None, prefix: str = "") -> T:
    """Build dataclass `cls` from defaults overridden by a YAML file path or a dict.

    Unknown keys and values of the wrong type raise `BadInputError` naming the parameter. The
    dataclass's own `__post_init__` may validate ranges further.
    """
    if source is None:
        data: dict = {}
    elif isinstance(source, dict):
        data = source
    else:
        data = read_yaml_mapping(source)
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    kwargs = {}
    for key, value in data.items():
        if key not in fields:
            raise BadInputError(
                f"unknown parameter '{prefix}{key}' for {cls.__name__}; known: {', '.join(sorted(fields))}"
            )
        kwargs[key] = _coerce(prefix + key, value, hints[key])
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as exc:
        if isinstance(exc, BadInputError):
            raise
        raise BadInputError(f"invalid {cls.__name__} configuration: {exc}") from exc


def read_yaml_mapping(source: str | Path) -> dict:
    """The mapping a YAML file holds; `BadInputError` naming the file when it is missing, not YAML
    or not a mapping."""
    path = Path(source)
    if not path.is_file():
        raise BadInputError(f"config file {path} does not exist: pass an existing YAML file")
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as exc:
        raise BadInputError(f"config file {path} is not valid YAML: {exc}") from exc
    if not isinstance(data, dict):
        raise BadInputError(f"config file {path} must hold a mapping of parameters")
    return data


def section_of_params_file(source: str | Path, section: str) -> dict:
    """The nested mapping of parameters `section.*` in a file, read either as a ROS 2 params file
    (`node: ros__parameters: {section.a.b: v, ...}` with one node, e.g. config/tracker.yaml as it is
    shipped; the node's other parameters are not this section's and are left out) or as a plain
    mapping of the section's fields (`{a: {b: v}}`)."""
    data = read_yaml_mapping(source)
    nodes = [v for v in data.values() if isinstance(v, dict) and "ros__parameters" in v]
    if not nodes:
        return data
    if len(nodes) != 1 or len(data) != 1:
        raise BadInputError(f"config file {source} holds parameters of {len(data)} nodes: pass a file with one node's")
    params = nodes[0]["ros__parameters"] or {}
    if not isinstance(params, dict):
        raise BadInputError(f"config file {source}: ros__parameters must be a mapping")
    out: dict = {}
    for key, value in params.items():
        parts = str(key).split(".")
        if parts[0] != section or len(parts) < 2:
            continue
        node = out
        for part in parts[1:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise BadInputError(f"config file {source}: parameter '{key}' clashes with another one")
        node[parts[-1]] = value
    return out


def flatten_fields(cls: type, prefix: str = "") -> list[tuple[str, Any, Any]]:
    """(dotted name, default, type) of every leaf field of a (nested) config dataclass: the names
    the nodes declare as ROS parameters and `rll config dump` prints."""
    out = []
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        t = hints[f.name]
        if f.default is not dataclasses.MISSING:
            default = f.default
        else:
            assert f.default_factory is not dataclasses.MISSING, f"config field {prefix}{f.name} has no default"
            default = f.default_factory()
        if isinstance(t, type) and dataclasses.is_dataclass(t):
            out.extend(flatten_fields(t, f"{prefix}{f.name}."))
        else:
            out.append((f"{prefix}{f.name}", default, t))
    return out


_DOC_ENTRY = re.compile(r"^(\s*)([a-z_][a-z0-9_]*(?:\s*,\s*[a-z_][a-z0-9_]*)*)\s*:\s+(\S.*)$")


def field_docs(cls: type, prefix: str = "") -> dict[str, str]:
    """Dotted field name -> its description from the docstrings of `cls` and its nested configs,
    where a docstring describes fields as `name: text` or `name_a, name_b: text` entries (the
    project's convention); fields it does not describe are left out."""
    names = {f.name for f in dataclasses.fields(cls)}
    docs: dict[str, str] = {}
    current: list[str] = []
    indent = -1
    for line in (cls.__doc__ or "").splitlines():
        m = _DOC_ENTRY.match(line)
        keys = [k.strip() for k in m.group(2).split(",")] if m else []
        if m and keys and all(k in names for k in keys):
            current, indent = keys, len(m.group(1))
            for k in keys:
                docs[k] = m.group(3).strip()
        elif current and line.strip() and len(line) - len(line.lstrip()) > indent:
            for k in current:
                docs[k] += " " + line.strip()  # a continuation line of the entry
        else:
            current = []
    out = {f"{prefix}{k}": v for k, v in docs.items()}
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if dataclasses.is_dataclass(hints[f.name]):
            out.update(field_docs(hints[f.name], f"{prefix}{f.name}."))
    return out


def config_to_dict(cfg: Any) -> dict:
    """The dataclass as a plain dict (for writing next to results)."""
    return dataclasses.asdict(cfg)
