"""Bounded documents: every JSON and TOML file the project reads, parsed within a size and a
nesting-depth limit, then checked against a small declarative schema.

Python's `json` and `tomllib` parsers recurse once per nesting level: a 200 KB manifest of
100,000 nested brackets ends in RecursionError, and TOML's dotted keys (`a.a.a...= 1`) 100,000
deep exhaust the memory (issue 27). So the depth is measured first, without recursion and
without parsing (brackets outside strings; for TOML also the segments of a dotted key), and a
document deeper than MAX_DEPTH never reaches the parser. A document parsed is then checked
against a schema (types, ranges, required keys; `Obj`, `Arr`, `Num`, `Str`, ...) so a reader
never meets a string where it does arithmetic: a bad document is one line naming the file and
the key (`result.json: quality.mean_error_deg must be a number, got 'x'`).

JSON's non-standard NaN and Infinity tokens and numbers that overflow a float (`1e400`) are
refused where a schema asks for a finite number; integers longer than Python's 4300-digit
conversion limit are refused as unreadable.
"""

from __future__ import annotations

import json
import math
import os
import re
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from smartflash.core.safe_read import read_regular_text

MAX_DEPTH = 32          # our deepest document (a result.json) nests 5 levels
JSON_MAX_BYTES = 16 << 20
TOML_MAX_BYTES = 1 << 20

# -- depth, measured without parsing ------------------------------------------------------
_JSON_STRING = re.compile(r'"(?:[^"\\]|\\.)*"', re.DOTALL)
_TOML_SKIP = re.compile(r'"""(?:[^\\]|\\.)*?"""|\'\'\'.*?\'\'\'|"(?:[^"\\\n]|\\.)*"'
                        r"|'[^'\n]*'|#[^\n]*", re.DOTALL)
_TOML_KEY_END = re.compile(r"[=,\[\]{}\n]")
_BRACKETS = re.compile(r"[\[\]{}]")


def _bracket_depth(text: str, limit: int = MAX_DEPTH) -> int:
    """The deepest nesting of [ and { in `text` (strings already removed), by a running sum;
    it stops counting once past `limit`."""
    depth = deepest = 0
    for match in _BRACKETS.finditer(text):
        depth += 1 if match.group() in "[{" else -1
        if depth > deepest:
            deepest = depth
            if deepest > limit:
                break
    return deepest


def json_depth(text: str, limit: int = MAX_DEPTH) -> int:
    """How deep the JSON `text` nests its arrays and objects (brackets outside strings),
    counted up to just past `limit`."""
    return _bracket_depth(_JSON_STRING.sub('""', text), limit)


def toml_depth(text: str, limit: int = MAX_DEPTH) -> int:
    """An upper bound of how deep the TOML `text` nests: the inline arrays and tables (brackets
    outside strings and comments) plus the segments of its longest dotted key."""
    bare = _TOML_SKIP.sub(lambda m: "" if m.group().startswith("#") else '""', text)
    dots = max((part.count(".") for part in _TOML_KEY_END.split(bare)), default=0)
    return _bracket_depth(bare, limit) + dots + 1


# -- schema --------------------------------------------------------------------------------
class Schema:
    """A rule for one value; `check` returns what is wrong with it or None."""

    def check(self, value: Any, key: str, report: Callable[[str, str], None]) -> None:
        raise NotImplementedError


def _kind(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return repr(value).lower()
    if isinstance(value, str):
        return repr(value[:40])
    if isinstance(value, int | float):
        return f"{value!r}"[:40]
    return {dict: "an object", list: "a list"}.get(type(value), type(value).__name__)


@dataclass(frozen=True)
class Anything(Schema):
    """Anything (its depth is still bounded by the parse)."""

    def check(self, value, key, report):
        return None


@dataclass(frozen=True)
class Num(Schema):
    """A finite number (JSON true/false are not numbers) in [low, high]; `integer` whole."""

    low: float | None = None
    high: float | None = None
    integer: bool = False

    def check(self, value, key, report):
        ok = (isinstance(value, int) if self.integer else isinstance(value, int | float))
        if isinstance(value, bool) or not ok:
            report(key, f"must be {'a whole number' if self.integer else 'a number'}, "
                        f"got {_kind(value)}")
            return
        if isinstance(value, float) and not math.isfinite(value):
            report(key, f"must be a finite number, got {value!r}")
        elif self.low is not None and value < self.low:
            report(key, f"must be at least {self.low:g}, got {_kind(value)}")
        elif self.high is not None and value > self.high:
            report(key, f"must be at most {self.high:g}, got {_kind(value)}")


@dataclass(frozen=True)
class Str(Schema):
    """A string without NUL or line breaks, at most `max_len` long, matching `pattern`, or one
    of `choices`."""

    max_len: int = 4096
    pattern: str | None = None
    choices: tuple[str, ...] | None = None
    empty: bool = True

    def check(self, value, key, report):
        if not isinstance(value, str):
            report(key, f"must be a string, got {_kind(value)}")
        elif "\x00" in value:
            report(key, "holds a NUL character")
        elif len(value) > self.max_len:
            report(key, f"is {len(value)} characters long, more than {self.max_len}")
        elif not value and not self.empty:
            report(key, "must not be empty")
        elif self.choices is not None and value not in self.choices:
            report(key, f"must be one of {', '.join(map(repr, self.choices))}, "
                        f"got {_kind(value)}")
        elif self.pattern is not None and not re.fullmatch(self.pattern, value):
            report(key, f"is not a valid value: {_kind(value)}")


@dataclass(frozen=True)
class Bool(Schema):
    def check(self, value, key, report):
        if not isinstance(value, bool):
            report(key, f"must be true or false, got {_kind(value)}")


@dataclass(frozen=True)
class Opt(Schema):
    """`inner`, or null."""

    inner: Schema

    def check(self, value, key, report):
        if value is not None:
            self.inner.check(value, key, report)


@dataclass(frozen=True)
class Arr(Schema):
    """A list of `item`s, `min_len` to `max_len` long."""

    item: Schema = field(default_factory=Anything)
    min_len: int = 0
    max_len: int = 1_000_000

    def check(self, value, key, report):
        if not isinstance(value, list):
            report(key, f"must be a list, got {_kind(value)}")
            return
        if not self.min_len <= len(value) <= self.max_len:
            span = (f"{self.min_len}" if self.min_len == self.max_len
                    else f"{self.min_len} to {self.max_len}")
            report(key, f"must hold {span} items, holds {len(value)}")
            return
        for i, item in enumerate(value):
            self.item.check(item, f"{key}[{i}]", report)


@dataclass(frozen=True)
class Obj(Schema):
    """An object whose keys in `fields` match their schemas; `required` must be present.
    Other keys are allowed (newer files keep older readers working) unless `closed`."""

    fields: Mapping[str, Schema] = field(default_factory=dict)
    required: tuple[str, ...] = ()
    closed: bool = False
    values: Schema | None = None  # the schema of every key not in `fields`

    def check(self, value, key, report):
        if not isinstance(value, dict):
            report(key or "the top level", f"must be an object, got {_kind(value)}")
            return
        for name in self.required:
            if name not in value:
                report(_join(key, name), "is missing")
        for name, item in value.items():
            rule = self.fields.get(name, self.values)
            if rule is None:
                if self.closed:
                    report(_join(key, name), "is not a known key")
                continue
            rule.check(item, _join(key, name), report)


def _join(key: str, name: str) -> str:
    return f"{key}.{name}" if key else name


class _Invalid(Exception):
    def __init__(self, key: str, problem: str) -> None:
        super().__init__(key, problem)
        self.key, self.problem = key, problem


def validate(value: Any, schema: Schema, source: str | os.PathLike[str],
             error: type[Exception]) -> Any:
    """`value` when it matches `schema`; else `error` naming `source`, the first bad key and
    what is wrong with it."""
    def report(key: str, problem: str) -> None:
        raise _Invalid(key, problem)

    try:
        schema.check(value, "", report)
    except _Invalid as bad:
        raise error(f"{source}: {bad.key} {bad.problem}") from None
    return value


def matches(value: Any, schema: Schema) -> bool:
    """Whether `value` matches `schema` (for readers that skip what does not)."""
    try:
        validate(value, schema, "", ValueError)
    except ValueError:
        return False
    return True


# -- parsing ------------------------------------------------------------------------------
def parse_json(text: str, source: str | os.PathLike[str], error: type[Exception],
               schema: Schema | None = None, what: str = "document",
               max_depth: int = MAX_DEPTH, unreadable: str = "not readable JSON") -> Any:
    """The JSON `text`, no deeper than `max_depth`, checked against `schema`; `unreadable`
    says what a syntax error is called."""
    if json_depth(text, max_depth) > max_depth:
        raise error(_too_deep(source, what, max_depth))
    try:
        data = json.loads(text)
    except (ValueError, RecursionError) as err:  # also an integer of more than 4300 digits
        raise error(f"{source}: {unreadable} ({err})") from None
    return data if schema is None else validate(data, schema, source, error)


def _too_deep(source: str | os.PathLike[str], what: str, limit: int) -> str:
    return (f"{source}: {what} nests more than {limit} levels deep, more than such a file "
            "can need (damaged or hostile)")


def load_json(path: str | os.PathLike[str], error: type[Exception],
              schema: Schema | None = None, what: str = "document",
              max_bytes: int = JSON_MAX_BYTES, unreadable: str = "not readable JSON") -> Any:
    """A JSON file (regular, at most `max_bytes`, UTF-8), depth-limited and checked."""
    text = read_regular_text(path, error, what, max_bytes)
    return parse_json(text, path, error, schema, what, unreadable=unreadable)


def parse_toml(text: str, source: str | os.PathLike[str], error: type[Exception],
               schema: Schema | None = None, what: str = "document",
               max_depth: int = MAX_DEPTH) -> dict[str, Any]:
    """The TOML `text`, no deeper than `max_depth`, checked against `schema`."""
    if toml_depth(text, max_depth) > max_depth:
        raise error(_too_deep(source, what, max_depth))
    try:
        data = tomllib.loads(text)
    except (ValueError, RecursionError) as err:  # TOMLDecodeError is a ValueError
        raise error(f"{source}: not valid TOML ({err})") from None
    return data if schema is None else validate(data, schema, source, error)


def load_toml(path: str | os.PathLike[str], error: type[Exception],
              schema: Schema | None = None, what: str = "document",
              max_bytes: int = TOML_MAX_BYTES) -> dict[str, Any]:
    """A TOML file (regular, at most `max_bytes`, UTF-8), depth-limited and checked."""
    text = read_regular_text(Path(path), error, what, max_bytes)
    return parse_toml(text, path, error, schema, what)


OBJECT = Obj()  # any JSON object
