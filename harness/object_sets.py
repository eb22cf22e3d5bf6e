"""Object set files: a list of objects kept in a file, named as `set:PATH` wherever a command takes a
list of object names (`owmm experiment reproduce --train-objects / --test-objects`).

A set file is TOML:

    # The shared PartNet-Mobility development set's usable joints.
    objects = ["partnet:CabinetTall/46197:link_0", "partnet:Fridge/12248:link_1", "A1", "gen:D:1001"]
    partnet_root = "../../../../shared/assets/partnet-mobility"   # optional

Each entry is any name `harness.catalogue.get_object` resolves. A `partnet:` entry with a relative
folder is read under `partnet_root` (relative to the set file's own folder; default that folder), or
under `$OWMM_PARTNET_DIR` when it is set, so one set file serves the shared five objects and a user's
copy of the full dataset alike. Expanded names are what the runs are named by. Anything else in the
file, an empty list or a set inside a set is a `ConfigError`.
"""

from __future__ import annotations

import os
import tomllib
from collections.abc import Sequence
from pathlib import Path

from agent.errors import ConfigError
from harness.catalogue import PARTNET_PREFIX

SET_PREFIX = "set:"
PARTNET_DIR_ENV = "OWMM_PARTNET_DIR"
_KEYS = frozenset({"objects", "partnet_root"})


def expand_object_names(names: Sequence[str]) -> tuple[str, ...]:
    """`names` with every `set:PATH` replaced by the objects its file lists, in order."""
    expanded: list[str] = []
    for name in names:
        if name.startswith(SET_PREFIX):
            expanded.extend(read_object_set(Path(name[len(SET_PREFIX) :])))
        else:
            expanded.append(name)
    return tuple(expanded)


def read_object_set(path: Path) -> tuple[str, ...]:
    """The object names the set file `path` lists, PartNet folders made absolute."""
    try:
        table = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as err:
        raise ConfigError(f"object set {path}: cannot read it: {err}") from err
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise ConfigError(f"object set {path}: not TOML: {err}") from err
    unknown = sorted(set(table) - _KEYS)
    if unknown:
        raise ConfigError(f"object set {path}: unknown key {unknown[0]!r}; expected {sorted(_KEYS)}")
    objects = table.get("objects")
    if not isinstance(objects, list) or not objects or not all(isinstance(o, str) and o for o in objects):
        raise ConfigError(f"object set {path}: `objects` must be a non-empty list of object names")
    root_text = table.get("partnet_root", ".")
    if not isinstance(root_text, str):
        raise ConfigError(f"object set {path}: `partnet_root` must be a path")
    env = os.environ.get(PARTNET_DIR_ENV)
    root = Path(env) if env else (path.parent / root_text)
    names: list[str] = []
    for name in objects:
        if name.startswith(SET_PREFIX):
            raise ConfigError(f"object set {path}: {name!r}: a set cannot name another set")
        names.append(_rooted(name, root))
    return tuple(names)


def _rooted(name: str, root: Path) -> str:
    """A `partnet:` name with its relative folder put under `root` (absolute); any other name as it is."""
    if not name.startswith(PARTNET_PREFIX):
        return name
    folder, colon, link = name[len(PARTNET_PREFIX) :].partition(":")
    if Path(folder).is_absolute():
        return name
    return f"{PARTNET_PREFIX}{(root / folder).resolve()}{colon}{link}"
