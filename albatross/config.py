"""Typed TOML configuration, validated on load.

Config files are decoded straight into ``msgspec.Struct`` types declared with
``forbid_unknown_fields=True``: a misspelt key, a wrong type or an out-of-range
value is a ``ConfigError`` that names the file and the key, never a silent default.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any, TypeVar

import msgspec
import tomli_w

__all__ = ["ConfigError", "load_toml", "decode_toml", "dump_toml", "check_range"]

T = TypeVar("T")


class ConfigError(ValueError):
    """A configuration file or value is invalid; the message names the key."""


def decode_toml(text: str | bytes, type_: type[T], source: str = "<config>") -> T:
    """Decode TOML text into ``type_``; raise ConfigError naming the bad key."""
    if isinstance(text, bytes):
        text = text.decode()
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{source}: not valid TOML: {exc}") from exc
    return convert(raw, type_, source)


def convert(raw: Any, type_: type[T], source: str = "<config>") -> T:
    """Validate an already-parsed mapping into ``type_``."""
    try:
        return msgspec.convert(raw, type_, strict=True)
    except msgspec.ValidationError as exc:
        # msgspec names the path as ``$.section.key``; present it as a TOML key.
        msg = str(exc).replace("`$.", "`").replace("`$`", "top level")
        raise ConfigError(f"{source}: {msg}") from exc


def load_toml(path: str | Path, type_: type[T]) -> T:
    """Load and validate the TOML file at ``path`` into ``type_``."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ConfigError(f"{path}: config file not found") from None
    return decode_toml(text, type_, str(path))


def dump_toml(obj: Any) -> str:
    """Encode a Struct (or mapping) as TOML text."""
    return tomli_w.dumps(msgspec.to_builtins(obj))


def check_range(source: str, key: str, value: float, lo: float, hi: float) -> None:
    """Raise ConfigError if ``value`` lies outside the closed interval [lo, hi]."""
    if not (lo <= value <= hi):
        raise ConfigError(f"{source}: `{key}` = {value} is out of range [{lo}, {hi}]")
