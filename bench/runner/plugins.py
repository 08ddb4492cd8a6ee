"""Plugins: backends registered outside the package, loaded in every process that runs.

Test doubles and experimental backends registered with ``solvers.register`` exist only in
the process that registered them. Name the modules that register them in the environment
variable ``CABLEBENCH_PLUGINS`` (comma-separated; "pkg.mod" imports the module, "pkg.mod:fn"
also calls ``fn()``): the sweep's process and every worker process (serial, processes and
Dask) load them before their first run (``load_plugins``).
"""
from __future__ import annotations

import os

PLUGINS_ENV = "CABLEBENCH_PLUGINS"


def load_plugins(spec: str | None = None) -> list[str]:
    """Import the plugin modules named in ``CABLEBENCH_PLUGINS`` (or ``spec``): "pkg.mod"
    imports a module (which registers its backends on import), "pkg.mod:fn" also calls
    ``fn()`` (every time: it should register with ``replace=True``). Returns the entries."""
    import importlib

    text = os.environ.get(PLUGINS_ENV, "") if spec is None else spec
    loaded = []
    for entry in (e.strip() for e in text.split(",")):
        if not entry:
            continue
        module, _, fn = entry.partition(":")
        try:
            mod = importlib.import_module(module)
            if fn:
                getattr(mod, fn)()
        except Exception as exc:
            raise RuntimeError(f"{PLUGINS_ENV}: cannot load {entry!r}: {type(exc).__name__}: {exc}") from exc
        loaded.append(entry)
    return loaded
