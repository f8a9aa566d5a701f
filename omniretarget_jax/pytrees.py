"""Dataclasses that JAX takes as pytrees, defined without importing JAX.

Host worker processes build these (solve.problem's ClipProblem, scene.sdf's SdfGrid, ...) and
never run JAX: importing it would cost every worker pool its start-up (about a second of a
GPU host's CPU, before the first clip is prepared). pytree_dataclass registers a class with
jax.tree_util.register_dataclass at once where JAX is imported, else as soon as JAX is: an
import hook (_AfterJax) runs the registrations right after the jax package has been executed.
"""

from __future__ import annotations

import importlib.abc
import sys
import threading

_lock = threading.Lock()
_waiting: list[type] = []  # classes defined before JAX was imported, registered when it is


def pytree_dataclass(cls: type) -> type:
    """cls (a dataclass) as a JAX pytree: its fields with metadata {"static": True} are static
    (part of the tree's structure), the others its children (jax.tree_util.register_dataclass)."""
    with _lock:
        if "jax" not in sys.modules:
            _waiting.append(cls)
            if not any(isinstance(finder, _AfterJax) for finder in sys.meta_path):
                sys.meta_path.insert(0, _AfterJax())
            return cls
    import jax  # imported, or being imported in another thread: this waits for it

    jax.tree_util.register_dataclass(cls)
    return cls


def _register_waiting(jax) -> None:
    """Register every waiting class with `jax` (the package, executed) and remove the hook."""
    with _lock:
        waiting = list(_waiting)
        _waiting.clear()
        sys.meta_path[:] = [finder for finder in sys.meta_path if not isinstance(finder, _AfterJax)]
    for cls in waiting:
        jax.tree_util.register_dataclass(cls)


class _AfterJax(importlib.abc.MetaPathFinder):
    """Finds nothing itself: hands on the spec that the other finders give the jax package,
    its loader's exec_module followed by _register_waiting."""

    def find_spec(self, name, path=None, target=None):
        if name != "jax":
            return None
        for finder in sys.meta_path:
            if finder is self or not hasattr(finder, "find_spec"):
                continue
            spec = finder.find_spec(name, path, target)
            if spec is not None:
                break
        else:
            return None
        execute = spec.loader.exec_module

        def exec_module(module) -> None:
            execute(module)
            _register_waiting(module)

        spec.loader.exec_module = exec_module  # this spec's own loader
        return spec
