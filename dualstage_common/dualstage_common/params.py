"""ROS 2 params YAML loading and dataclass configs built from flat dotted parameter names."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
import typing
from typing import Any, ClassVar, Iterable, Mapping, TypeVar

import yaml

C = TypeVar('C')


class ParamError(ValueError):
    """A parameter file or value that cannot be used; the message names the file and key."""


def param_field(default: Any, description: str, *, lb: float | None = None,
                ub: float | None = None, lb_open: bool = False,
                choices: tuple[str, ...] | None = None) -> Any:
    """
    Declare a config field with its description and admissible range.

    lb/ub are inclusive bounds unless lb_open (then value > lb is required). The metadata is
    used both for validation at construction and for ROS parameter descriptors in the nodes.
    """
    return dataclasses.field(default=default, metadata={
        'description': description, 'lb': lb, 'ub': ub, 'lb_open': lb_open,
        'choices': choices})


def validate_fields(obj: Any) -> None:
    """
    Check every field of a dataclass instance against its declared type and range.

    Raise ParamError naming the field and the reason. Call from __post_init__.
    """
    hints = typing.get_type_hints(type(obj))
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        kind = hints.get(f.name)
        name = f'{type(obj).__name__}.{f.name}'
        if kind is bool:
            if not isinstance(value, bool):
                raise ParamError(f'{name}: expected a boolean, got {value!r}')
            continue
        if kind is int:
            if isinstance(value, bool) or not isinstance(value, int):
                raise ParamError(f'{name}: expected an integer, got {value!r}')
        elif kind is float:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ParamError(f'{name}: expected a number, got {value!r}')
            try:
                value = float(value)   # an int beyond the float range overflows
            except OverflowError:
                value = math.inf
            if not math.isfinite(value):
                raise ParamError(f'{name}: must be finite, got {getattr(obj, f.name)!r:.40}')
            object.__setattr__(obj, f.name, value)
        elif kind is str:
            if not isinstance(value, str):
                raise ParamError(f'{name}: expected a string, got {value!r}')
        meta = f.metadata
        if not meta:
            continue
        choices = meta.get('choices')
        if choices is not None and value not in choices:
            raise ParamError(f'{name}: {value!r} is not one of {list(choices)}')
        lb, ub = meta.get('lb'), meta.get('ub')
        if lb is not None:
            if meta.get('lb_open') and not value > lb:
                raise ParamError(f'{name}: must be > {lb}, got {value!r}')
            if not meta.get('lb_open') and not value >= lb:
                raise ParamError(f'{name}: must be >= {lb}, got {value!r}')
        if ub is not None and not value <= ub:
            raise ParamError(f'{name}: must be <= {ub}, got {value!r}')


def flatten(tree: Mapping[str, Any], prefix: str = '') -> dict[str, Any]:
    """Flatten nested mappings into dotted names, as ROS 2 does with a params YAML."""
    flat: dict[str, Any] = {}
    for key, value in tree.items():
        name = f'{prefix}{key}'
        if isinstance(value, Mapping):
            flat.update(flatten(value, name + '.'))
        else:
            flat[name] = value
    return flat


def load_params_yaml(path: str | Path, node_name: str | None = None) -> dict[str, Any]:
    """
    Read a ROS 2 params YAML into flat dotted parameter names.

    Parameters under `/**` apply to every node; a section named after `node_name` (with or
    without a leading slash) overrides them, as in rclpy. Raise ParamError on a missing file,
    bad YAML or a file without any `ros__parameters` section.
    """
    path = Path(path)
    try:
        text = path.read_bytes().decode('utf-8-sig')
    except OSError as exc:
        raise ParamError(f'{path}: cannot read params file ({exc.strerror})') from exc
    except UnicodeDecodeError as exc:
        raise ParamError(f'{path}: not UTF-8 text (byte {exc.start})') from None
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ParamError(f'{path}: not valid YAML ({exc})') from exc
    except (ValueError, TypeError, OverflowError, RecursionError) as exc:
        # PyYAML's constructors raise these on e.g. `2001-02-30` (an impossible date) or
        # nesting deeper than the interpreter's recursion limit.
        raise ParamError(f'{path}: not valid YAML ({type(exc).__name__}: {exc})') from None
    if not isinstance(doc, Mapping):
        raise ParamError(f'{path}: expected a mapping of node names to ros__parameters')
    sections = []
    for key in ('/**', '**'):
        if key in doc:
            sections.append((key, doc[key]))
    if node_name is not None:
        bare = node_name.lstrip('/')
        for key in (bare, '/' + bare):
            if key in doc:
                sections.append((key, doc[key]))
    if not sections:
        raise ParamError(f'{path}: no "/**" section (or one for node {node_name!r})')
    flat: dict[str, Any] = {}
    for key, section in sections:
        if not isinstance(section, Mapping) or not isinstance(
                section.get('ros__parameters'), Mapping):
            raise ParamError(f'{path}: section {key!r} has no ros__parameters mapping')
        try:
            flat.update(flatten(section['ros__parameters']))
        except RecursionError:   # a mapping that contains itself through a YAML alias
            raise ParamError(f'{path}: section {key!r}: nesting too deep (recursive '
                             'alias?)') from None
    return flat


def config_keys(cls: type, prefix: str) -> list[str]:
    """Return the dotted parameter names a config dataclass reads under prefix."""
    return [f'{prefix}{f.name}' for f in dataclasses.fields(cls)]


def config_from_params(cls: type[C], flat: Mapping[str, Any], prefix: str,
                       source: str = 'parameters') -> C:
    """
    Build config dataclass cls from the flat parameters under prefix.

    Missing keys take the dataclass default; values are validated by the class itself.
    Errors are re-raised with the source (file name) and the dotted key.
    """
    kwargs = {}
    for f in dataclasses.fields(cls):
        key = f'{prefix}{f.name}'
        if key in flat:
            kwargs[f.name] = flat[key]
    try:
        return cls(**kwargs)
    except ParamError as exc:
        message = str(exc)
        head = f'{cls.__name__}.'   # validate_fields names `Class.field`: give the dotted key
        if message.startswith(head):
            message = prefix + message[len(head):]
        else:
            message = f'{prefix}: {message}'
        raise ParamError(f'{source}: {message}') from exc


class ParamGroup:
    """
    Mixin of a config dataclass read from one group of the params YAML (`PREFIX` + field).

    Subclasses set the class attribute PREFIX (e.g. 'mpc.').
    """

    PREFIX: ClassVar[str] = ''

    @classmethod
    def from_params(cls: type[C], flat: Mapping[str, Any], source: str = 'parameters') -> C:
        """Build from the flat dotted parameters of the group (missing keys: defaults)."""
        return config_from_params(cls, flat, cls.PREFIX, source)

    @classmethod
    def keys(cls) -> list[str]:
        """Return every dotted parameter name this config reads."""
        return config_keys(cls, cls.PREFIX)


def config_to_params(obj: Any, prefix: str) -> dict[str, Any]:
    """Return the flat dotted parameters of a config dataclass instance."""
    return {f'{prefix}{f.name}': getattr(obj, f.name) for f in dataclasses.fields(obj)}


def reject_unknown(flat: Mapping[str, Any], known: Iterable[str], source: str) -> None:
    """Raise ParamError listing every key of flat that no config reads."""
    known_set = set(known) | {'use_sim_time'}
    unknown = sorted(k for k in flat if k not in known_set)
    if unknown:
        raise ParamError(f'{source}: unknown parameter(s): {", ".join(unknown)}')


def describe(cls: type) -> list[tuple[str, Any, str, float | None, float | None]]:
    """Return (field, default, description, lb, ub) for each field of a config dataclass."""
    rows = []
    for f in dataclasses.fields(cls):
        meta = f.metadata or {}
        rows.append((f.name, f.default, meta.get('description', ''), meta.get('lb'),
                     meta.get('ub')))
    return rows
