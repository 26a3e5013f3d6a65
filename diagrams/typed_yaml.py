"""Typed dataclass configuration from YAML, with errors that name the field (`a.b[2]`) and what was expected.

Drake's `yaml_load_typed` is the style; this loader also takes tuple fields (which the task and camera
configs use) and checks every value's type.
"""
import dataclasses
import pathlib
import types
import typing


def from_plain(schema, data, path: str, base=None):
    """A dataclass `schema` from parsed YAML `data`, checking every field's name and type (errors name the
    field). Fields the data leave out keep `base`'s values (an instance of `schema`), else the defaults."""
    if data is None:
        return schema() if base is None else base
    if not isinstance(data, dict):
        raise ValueError(f"{path or 'top level'}: expected a mapping of {schema.__name__} fields, got {data!r}")
    hints = typing.get_type_hints(schema)
    names = [f.name for f in dataclasses.fields(schema)]
    unknown = sorted(set(data) - set(names))
    if unknown:
        where = f"{path}.{unknown[0]}" if path else unknown[0]
        raise ValueError(f"unknown field '{where}'; {schema.__name__} has: {', '.join(names)}")
    values = {}
    for f in dataclasses.fields(schema):
        where = f"{path}.{f.name}" if path else f.name
        if f.name in data:
            nested_base = getattr(base, f.name) if base is not None else None
            if dataclasses.is_dataclass(nested_base):
                values[f.name] = from_plain(type(nested_base), data[f.name], where, nested_base)
            else:
                values[f.name] = typed_value(hints[f.name], data[f.name], where)
        elif base is None and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise ValueError(f"field '{where}' is required ({schema.__name__} has no default for it)")
    return schema(**values) if base is None else dataclasses.replace(base, **values)


def typed_value(hint, value, path: str):
    """`value` (parsed YAML) checked and converted to the type `hint`; errors name the field `path`."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        (hint,) = [a for a in args if a is not type(None)]
        return typed_value(hint, value, path)
    if dataclasses.is_dataclass(hint):
        return from_plain(hint, value, path)
    if origin is list:
        if not isinstance(value, list):
            raise ValueError(f"field '{path}': expected a list, got {value!r}")
        return [typed_value(args[0] if args else object, v, f"{path}[{i}]") for i, v in enumerate(value)]
    if hint is tuple or origin is tuple:
        if not isinstance(value, list):
            raise ValueError(f"field '{path}': expected a list, got {value!r}")
        if args and args[-1] is not Ellipsis and len(args) != len(value):
            raise ValueError(f"field '{path}': expected {len(args)} values, got {len(value)}")
        item_hints = [args[0] if args and args[-1] is Ellipsis else (args[i] if args else object)
                      for i in range(len(value))]
        return tuple(typed_value(h, v, f"{path}[{i}]") for i, (h, v) in enumerate(zip(item_hints, value)))
    if hint is bool:
        if not isinstance(value, bool):
            raise ValueError(f"field '{path}': expected true or false, got {value!r}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"field '{path}': expected an integer, got {value!r}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"field '{path}': expected a number, got {value!r}")
        return float(value)
    if hint is str:
        if not isinstance(value, (str, int)) or isinstance(value, bool):
            raise ValueError(f"field '{path}': expected a string, got {value!r}")
        return str(value)
    return value


def yaml_error_place(error) -> str:
    """', line L, column C' of a PyYAML error (1-based), or '' when it carries no position."""
    mark = getattr(error, "problem_mark", None) or getattr(error, "context_mark", None)
    return "" if mark is None else f", line {mark.line + 1}, column {mark.column + 1}"


def load_typed_yaml(schema, path=None, *, data: str | None = None, base=None):
    """An instance of the dataclass `schema` from a YAML file (or YAML text), over `base` when given; unknown
    or mistyped fields raise ValueError naming the file and the field."""
    import yaml

    where = str(path) if data is None else "<text>"
    try:
        text = pathlib.Path(path).read_text(encoding="utf-8") if data is None else data
    except OSError as error:
        raise ValueError(f"config {where}: cannot read it: {error}") from None
    except UnicodeDecodeError as error:
        raise ValueError(f"config {where}: not UTF-8 text (byte {error.start}: {error.reason})") from None
    try:
        parsed = yaml.safe_load(text)
    except yaml.YAMLError as error:
        raise ValueError(f"config {where}{yaml_error_place(error)}: not valid YAML: "
                         f"{getattr(error, 'problem', None) or error}") from None
    try:
        return from_plain(schema, parsed, "", base)
    except ValueError as error:
        raise ValueError(f"config {where}: {error}") from None
