"""ROS 2 params YAML loading and dataclass configs built from flat dotted parameter names."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
import re
import typing
from typing import Any, ClassVar, Iterable, Mapping, TypeVar
import unicodedata

import yaml

from .input_files import (InputFileError, NoAliasSafeLoader, PARAMS_MAX_BYTES,
                          read_input_file, YamlAliasError)

C = TypeVar('C')


class ParamError(ValueError):
    """A parameter file or value that cannot be used; the message names the file and key."""


class _StrictYamlError(yaml.YAMLError):
    """What the strict params loader refuses (alias, duplicate key, odd numeral), with line."""


# Numerals as rcl's params parser and a reader expect them. PyYAML (YAML 1.1) also takes
# '1_000', '0.0_1', '010' (octal 8), '0x1f', '1:30' (sexagesimal 90) and reads '1e-3' as a
# string: the first five are refused, the exponent form is a float, as in ROS 2.
_STRICT_INT = re.compile(r'[-+]?(0|[1-9][0-9]*)')
_STRICT_FLOAT = re.compile(
    r'[-+]?([0-9]+\.[0-9]*|\.[0-9]+)([eE][-+]?[0-9]+)?|[-+]?[0-9]+[eE][-+]?[0-9]+'
    r'|[-+]?\.(inf|Inf|INF)|\.(nan|NaN|NAN)')
_EXPONENT_FLOAT = re.compile(r'^[-+]?([0-9]+(\.[0-9]*)?|\.[0-9]+)[eE][-+]?[0-9]+$')
_NUMBER_LIKE = re.compile(r'[-+]?[0-9._:]*[0-9][0-9._:eE+-]*')


class _StrictParamsLoader(NoAliasSafeLoader):
    """
    SafeLoader for params files: bounded and unambiguous.

    No aliases (rcl's own parser refuses them too; an alias bomb expands to gigabytes), no
    duplicate keys (YAML forbids them; PyYAML silently keeps the last), only plain decimal
    numerals (no '1_000', '0.0_1', octal, hex, sexagesimal, non-ASCII digits).
    """

    def construct_mapping(self, node, deep=False):  # noqa: D102 - PyYAML hook
        if isinstance(node, yaml.MappingNode):
            first: dict = {}
            for key_node, _ in node.value:
                key = self.construct_object(key_node, deep=True)
                line = key_node.start_mark.line + 1
                try:
                    hash(key)
                except TypeError:
                    continue  # PyYAML's own error names it below
                if key in first:
                    raise _StrictYamlError(
                        f'duplicate key {key!r} at line {line} (first at line {first[key]})')
                first[key] = line
        return super().construct_mapping(node, deep=deep)

    def construct_yaml_int(self, node):  # noqa: D102 - PyYAML hook
        _check_numeral(node, _STRICT_INT, 'integer')
        return super().construct_yaml_int(node)

    def construct_yaml_float(self, node):  # noqa: D102 - PyYAML hook
        _check_numeral(node, _STRICT_FLOAT, 'number')
        return super().construct_yaml_float(node)

    def construct_yaml_str(self, node):  # noqa: D102 - PyYAML hook
        value = super().construct_yaml_str(node)
        if node.style is None and any(not ch.isascii() and ch.isdigit() for ch in value):
            folded = unicodedata.normalize('NFKC', value)
            if _NUMBER_LIKE.fullmatch(folded.strip()):
                raise _StrictYamlError(
                    f'line {node.start_mark.line + 1}: {value!r} is written with non-ASCII '
                    f'digits: write {folded.strip()!r} (or quote it to mean a string)')
        return value


def _check_numeral(node: yaml.ScalarNode, pattern: re.Pattern, kind: str) -> None:
    if node.style is None and not pattern.fullmatch(node.value):
        raise _StrictYamlError(
            f'line {node.start_mark.line + 1}: {node.value!r} is not a plain decimal {kind} '
            "(no '_' separators, octal, hex or sexagesimal forms): write it as e.g. "
            "'0.01', '1000' or '1e-3'")


_StrictParamsLoader.add_constructor('tag:yaml.org,2002:int',
                                    _StrictParamsLoader.construct_yaml_int)
_StrictParamsLoader.add_constructor('tag:yaml.org,2002:float',
                                    _StrictParamsLoader.construct_yaml_float)
_StrictParamsLoader.add_constructor('tag:yaml.org,2002:str',
                                    _StrictParamsLoader.construct_yaml_str)
_StrictParamsLoader.add_constructor('tag:yaml.org,2002:map',
                                    _StrictParamsLoader.construct_yaml_map)
_StrictParamsLoader.add_implicit_resolver('tag:yaml.org,2002:float', _EXPONENT_FLOAT,
                                          list('-+0123456789'))


def parse_params_yaml(text: str, source: str) -> Any:
    """
    Return the document of a params YAML text, refusing aliases, duplicates, odd numerals.

    Raise ParamError naming `source`, the line and the reason.
    """
    try:
        return yaml.load(text, Loader=_StrictParamsLoader)  # noqa: S506 - a SafeLoader
    except (_StrictYamlError, YamlAliasError) as exc:
        raise ParamError(f'{source}: not valid YAML for ROS 2 parameters ({exc})') from None
    except yaml.YAMLError as exc:
        raise ParamError(f'{source}: not valid YAML ({exc})') from None
    except (ValueError, TypeError, OverflowError, RecursionError) as exc:
        # PyYAML's constructors raise these on e.g. `2001-02-30` (an impossible date) or
        # nesting deeper than the interpreter's recursion limit.
        raise ParamError(f'{source}: not valid YAML ({type(exc).__name__}: {exc})') from None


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


def _read_params_doc(path: Path) -> Any:
    """Return the YAML document of a params file (bounded read, strict parse)."""
    try:
        data = read_input_file(path, max_bytes=PARAMS_MAX_BYTES, what='params file')
    except InputFileError as exc:
        raise ParamError(str(exc)) from None
    try:
        text = data.decode('utf-8-sig')
    except UnicodeDecodeError as exc:
        raise ParamError(f'{path}: not UTF-8 text (byte {exc.start}): a binary file, not a '
                         'params YAML') from None
    if '\x00' in text:
        raise ParamError(f'{path}: not a params YAML: binary data (a NUL byte at offset '
                         f'{data.index(0)})')
    if not text.strip() or all(not line.strip() or line.lstrip().startswith('#')
                               for line in text.splitlines()):
        raise ParamError(f'{path}: params file is empty (expected "/**:" with '
                         '"ros__parameters:")')
    return parse_params_yaml(text, str(path))


def load_params_yaml(path: str | Path, node_name: str | None = None) -> dict[str, Any]:
    """
    Read a ROS 2 params YAML into flat dotted parameter names.

    Parameters under `/**` apply to every node; a section named after `node_name` (with or
    without a leading slash) overrides them, as in rclpy. Raise ParamError on a missing file,
    one that is not a regular file or over PARAMS_MAX_BYTES (refused without reading it), an
    empty or binary file, bad YAML (aliases, duplicate keys and odd numerals included: see
    parse_params_yaml) or a file without any `ros__parameters` section.
    """
    path = Path(path)
    doc = _read_params_doc(path)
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


def check_params_file(path: str | Path) -> None:
    """
    Refuse a params file that rcl should not be handed, with one clear line (ParamError).

    The checks of load_params_yaml that do not depend on the node: a bounded regular file,
    UTF-8 text, not empty, strict YAML (no aliases, duplicate keys or odd numerals) whose top
    level maps node names to `ros__parameters` mappings. A node calls it on each
    `--params-file` before rclpy.init, whose own parser would raise a traceback (binary file)
    or take an empty file silently.
    """
    path = Path(path)
    doc = _read_params_doc(path)
    if not isinstance(doc, Mapping) or not doc:
        raise ParamError(f'{path}: expected a mapping of node names to ros__parameters')
    for key, section in doc.items():
        if not isinstance(section, Mapping) or not isinstance(
                section.get('ros__parameters'), Mapping):
            raise ParamError(f'{path}: section {key!r} has no ros__parameters mapping')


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
