"""Typed TOML configuration, validated on load, totally.

Config files are decoded straight into ``msgspec.Struct`` types declared with
``forbid_unknown_fields=True``; then every value is checked against the field's declared
:class:`Check` (``Annotated[float, Check(lo, hi)]``). A misspelt key, a wrong type, a number
that is not finite (TOML has ``nan`` and ``inf``) or an out-of-range value is a
:class:`ConfigError` whose one-line message names the file and the dotted key::

    scenario.toml: radar.x: must be a finite number, got nan

Why total, and why here: a NaN or an infinity that gets past the loader surfaces minutes later,
deep in numpy or on the wire, naming no key. So every ``float`` a file gives must be
finite unless its field says ``Check(finite=False)``, whatever the struct, and the bounds live
beside the field they bound: a key added to a struct is validated by declaring its ``Check``
(no second list to keep in step). Values the file does not give (the field's default) are the
code's, and are not checked. Rules that tie two keys together stay in the loader's own
``validate`` (:func:`check_range` for those).
"""

from __future__ import annotations

import math
import re
import tomllib
import types
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import msgspec
import tomli_w

__all__ = [
    "ConfigError",
    "Check",
    "MAX_SEED",
    "load_toml",
    "decode_toml",
    "convert",
    "check_values",
    "dump_toml",
    "check_range",
    "seed_arg",
]

T = TypeVar("T")

#: Seeds are non-negative and fit a signed 64-bit integer: numpy refuses negative seeds (naming
#: no key), and a seed goes into logs, CSV rows and command lines, where a 300-digit one helps
#: nobody.
MAX_SEED = 2**63 - 1


class ConfigError(ValueError):
    """A configuration file or value is invalid; the message names the file and the key."""


@dataclass(frozen=True)
class Check:
    """What a config field's values must be, as ``Annotated[type, Check(...)]`` metadata.

    On a scalar field it bounds the value; on a list or tuple field it bounds the length
    (``min_len``, ``max_len``) and each element (``lo``, ``hi``, ``choices``, ``pattern``).

    Parameters
    ----------
    lo, hi : closed bounds of a number (None: unbounded on that side).
    finite : a float must be finite (the default: TOML's ``nan`` and ``inf`` are floats).
    min_len, max_len : bounds of a list's or a tuple's length.
    choices : the allowed strings.
    pattern : a regular expression a string must match in full (``why`` says what it means).
    why : appended to the error, the physical reason for the bound.
    """

    lo: float | None = None
    hi: float | None = None
    finite: bool = True
    min_len: int | None = None
    max_len: int | None = None
    choices: tuple[str, ...] | None = None
    pattern: str | None = None
    why: str = ""


_NO_CHECK = Check()


def _fmt(x: object) -> str:
    if isinstance(x, float):
        return f"{x:g}"
    return repr(x) if isinstance(x, str) else str(x)


def _fail(source: str, key: str, msg: str, why: str = "") -> ConfigError:
    return ConfigError(f"{source}: {key or 'top level'}: {msg}" + (f" ({why})" if why else ""))


def _unwrap(tp: Any) -> tuple[Any, Check | None]:
    """The type under ``Annotated`` / ``X | None``, and its Check."""
    check = None
    while True:
        origin = typing.get_origin(tp)
        if origin is typing.Annotated:
            found = [m for m in tp.__metadata__ if isinstance(m, Check)]
            check = found[0] if found else check
            tp = typing.get_args(tp)[0]
        elif origin in (typing.Union, types.UnionType):
            args = [a for a in typing.get_args(tp) if a is not type(None)]
            if len(args) != 1:
                return tp, check
            tp = args[0]
        else:
            return tp, check


def _check_scalar(value: Any, c: Check, source: str, key: str) -> None:
    if isinstance(value, bool):
        return
    if isinstance(value, float) and c.finite and not math.isfinite(value):
        raise _fail(source, key, f"must be a finite number, got {_fmt(value)}")
    if isinstance(value, int | float):
        lo = -math.inf if c.lo is None else c.lo
        hi = math.inf if c.hi is None else c.hi
        if not lo <= value <= hi:
            if c.lo is None:
                rule = f"at most {_fmt(c.hi)}"
            elif c.hi is None:
                rule = f"at least {_fmt(c.lo)}"
            else:
                rule = f"in [{_fmt(c.lo)}, {_fmt(c.hi)}]"
            raise _fail(source, key, f"must be {rule}, got {_fmt(value)}", c.why)
    elif isinstance(value, str):
        if c.choices is not None and value not in c.choices:
            raise _fail(source, key, f"must be one of {', '.join(map(repr, c.choices))}, "
                        f"got {value!r}", c.why)
        if c.pattern is not None and not re.fullmatch(c.pattern, value):
            raise _fail(source, key, f"{value!r} is not {c.why or 'allowed'}")


def _walk(value: Any, tp: Any, source: str, key: str, inherited: Check | None) -> None:
    base, check = _unwrap(tp)
    c = check or inherited or _NO_CHECK
    if value is None:
        return
    if isinstance(value, msgspec.Struct):
        check_values(value, source, key)
    elif isinstance(value, dict):
        args = typing.get_args(base)
        vt = args[1] if len(args) == 2 else Any
        for k, v in value.items():
            _walk(v, vt, source, f"{key}.{k}" if key else str(k), None)
    elif isinstance(value, list | tuple):
        n = len(value)
        if c.min_len is not None and n < c.min_len:
            raise _fail(source, key, f"needs at least {c.min_len} entries, got {n}", c.why)
        if c.max_len is not None and n > c.max_len:
            raise _fail(source, key, f"takes at most {c.max_len} entries, got {n}", c.why)
        args = typing.get_args(base)
        # Elements inherit the field's bounds (an RGB triple's [0, 255]), not its lengths.
        elem = Check(c.lo, c.hi, c.finite, None, None, c.choices, c.pattern, c.why)
        for i, v in enumerate(value):
            if typing.get_origin(base) is tuple and args and args[-1] is not Ellipsis:
                et = args[i] if i < len(args) else Any
            else:
                et = args[0] if args else Any
            _walk(v, et, source, f"{key}[{i}]", elem)
    else:
        _check_scalar(value, c, source, key)


def check_values(obj: msgspec.Struct, source: str, prefix: str = "") -> None:
    """Check every value ``obj`` got from its file against its field's :class:`Check`.

    Floats must be finite unless the field says otherwise; nested structs, lists, tuples and
    tables are walked, and the error names the dotted key (``fleet.anchors[0].x``). A value
    that *is* the field's default (the very object) came from the code, not the file, and is
    skipped: a ``nan`` default meaning "not measured" stays allowed.
    """
    for f in msgspec.structs.fields(type(obj)):
        value = getattr(obj, f.name)
        if f.default is not msgspec.NODEFAULT and value is f.default:
            continue
        _walk(value, f.type, source, f"{prefix}.{f.name}" if prefix else f.name, None)


_AT = re.compile(r"^(?P<msg>.*?)(?: - at `\$(?P<path>[^`]*)`)?$")


def _validation_message(exc: msgspec.ValidationError, source: str, prefix: str) -> ConfigError:
    """msgspec's ``Expected `float`, got `str` - at `$.radar.x``` as ``radar.x: expected
    float, got str``, in TOML's words (a table, not an object)."""
    m = _AT.match(str(exc))
    assert m is not None
    msg, path = m.group("msg"), (m.group("path") or "").lstrip(".")
    key = ".".join(p for p in (prefix, path) if p)
    if field := re.fullmatch(r"Object contains unknown field `(.*)`", msg):
        return _fail(source, f"{key}.{field[1]}" if key else field[1], "unknown key")
    if field := re.fullmatch(r"Object missing required field `(.*)`", msg):
        return _fail(source, f"{key}.{field[1]}" if key else field[1], "missing required key")
    words = {"got `float`": "got a float", "`object`": "a table", "`array`": "an array",
             "`str`": "a string", "`float`": "a number", "`int`": "an integer",
             "`bool`": "a boolean"}
    for k, v in words.items():
        msg = msg.replace(k, v)
    return _fail(source, key, msg[:1].lower() + msg[1:].replace("`", ""))


def decode_toml(text: str | bytes, type_: type[T], source: str = "<config>") -> T:
    """Decode TOML text into ``type_``; raise ConfigError naming the file and the bad key."""
    if isinstance(text, bytes):
        try:
            text = text.decode()
        except UnicodeDecodeError as exc:
            raise ConfigError(f"{source}: not UTF-8 text: {exc}") from None
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{source}: not valid TOML: {exc}") from None
    return convert(raw, type_, source)


def convert(raw: Any, type_: type[T], source: str = "<config>") -> T:
    """Validate an already-parsed mapping into ``type_``, then check its values
    (:func:`check_values`)."""
    base, _ = _unwrap(type_)
    if typing.get_origin(base) is dict and isinstance(raw, dict):
        # A table of tables (vessel types by letter): name the entry, which msgspec's
        # `$[...]` does not.
        vt = typing.get_args(base)[1]
        return typing.cast(T, {k: _convert_one(v, vt, source, str(k)) for k, v in raw.items()})
    return _convert_one(raw, type_, source, "")


def _convert_one(raw: Any, type_: Any, source: str, prefix: str) -> Any:
    try:
        out = msgspec.convert(raw, type_, strict=True)
    except msgspec.ValidationError as exc:
        raise _validation_message(exc, source, prefix) from None
    _walk(out, type_, source, prefix, None)
    return out


def load_toml(path: str | Path, type_: type[T]) -> T:
    """Load and validate the TOML file at ``path`` into ``type_``."""
    path = Path(path)
    try:
        text = path.read_bytes()
    except FileNotFoundError:
        raise ConfigError(f"{path}: config file not found") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror or exc}") from None
    return decode_toml(text, type_, str(path))


def dump_toml(obj: Any) -> str:
    """Encode a Struct (or mapping) as TOML text."""
    return tomli_w.dumps(msgspec.to_builtins(obj))


def check_range(source: str, key: str, value: float, lo: float, hi: float,
                why: str = "") -> None:
    """Raise ConfigError if ``value`` is not a finite number in the closed interval [lo, hi]
    (for bounds that depend on another key; fixed bounds belong in the field's Check)."""
    _check_scalar(value, Check(lo, hi, why=why), source, key)


def seed_arg(text: str) -> int:
    """argparse ``type=`` of a ``--seed``: a non-negative integer up to :data:`MAX_SEED`, or
    a usage error naming the argument (not numpy's "expected non-negative integer" later)."""
    import argparse

    try:
        value = int(text, 10)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None
    if not 0 <= value <= MAX_SEED:
        raise argparse.ArgumentTypeError(f"must be in [0, {MAX_SEED}], got {value}")
    return value
