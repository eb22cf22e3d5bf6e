"""The camera family: the `Camera` interface, the shared streaming base with its stall watchdog, and
the backends, found lazily by name so importing the package loads no SDK."""

from __future__ import annotations

import importlib
from typing import Any

from agent.errors import ConfigError

# name -> "module:Class"; the simulated camera lives in the harness and comes with its robot backend.
BACKENDS: dict[str, str] = {
    "realsense": "agent.camera.realsense:RealSenseCamera",
    "replay": "agent.camera.replay:ReplayCamera",
}


def camera_class(name: str) -> Any:
    """The backend class registered under `name`; `ConfigError` naming the choices if there is none."""
    try:
        target = BACKENDS[name]
    except KeyError as err:
        raise ConfigError(f"camera backend {name!r}: expected one of {sorted(BACKENDS)}") from err
    module_name, class_name = target.split(":")
    return getattr(importlib.import_module(module_name), class_name)
