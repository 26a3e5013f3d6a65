"""Typed dataclass configuration from YAML through pydrake's `yaml_load_typed`, with errors that name the
file, the field (``a.b.c``) and the value.

Drake checks every name and type; its messages name the leaf field but not where it sits or which file it
came from, so on an error the YAML is walked beside the schema to name the full field path.
"""

from __future__ import annotations

import dataclasses
import pathlib
import re
import types
import typing

import yaml
from pydrake.common.yaml import yaml_load_typed

from dvrk_drake.validation import CONFIG_BYTES, duplicate_yaml_key, read_text_bounded


def load_typed(schema, path=None, *, data: str | None = None, defaults=None):
    """An instance of the dataclass `schema` from a YAML file (or YAML text), over `defaults` when given.
    Unknown or mistyped fields raise ValueError naming the file, the field and the value; a YAML syntax
    error names the line and column."""
    where = "<text>" if data is not None else str(path)
    try:
        # Bounded, and a FIFO or a device is refused rather than read (or waited on) without end.
        text = data if data is not None else read_text_bounded(pathlib.Path(path), "config", CONFIG_BYTES)
    except FileNotFoundError:
        raise ValueError(f"config {where}: cannot read it: No such file or directory") from None
    if len(text) > CONFIG_BYTES:
        raise ValueError(f"config {where}: larger than the {CONFIG_BYTES:,} bytes accepted")
    duplicate = duplicate_yaml_key(text)
    if duplicate:  # PyYAML and Drake keep the last value silently
        raise ValueError(f"config {where}: {duplicate}; each key may appear once")
    _resolve_annotations(schema)
    try:
        return yaml_load_typed(schema=schema, data=text, defaults=defaults)
    except yaml.YAMLError as error:
        mark = getattr(error, "problem_mark", None) or getattr(error, "context_mark", None)
        place = "" if mark is None else f", line {mark.line + 1}, column {mark.column + 1}"
        raise ValueError(f"config {where}{place}: not valid YAML: {getattr(error, 'problem', None) or error}") from None
    except (RuntimeError, ValueError, TypeError, AssertionError) as error:
        message = str(error) or type(error).__name__
        field = _locate(schema, text, message)
        if isinstance(error, AssertionError):  # Drake asserts a list for a list-typed field
            message = f"expected a list, got {message}"
        if field and "were unknown to the schema" in message:
            raise ValueError(
                f"config {where}: unknown field {field!r} (not in {schema.__name__} or its parts; "
                "a variant such as driver needs its tag, e.g. !CrtkDriver)"
            ) from None
        raise ValueError(f"config {where}: {f'field {field!r}: ' if field else ''}{message}") from None


def load_validated(schema, path=None, *, data: str | None = None, defaults=None):
    """`load_typed`, then the instance's ``validate()``; its ValueError gets the file name in front."""
    config = load_typed(schema, path, data=data, defaults=defaults)
    try:
        config.validate()
    except ValueError as error:
        raise ValueError(f"config {path if data is None else '<text>'}: {error}") from None
    return config


def _resolve_annotations(schema, seen=None) -> None:
    """Drake reads ``dataclasses.fields(schema)[i].type``, a string in modules with postponed annotations
    (``from __future__ import annotations``): set each to its evaluated type, through nested dataclasses."""
    seen = set() if seen is None else seen
    if not dataclasses.is_dataclass(schema) or schema in seen:
        return
    seen.add(schema)
    hints = typing.get_type_hints(schema)
    for f in dataclasses.fields(schema):
        f.type = hints[f.name]
        stack = [f.type]
        while stack:
            hint = stack.pop()
            stack.extend(typing.get_args(hint))
            _resolve_annotations(hint, seen)


class _Tagged(dict):
    tag = ""


class _TolerantLoader(yaml.SafeLoader):
    """Reads Drake's variant tags (``!CrtkDriver {...}``) as mappings that remember their tag."""


def _tagged(loader, suffix, node):
    value = _Tagged(loader.construct_mapping(node, deep=True)) if isinstance(node, yaml.MappingNode) else _Tagged()
    value.tag = suffix
    return value


_TolerantLoader.add_multi_constructor("!", _tagged)


def _members(hint, value) -> list:
    """The dataclass types `value` may be under `hint` (the tagged member of a variant)."""
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        options = [a for a in typing.get_args(hint) if dataclasses.is_dataclass(a)]
        tag = getattr(value, "tag", "")
        return [a for a in options if a.__name__ == tag] or options[:1]
    return [hint] if dataclasses.is_dataclass(hint) else []


def _fields(schema, node, path: str):
    """(path, key, value, hint or None if unknown) of every mapping entry under `schema`, depth first."""
    if not isinstance(node, dict):
        return
    hints = typing.get_type_hints(schema)
    for key, value in node.items():
        where = f"{path}.{key}" if path else str(key)
        yield where, key, value, hints.get(key)
        for member in _members(hints.get(key), value):
            yield from _fields(member, value, where)


def _mistyped(hint, value) -> bool:
    """A plain YAML value that cannot be of type `hint` (only the cases Drake reports without a name)."""
    if typing.get_origin(hint) is list:
        return not isinstance(value, list)
    if hint is float:
        return isinstance(value, (str, bool, list, dict))
    if hint is int:
        return not isinstance(value, int) or isinstance(value, bool)
    return False


def _locate(schema, text: str, message: str) -> str:
    """The full path of the field Drake's `message` is about ('' if it cannot tell)."""
    try:
        node = yaml.load(text, Loader=_TolerantLoader)  # noqa: S506 (a SafeLoader subclass)
    except yaml.YAMLError:
        return ""
    unknown = re.search(r"fields \[(.*?)\] were unknown", message)
    named = re.search(r"for '([^']+)'", message)
    value = re.search(r"(?:could not convert [^:]*|invalid literal for [^:]*): '(.*)'", message)
    entries = list(_fields(schema, node, ""))
    for where, key, item, hint in entries:
        if unknown and hint is None and repr(key) in unknown.group(1):
            return where
        if named and key == named.group(1):
            return where
        if value and isinstance(item, str) and item == value.group(1):
            return where
    if unknown or named:
        return ""
    return next((where for where, _, item, hint in entries if hint is not None and _mistyped(hint, item)), "")
