"""Configuration files: TOML, validated on load, unknown keys rejected.

Every error names the file, the line and the key, and lists what is valid, so a typo never
silently falls back to a default and nothing starts on a half-read config.
"""
from __future__ import annotations

import dataclasses
import difflib
import math
import re
import tempfile
import tomllib
from pathlib import Path
from typing import Any



def _default_config_dir() -> Path:
    """The bundled configs: `quadlink/configs/` in an installed wheel (package data), or the
    checkout's top-level `configs/` in an editable install or a source tree."""
    package = Path(__file__).resolve().parents[1]
    for candidate in (package / "configs", package.parent / "configs"):
        if (candidate / "vehicle.toml").is_file():
            return candidate
    raise RuntimeError(f"quadlink's bundled configs are missing (looked in {package / 'configs'} "
                       f"and {package.parent / 'configs'}): reinstall quadlink")


CONFIG_DIR = _default_config_dir()


class ConfigError(ValueError):
    """A configuration file or value is invalid; the message says where and how to fix it."""


def named_or_path(name_or_path, directory: Path, what: str) -> Path:
    """A .toml path (or any existing file), or NAME for directory/NAME.toml; an unknown name is
    a ConfigError listing the names there."""
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists():
        return p
    path = directory / f"{name_or_path}.toml"
    if not path.exists():
        names = sorted(q.stem for q in directory.glob("*.toml"))
        raise ConfigError(f"unknown {what} {str(name_or_path)!r}{suggest(str(name_or_path), names)} "
                          f"(a .toml path, or a name in {directory})")
    return path


def find_line(path: Path, dotted_key: str) -> int | None:
    """Best-effort line number of `dotted_key` (e.g. 'gains.position.a0') in a TOML file."""
    try:
        lines = Path(path).read_text().splitlines()
    except OSError:
        return None
    *tables, leaf = dotted_key.split(".")
    want_table = ".".join(tables)
    current = ""
    key_re = re.compile(r"^\s*([A-Za-z0-9_\-\"']+)\s*=")
    header_re = re.compile(r"^\s*\[\[?\s*([^\]]+?)\s*\]\]?")
    fallback = None
    for n, line in enumerate(lines, 1):
        h = header_re.match(line)
        if h:
            current = h.group(1).strip()
            if current == dotted_key:
                return n
            continue
        k = key_re.match(line)
        if k and k.group(1).strip("\"'") == leaf:
            if current == want_table:
                return n
            if fallback is None and (current.endswith(want_table) or not want_table):
                fallback = n
    return fallback


def where(path: Path | str | None, dotted_key: str) -> str:
    if path is None:
        return f"key '{dotted_key}'"
    line = find_line(Path(path), dotted_key)
    at = f"{path}:{line}" if line else f"{path}"
    return f"{at}: key '{dotted_key}'"


def suggest(name: str, valid) -> str:
    valid = sorted(valid)
    close = difflib.get_close_matches(name, valid, n=1)
    hint = f" (did you mean '{close[0]}'?)" if close else ""
    return f"{hint}; valid: {', '.join(valid)}"


def check_output_dir(path: Path | str, flag: str) -> Path:
    """Fail before anything starts, not mid-flight, if `path` cannot be (or become) a writable
    directory. Creates nothing."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ConfigError(f"{flag} {p}: exists and is not a directory; give a directory")
    q = p
    while not q.exists() and q != q.parent:
        q = q.parent
    if not q.is_dir():
        raise ConfigError(f"{flag} {p}: cannot create it, {q} is not a directory")
    try:  # os.access says yes to root even on /proc or a read-only mount: try a scratch file
        with tempfile.TemporaryFile(dir=q):
            pass
    except OSError as e:
        raise ConfigError(f"{flag} {p}: cannot create or write into {q} ({e.strerror}); "
                          f"give a writable directory") from None
    return p


def load_toml(path: Path | str) -> dict:
    path = Path(path)
    try:
        with path.open("rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError(f"{path}: file not found") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a directory, not a TOML file") from None
    except OSError as e:
        raise ConfigError(f"{path}: cannot read: {e.strerror}") from None
    except UnicodeDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML (not UTF-8 text: {e.reason})") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML: {e}") from None


def build_dataclass(cls, table: dict, path: Path | str | None, prefix: str, *,
                    base: Any = None):
    """Construct frozen dataclass `cls` from a TOML table, rejecting unknown keys and values
    of the wrong type. Missing keys take `base`'s values (or the class defaults)."""
    if not isinstance(table, dict):
        raise ConfigError(f"{where(path, prefix)} must be a table")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    kwargs = {}
    for key, value in table.items():
        dotted = f"{prefix}.{key}" if prefix else key
        if key not in fields:
            raise ConfigError(f"{where(path, dotted)}: unknown key{suggest(key, fields)}")
        current = getattr(base, key) if base is not None else fields[key].default
        kwargs[key] = _coerce(value, current, path, dotted)
    try:
        if base is not None:
            return dataclasses.replace(base, **kwargs)
        return cls(**kwargs)
    except (TypeError, ValueError) as e:
        # a __post_init__ check names its field: point at that key's line when the file has it
        named = [k for k in kwargs if re.search(rf"\b{re.escape(k)}\b", str(e))]
        at = f"{prefix}.{named[0]}" if named and prefix else (named[0] if named else prefix)
        raise ConfigError(f"{where(path, at)}: {e}") from None


def _coerce(value, current, path, dotted):
    if isinstance(current, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"{where(path, dotted)}: expected true or false, got {value!r}")
        return value
    if isinstance(current, float) or (isinstance(current, int) and isinstance(value, float)):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where(path, dotted)}: expected a number, got {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError(f"{where(path, dotted)}: must be finite, got {value!r}")
        return value
    if isinstance(current, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where(path, dotted)}: expected an integer, got {value!r}")
        return value
    if isinstance(current, str):
        if not isinstance(value, str):
            raise ConfigError(f"{where(path, dotted)}: expected a string, got {value!r}")
        return value
    if isinstance(current, tuple):
        if not isinstance(value, list) or len(value) != len(current):
            raise ConfigError(f"{where(path, dotted)}: expected a list of {len(current)} numbers, got {value!r}")
        out = []
        for v in value:
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ConfigError(f"{where(path, dotted)}: expected finite numbers, got {value!r}")
            out.append(float(v))
        return tuple(out)
    return value
