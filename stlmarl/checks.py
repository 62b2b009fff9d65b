"""One way to check what a user gives the platform: spec and experiment files, a run's
configuration, an env's configuration, an algorithm's settings.

A *schema* is a pydantic dataclass in strict mode that declares each key's type, bounds and
default: an int where a float is meant is fine, a bool where an int is meant is not, a string is
never a number. :func:`check` builds one from a mapping and turns pydantic's first complaint into
an :class:`InputError` that names the key by its path (``ppo.gamma``, ``formulas[2].weight``),
says what it must be and what it got, and, for a value read from a YAML file
(:class:`YamlFile`), where: ``file:line:column`` (1-based). What a schema cannot say (one key
against another, a name that must resolve) the loader checks after it, raising the same error.

For instance ``check(PPOSettings, {"gamma": 1.5}, "ppo")`` raises ``InputError("ppo.gamma:
must be <= 1, got 1.5")``.
"""

from __future__ import annotations

import dataclasses
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any

import yaml
from pydantic import ConfigDict, Field, TypeAdapter, ValidationError

#: the config every schema is declared with
STRICT = ConfigDict(strict=True)

#: numbers with bounds, for schemas' annotations
Positive = Annotated[float, Field(gt=0)]
PositiveInt = Annotated[int, Field(gt=0)]
NonNegative = Annotated[float, Field(ge=0)]
NonNegativeInt = Annotated[int, Field(ge=0)]
Fraction = Annotated[float, Field(gt=0, le=1)]  # in (0, 1]
Finite = Annotated[float, Field(allow_inf_nan=False)]
PositiveFinite = Annotated[float, Field(gt=0, allow_inf_nan=False)]
Name = Annotated[str, Field(min_length=1)]


class InputError(ValueError):
    """Bad input: ``key`` names it by its path, ``message`` says what it must be, ``where`` is
    ``file:line:column`` (or the file, or ``""`` for input that came from no file)."""

    def __init__(self, key: str, message: str, where: str = ""):
        super().__init__(f"{where}: {key}: {message}" if where else f"{key}: {message}")
        self.key, self.message, self.where = key, message, where


class ConfigError(InputError):
    """A bad env configuration (a scenario env's keywords): ``key`` is ``<env>.<key>``."""


def key_path(*parts: str | int) -> str:
    """``("formulas", 2, "weight")`` -> ``formulas[2].weight``; empty parts are skipped."""
    out = ""
    for part in parts:
        if isinstance(part, int):
            out += f"[{part}]"
        elif part:
            out += f".{part}" if out else str(part)
    return out


def field_names(schema: type) -> list[str]:
    """The keys a schema (a dataclass) takes, in declaration order."""
    return [f.name for f in dataclasses.fields(schema)]


def check(
    schema: type,
    values: Mapping[str, Any],
    group: str = "",
    *,
    source: YamlFile | None = None,
    at: tuple[str | int, ...] = (),
    error: type[InputError] | None = None,
) -> Any:
    """``schema(**values)`` checked, or :class:`InputError` (``error``, a subclass, if given)
    for its first bad key (an unknown one lists the allowed keys). ``group`` prefixes the keys'
    names (``ppo`` -> ``ppo.gamma``); ``source`` and ``at`` (the path of ``values`` in the file)
    locate them."""
    error = error or InputError
    if not isinstance(values, Mapping):
        raise error(group or "file", f"must be a mapping, got {values!r}", _where(source, at))
    allowed = field_names(schema)
    unknown = [key for key in values if key not in allowed]
    if unknown:
        where = _where(source, (*at, unknown[0]), key=True)
        raise error(key_path(group, unknown[0]), f"unknown key; allowed: {', '.join(allowed)}", where)
    try:
        return schema(**values)
    except ValidationError as exc:
        first = exc.errors()[0]
        loc = tuple(part for part in first["loc"] if isinstance(part, int) or part.isidentifier())  # no union tags
        got = "" if first["type"] == "missing" else f", got {first['input']!r}"
        raise error(key_path(group, *loc), _phrase(first) + got, _where(source, (*at, *loc))) from None


def check_field(schema: type, name: str, value: Any, group: str = "", **located: Any) -> Any:
    """``value`` checked against field ``name`` of the dataclass ``schema`` alone, as
    :func:`check` checks it (``located``: its ``source`` and ``at``)."""
    hint = typing.get_type_hints(schema, include_extras=True)[name]
    try:
        return TypeAdapter(hint, config=STRICT).validate_python(value)
    except ValidationError as exc:
        where = _where(located.get("source"), (*located.get("at", ()), name))
        raise InputError(key_path(group, name), f"{_phrase(exc.errors()[0])}, got {value!r}", where) from None


def _phrase(error: Mapping[str, Any]) -> str:
    """pydantic's error as a short rule: ``must be int``, ``must be > 0``, ``must be one of [...]``."""
    kind, context = error["type"], error.get("ctx") or {}
    bounds = {
        "greater_than": "> {gt}",
        "greater_than_equal": ">= {ge}",
        "less_than": "< {lt}",
        "less_than_equal": "<= {le}",
    }
    if kind in bounds:
        return "must be " + bounds[kind].format(**{k: f"{v:g}" for k, v in context.items()})
    if kind == "missing":
        return "missing (required)"
    if kind == "finite_number":
        return "must be a finite number"
    if kind in {"too_short", "string_too_short"}:
        least = context.get("min_length", 1)
        return "must not be empty" if least == 1 else f"must have {least} or more items"
    if kind == "too_long":
        return f"must have {context.get('max_length')} or fewer items"
    if kind == "literal_error":
        return f"must be one of {context.get('expected', '')}"
    names = {"int": "int", "float": "float", "bool": "bool", "dict": "a mapping", "list": "a list", "string": "str"}
    for prefix, name in names.items():
        if kind.startswith(prefix):
            return f"must be {name}"
    return str(error["msg"])


class YamlFile:
    """A YAML file's data and the position of every key and value in it, for located errors.

    ``where(path)`` is ``file:line:column`` of the value at ``path`` (keys and list indices
    from the top, as :func:`key_path` takes them; ``key=True``: of the key itself), or of the
    deepest node on the way when the path goes further than the file."""

    def __init__(self, path: Path, text: str):
        self.path, self.text = path, text
        loader = yaml.SafeLoader(text)
        try:  # one parse: the node tree, and the data constructed from it
            self.root = loader.get_single_node()
            self.data = loader.construct_document(self.root) if self.root is not None else None
        except yaml.YAMLError as exc:
            mark = getattr(exc, "problem_mark", None)
            where = self._at(mark) if mark else str(path)
            raise InputError("file", f"not valid YAML: {getattr(exc, 'problem', None) or exc}", where) from None
        finally:
            loader.dispose()
        self._check_keys(self.root, ())

    def _at(self, mark: yaml.Mark) -> str:
        """``file:line:column`` (1-based) of a position in the file."""
        return f"{self.path}:{mark.line + 1}:{mark.column + 1}"

    def _check_keys(self, node: yaml.Node | None, path: tuple[str | int, ...]) -> None:
        """Every mapping key a name, none given twice (YAML would keep the last one silently)."""
        if isinstance(node, yaml.SequenceNode):
            for index, item in enumerate(node.value):
                self._check_keys(item, (*path, index))
        if not isinstance(node, yaml.MappingNode):
            return
        seen = set()
        for key, value in node.value:
            if not isinstance(key, yaml.ScalarNode) or key.tag != "tag:yaml.org,2002:str":
                raise InputError(
                    key_path(*path) or "file", f"keys are names, got {key.value!r}", self._at(key.start_mark)
                )
            if key.value in seen:
                raise InputError(key_path(*path, key.value), "given twice", self._at(key.start_mark))
            seen.add(key.value)
            self._check_keys(value, (*path, key.value))

    @classmethod
    def read(cls, path: str | Path, kind: str = "file") -> YamlFile:
        """The file at ``path``; ``kind`` names it in the error if it cannot be read (``spec file``)."""
        path = Path(path)
        try:
            return cls(path, path.read_text())
        except OSError as exc:
            raise InputError("file", f"cannot read {kind}: {exc.strerror}", str(path)) from None

    def node(self, path: tuple[str | int, ...], *, key: bool = False) -> yaml.Node | None:
        node = self.root
        for part in path:
            if isinstance(node, yaml.MappingNode):
                found = next(((k, v) for k, v in node.value if k.value == part), None)
                if found is None:
                    return node
                if key and part == path[-1]:
                    return found[0]
                node = found[1]
            elif isinstance(node, yaml.SequenceNode) and isinstance(part, int) and part < len(node.value):
                node = node.value[part]
            else:
                return node
        return node

    def where(self, path: tuple[str | int, ...] = (), *, key: bool = False) -> str:
        node = self.node(path, key=key)
        return str(self.path) if node is None else self._at(node.start_mark)


def _where(source: YamlFile | None, path: tuple[str | int, ...], *, key: bool = False) -> str:
    return source.where(path, key=key) if source is not None else ""
