"""`botanybot` subcommands, one module per command group.

Each module here defines ``register(sub)``, adding its parsers to the top-level subparsers
object; a parser's ``func`` receives the parsed arguments and returns the exit status. Modules
are found by name, so adding a command group never edits a shared file.
"""

from __future__ import annotations

import importlib
import pkgutil

from station.station_file import load_station_file


def station_cfg(path) -> dict:
    """The station file's data (the simulated station's file when ``path`` is None)."""
    return load_station_file(path).data


def register_all(sub) -> None:
    for info in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        importlib.import_module(f"{__name__}.{info.name}").register(sub)
