"""Configuration files: one TOML reader and writer, and fields declared with their ranges.

Every file the tool reads or writes as TOML (scene, geometry, batch, case metadata)
goes through this module:

- :func:`read_toml` / :func:`parse_toml` read with the standard library's
  :mod:`tomllib`; :func:`dumps_toml` / :func:`write_toml` write with ``tomli-w``,
  which escapes every string (quotes, backslashes, newlines, non-ASCII), so what is
  written parses back to the same values. Every error names the file.
- A field is *declared* once, next to the value it describes, by metadata built
  with :func:`number`, :func:`integer`, :func:`choice`, :func:`flag`, :func:`text`,
  :func:`name`, :func:`vector`, :func:`interval`, :func:`strings` or :func:`table`
  (the allowed
  values, the unit, a one-line description). On a dataclass field it goes into
  ``field(metadata=...)``; elsewhere into a plain ``{key: metadata}`` table.
  :func:`build` (a dataclass from a TOML table) and :func:`check_table` (a plain
  table) check every key and value against the declaration and raise
  :class:`~tumblerlab.errors.ConfigError` with one line that names the file, the
  table, the key, the value and what was expected::

      scene.toml: [tumbler] fill_fraction = 0.95: expected a number in [0.02, 0.8]

Examples
--------
>>> from dataclasses import dataclass, field
>>> @dataclass
... class Spec:
...     radius_m: float = field(default=0.07, metadata=number(1e-3, 10.0, unit="m"))
>>> build(Spec, {"radius_m": 0.1}, "a.toml: [tumbler]")
Spec(radius_m=0.1)
>>> build(Spec, {"radius_m": -1}, "a.toml: [tumbler]")
Traceback (most recent call last):
  ...
tumblerlab.errors.ConfigError: a.toml: [tumbler] radius_m = -1: expected a number in [0.001, 10] m
>>> parse_toml(dumps_toml({"title": 'a "b" \\\\ é'}), "t.toml")["title"]
'a "b" \\\\ é'
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import tomllib
from pathlib import Path

from tumblerlab.errors import ConfigError

__all__ = ["read_toml", "parse_toml", "dumps_toml", "write_toml",
           "number", "integer", "choice", "flag", "text", "name", "vector", "interval",
           "strings", "table", "describe", "convert", "check_value", "check_table", "build",
           "NAME_CHARACTERS"]

#: Characters allowed in names (tracks, jobs) besides letters and digits.
NAME_CHARACTERS = "_.-"


# ------------------------------------------------------------------ reading and writing

def parse_toml(text: str, where: str) -> dict:
    """Parse TOML text; ``where`` (a file name) starts every error message."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{where}: not valid TOML ({exc})") from None


def read_toml(path, what: str = "file") -> tuple[str, dict]:
    """Read a TOML file; return its text and the parsed table.

    ``what`` names the kind of file in messages ("scene file", "batch file").

    Raises
    ------
    ConfigError
        Naming the file: missing, unreadable, not UTF-8 or not valid TOML.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such {what}") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a folder, expected a {what}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read the {what} ({exc})") from None
    return text, parse_toml(text, str(path))


def _plain(value, where, key):
    """``value`` as tomli-w writes it: None left out (by the caller), tuples as lists."""
    if isinstance(value, bool) or isinstance(value, str):
        return value
    if isinstance(value, dict):
        return {str(k): _plain(v, where, f"{key}.{k}" if key else str(k))
                for k, v in value.items() if v is not None}
    if getattr(value, "ndim", 0) > 0:                                  # numpy array
        value = value.tolist()
    if isinstance(value, (list, tuple)):
        if any(v is None for v in value):
            raise ConfigError(f"{where}: {key} = {list(value)!r}: TOML has no empty value")
        return [_plain(v, where, key) for v in value]
    if hasattr(value, "item") and not isinstance(value, (int, float)):   # numpy scalar
        value = value.item()
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ConfigError(f"{where}: {key} = {value!r}: TOML files here hold finite "
                              f"numbers only")
        return value
    if isinstance(value, int):
        return value
    raise ConfigError(f"{where}: {key}: cannot write a {type(value).__name__} to TOML")


# tomli-w writes every array one item a line; an array of numbers or one-line strings
# (indented items that open no array or table) fits on one line when it is short
_ARRAY = re.compile(r"^(?P<key>[^\n]* = )\[\n(?P<items>(?:    [^\s\[{][^\n]*,\n)+)\]$",
                    re.MULTILINE)


def _one_line(m):
    items = [line.strip()[:-1] for line in m["items"].splitlines()]
    line = f"{m['key']}[{', '.join(items)}]"
    return line if len(line) <= 100 else m[0]


def dumps_toml(doc: dict, where: str = "<toml>", *, header: str = "") -> str:
    """TOML text of a mapping (keys absent where the value is None).

    Parameters
    ----------
    doc : dict
        Tables as nested dicts, arrays of tables as lists of dicts.
    where : str
        The file being written, for error messages.
    header : str
        Comment lines written first (each line gets ``# ``).

    Raises
    ------
    ConfigError
        Naming the file and key of a value TOML cannot hold (NaN, a None in a list,
        an object).
    """
    import tomli_w

    plain = _plain(doc, where, "")
    try:
        body = tomli_w.dumps(plain)
    except (TypeError, ValueError) as exc:      # pragma: no cover - _plain screens types
        raise ConfigError(f"{where}: cannot write TOML ({exc})") from None
    short = _ARRAY.sub(_one_line, body)
    if tomllib.loads(short) == tomllib.loads(body):     # never trust the rewrap blindly
        body = short
    lines = [("# " + line).rstrip() for line in header.splitlines()]
    return ("\n".join(lines) + "\n" if lines else "") + body


def write_toml(path, doc: dict, *, header: str = "") -> Path:
    """Write :func:`dumps_toml` of ``doc`` to ``path`` (through a temporary file)."""
    path = Path(path)
    text = dumps_toml(doc, str(path), header=header)
    tmp = path.with_name(path.name + ".tmp")
    try:
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, path)
    except OSError as exc:
        raise ConfigError(f"{path}: cannot write ({exc.strerror or exc})") from None
    return path


# ------------------------------------------------------------------ declarations

def number(lo=None, hi=None, *, lo_open=False, hi_open=False, doc="", unit="",
           words=()) -> dict:
    """A finite real number in ``[lo, hi]`` (``lo_open``/``hi_open``: exclusive; None: no
    bound), in ``unit``; or one of the strings ``words`` (e.g. ``("auto",)``), kept as
    given."""
    return {"kind": "number", "lo": lo, "hi": hi, "lo_open": lo_open, "hi_open": hi_open,
            "doc": doc, "unit": unit, "words": tuple(words)}


def integer(lo=None, hi=None, *, hi_open=False, doc="", unit="") -> dict:
    """A whole number in ``[lo, hi]`` (a TOML integer; ``hi_open`` excludes ``hi``)."""
    return {"kind": "integer", "lo": lo, "hi": hi, "lo_open": False, "hi_open": hi_open,
            "doc": doc, "unit": unit}


def choice(*choices, doc="") -> dict:
    """One of the given values."""
    return {"kind": "choice", "choices": tuple(choices), "doc": doc}


def flag(doc="") -> dict:
    """``true`` or ``false``."""
    return {"kind": "bool", "doc": doc}


def text(doc="") -> dict:
    """Any string (quotes, newlines and non-ASCII included)."""
    return {"kind": "text", "doc": doc}


def name(doc="") -> dict:
    """A non-empty name of letters, digits and ``_ . -`` (it becomes part of a path)."""
    return {"kind": "name", "doc": doc}


def vector(length, *, doc="", unit="", labels=None) -> dict:
    """A list of ``length`` finite numbers (``labels``, e.g. ``"x, y, z"``, in messages)."""
    return {"kind": "vector", "length": length, "doc": doc, "unit": unit, "labels": labels}


def interval(*, lo=None, doc="", unit="") -> dict:
    """``[low, high]``: two finite numbers, ``low <= high`` (and ``low >= lo``)."""
    return {"kind": "interval", "lo": lo, "doc": doc, "unit": unit}


def strings(*, doc="", min_length=0) -> dict:
    """A string or a list of strings (a list comes back)."""
    return {"kind": "strings", "min_length": min_length, "doc": doc}


def table(doc="") -> dict:
    """A sub-table (its own keys are checked by whoever reads it)."""
    return {"kind": "table", "doc": doc}


def _fmt(v):
    return f"{v:g}" if isinstance(v, float) else str(v)


def _describe_number(meta, kind, unit):
    """The number part of :func:`describe` ("a number in [lo, hi] unit")."""
    what = "a number" if kind == "number" else "an integer"
    lo, hi = meta.get("lo"), meta.get("hi")
    if lo is not None and hi is not None:
        left = "(" if meta.get("lo_open") else "["
        right = ")" if meta.get("hi_open") else "]"
        return f"{what} in {left}{_fmt(lo)}, {_fmt(hi)}{right}{unit}"
    if lo is not None:
        return f"{what} {'>' if meta.get('lo_open') else '>='} {_fmt(lo)}{unit}"
    if hi is not None:
        return f"{what} {'<' if meta.get('hi_open') else '<='} {_fmt(hi)}{unit}"
    return f"{what}{unit}"


def describe(meta: dict) -> str:
    """What a declaration accepts, as the end of "expected ..."."""
    kind = meta.get("kind", "number")
    unit = f" {meta['unit']}" if meta.get("unit") else ""
    if kind in ("number", "integer"):
        words = "".join(f' or "{w}"' for w in meta.get("words", ()))
        return _describe_number(meta, kind, unit) + words
    if kind == "choice":
        return "one of " + ", ".join(repr(c) for c in meta["choices"])
    if kind == "bool":
        return "true or false"
    if kind == "text":
        return "a string"
    if kind == "name":
        return f"a name of letters, digits, {', '.join(repr(c) for c in NAME_CHARACTERS)}"
    if kind == "vector":
        labels = meta.get("labels")
        inner = f"[{labels}]" if labels else f"a list of {meta['length']} numbers"
        return f"{inner}{' in ' + meta['unit'] if unit else ''}"
    if kind == "interval":
        low = f", low >= {_fmt(meta['lo'])}" if meta.get("lo") is not None else ""
        return f"[low, high] with low <= high{low}{unit}"
    if kind == "strings":
        return "a string or a list of strings" + (" (not empty)" if meta.get("min_length")
                                                  else "")
    if kind == "table":
        return "a table"
    raise ValueError(f"unknown declaration kind {kind!r}")


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and \
        math.isfinite(value)


def convert(meta: dict, value):
    """``value`` checked against a declaration and converted (floats, lists).

    Raises
    ------
    ValueError
        With :func:`describe` of the declaration as its message; callers put the file,
        table and key in front (see :func:`check_value`).
    """
    kind = meta.get("kind", "number")
    if kind in ("number", "integer"):
        if kind == "integer":
            ok = isinstance(value, int) and not isinstance(value, bool)
        else:
            ok = _is_number(value)
        lo, hi = meta.get("lo"), meta.get("hi")
        if isinstance(value, str) and value in meta.get("words", ()):
            return value
        if ok and not ((lo is not None and (value < lo or (meta.get("lo_open") and value == lo)))
                       or (hi is not None and (value > hi or (meta.get("hi_open")
                                                              and value == hi)))):
            return int(value) if kind == "integer" else float(value)
    elif kind == "choice":
        # true is not 1: a choice of numbers or strings takes no boolean
        if not isinstance(value, bool) and value in meta["choices"]:
            return value
    elif kind == "bool":
        if isinstance(value, bool):
            return value
    elif kind == "text":
        if isinstance(value, str):
            return value
    elif kind == "name":
        if isinstance(value, str) and value and \
                all(c.isalnum() or c in NAME_CHARACTERS for c in value):
            return value
    elif kind == "vector":
        if isinstance(value, (list, tuple)) and len(value) == meta["length"] and \
                all(_is_number(v) for v in value):
            return [float(v) for v in value]
    elif kind == "interval":
        lo = meta.get("lo")
        if isinstance(value, (list, tuple)) and len(value) == 2 and \
                all(_is_number(v) for v in value) and value[0] <= value[1] and \
                (lo is None or value[0] >= lo):
            return (float(value[0]), float(value[1]))
    elif kind == "strings":
        items = [value] if isinstance(value, str) else value
        if isinstance(items, list) and all(isinstance(v, str) for v in items) and \
                len(items) >= meta.get("min_length", 0):
            return list(items)
    elif kind == "table":
        if isinstance(value, dict):
            return value
    else:
        raise ValueError(f"unknown declaration kind {kind!r}")
    raise ValueError(describe(meta))


def _loc(where: str) -> str:
    """``where`` as the start of a message about a key: ``"a.toml:"``, ``"a.toml: [bed]"``."""
    return where if where.endswith(("]", ":")) or "]" in where.rsplit(":", 1)[-1] \
        else where + ":"


def check_value(meta: dict, value, where: str, key: str):
    """:func:`convert`, raising ``ConfigError("{where} {key} = {value!r}: expected ...")``.

    ``where`` names the file and the table, e.g. ``"scene.toml: [bed]"`` (or just the
    file, for a top-level key).
    """
    try:
        return convert(meta, value)
    except ValueError as exc:
        raise ConfigError(f"{_loc(where)} {key} = {value!r}: expected {exc}") from None


def check_table(table, declared: dict, where: str, *, required=()) -> dict:
    """Check a plain TOML table against ``{key: declaration}``; return converted values.

    Unknown keys and missing ``required`` keys are errors; absent optional keys are
    absent from the result.
    """
    if not isinstance(table, dict):
        raise ConfigError(f"{_loc(where)} expected a table, got {table!r}")
    for key in table:
        if key not in declared:
            raise ConfigError(f"{_loc(where)} unknown key '{key}' (allowed: "
                              f"{', '.join(declared)})")
    for key in required:
        if key not in table:
            raise ConfigError(f"{_loc(where)} {key} is missing: expected "
                              f"{describe(declared[key])}")
    return {key: check_value(declared[key], value, where, key) for key, value in table.items()}


def build(cls, table, where: str, *, extra_keys=()):
    """A dataclass ``cls`` from a TOML table, every value checked against its field's
    declaration (fields without one are not settable from a file).

    ``extra_keys`` are keys the caller handles itself (listed as allowed in messages).
    """
    declared = {f.name: dict(f.metadata) for f in dataclasses.fields(cls)
                if "kind" in f.metadata}
    if not isinstance(table, dict):
        raise ConfigError(f"{_loc(where)} expected a table, got {table!r}")
    for key in table:
        if key not in declared:
            raise ConfigError(f"{_loc(where)} unknown key '{key}' (allowed: "
                              f"{', '.join(list(declared) + list(extra_keys))})")
    return cls(**check_table(table, declared, where))
