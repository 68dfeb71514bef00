"""Every compiled kernel of the service releases the GIL: a compose in one thread leaves the
event loop, ``/health`` and a second compose running (``QSTORE_COMPOSE_WORKERS``)."""

from __future__ import annotations

import importlib
import pkgutil

from numba.core.registry import CPUDispatcher

import app

COMPOSE_PATH = ("app.core.graph_kernels", "app.core.graph_stochastic_kernels", "app.solvers.exact",
                "app.solvers.common", "app.solvers.nonzero_discount", "app.solvers.policy_table",
                "app.solvers.gpi")
"""Modules with a compose's kernels (the builds, the solvers): the walk has to find kernels
in each, or it looks in the wrong place."""


def kernels() -> dict[str, CPUDispatcher]:
    found: dict[str, CPUDispatcher] = {}
    for info in pkgutil.walk_packages(app.__path__, "app."):
        if info.name.startswith("qstore_lab"):
            continue  # benches and reproductions: no request runs them
        try:
            module = importlib.import_module(info.name)
        except ImportError:  # an optional extra that is not installed
            continue
        for name, obj in vars(module).items():
            if isinstance(obj, CPUDispatcher) and obj.py_func.__module__ == module.__name__:
                found[f"{module.__name__}.{name}"] = obj
    return found


def test_every_kernel_is_compiled_nogil() -> None:
    found = kernels()
    for module in COMPOSE_PATH:
        assert any(k.startswith(module + ".") for k in found), module
    held = sorted(k for k, d in found.items() if not d.targetoptions.get("nogil"))
    assert held == [], f"kernels that would hold the GIL: {held}"
