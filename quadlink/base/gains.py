"""Controller construction from configs/controllers.toml: the one place the companion and the
offline simulation get a configured controller from."""
from __future__ import annotations

import dataclasses
import functools
from pathlib import Path

import controllers
from controllers.common import SWITCHES
from controllers.params import ModelParams

from quadlink.base.config import CONFIG_DIR, ConfigError, build_dataclass, load_toml, named_or_path, suggest, where

GAINS_FILE = CONFIG_DIR / "controllers.toml"
GAINS_DIR = CONFIG_DIR / "gains"  # named gains files (--gains NAME): only what differs from GAINS_FILE


def controller_names() -> tuple[str, ...]:
    return tuple(controllers.REGISTRY)


def load_gains(name: str, path: Path | str | None = None, *, switch: str | None = None):
    if name not in controllers.REGISTRY:
        raise ConfigError(f"unknown controller {name!r}{suggest(name, controllers.REGISTRY)}")
    path = named_or_path(path, GAINS_DIR, "gains file") if path else GAINS_FILE
    try:
        st = Path(path).stat()
    except FileNotFoundError:
        raise ConfigError(f"{path}: file not found") from None
    tables = _gains_file(path, st.st_mtime_ns, st.st_size)
    _, gains_cls = controllers.REGISTRY[name]
    gains = tables[name] if name in tables else build_dataclass(gains_cls, {}, path, name)
    if switch is not None:
        if switch not in SWITCHES:
            raise ConfigError(f"unknown switch {switch!r}; valid: {', '.join(SWITCHES)}")
        if not any(f.name == "switch" for f in dataclasses.fields(gains_cls)):
            raise ConfigError(f"controller {name!r} has no sliding-mode switch; --switch applies to absmc and absmc-ext")
        gains = dataclasses.replace(gains, switch=switch)
    return gains


@functools.lru_cache(maxsize=16)
def _gains_file(path, mtime_ns: int, size: int) -> dict:
    """The gains of every table of a gains file, read and checked once per version of the
    file (a sweep builds five controllers a flight: parsing the TOML each time cost more
    than the rest of a flight's set-up)."""
    data = load_toml(path)
    for k in data:
        if k not in controllers.REGISTRY:
            raise ConfigError(f"{where(path, k)}: unknown controller table{suggest(k, controllers.REGISTRY)}")
    # the whole file, not only the table flown: no half-read config
    return {other: build_dataclass(controllers.REGISTRY[other][1], table, path, other)
            for other, table in data.items()}


def build_controller(name: str, model: ModelParams, *, switch: str | None = None,
                     path: Path | str | None = None, entry: bool = True):
    """`entry=False`: for the offline engine, which flies the law's arrays itself (the law's
    own compiled entry is then loaded only if update() is called)."""
    cls, _ = controllers.REGISTRY.get(name, (None, None))
    gains = load_gains(name, path, switch=switch)
    return cls(model, gains, entry=entry)
