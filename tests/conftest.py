"""Shared test fixtures: a hermetic compiled-program cache, the shipped G1 profile and its
retargeter built once per session, the small test humanoid's (small_robot.py) profile and
retargeters built once per session, and paths to ../shared/data (skipped when absent).

The suite never reads or writes the user's cache (omniretarget_jax/ in $XDG_CACHE_HOME or
~/.cache): every run starts with an empty cache in a temporary folder of its own, as a fresh
machine does, and removes it at the end. Within the run the cache is shared, also by the CLI subprocesses the tests start
(JAX_COMPILATION_CACHE_DIR is inherited), so a program compiled once is loaded from disk later.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import json
import os
import resource
import shutil
import tempfile
from pathlib import Path

import pytest

SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
_CACHE_ENV = "JAX_COMPILATION_CACHE_DIR"


def pytest_configure(config):
    """Point JAX's persistent cache (and the solver's exported programs under it) at a new
    temporary folder before anything compiles. The run's worker processes (pytest-xdist: two,
    one test file each at a time) inherit the folder from the first process and share it."""
    worker = hasattr(config, "workerinput")
    if worker:
        directory = os.environ[_CACHE_ENV]
    else:
        # two malloc arenas in the worker processes (inherited) instead of one per thread: XLA
        # compiles on many threads, and each arena keeps what it freed
        os.environ.setdefault("MALLOC_ARENA_MAX", "2")
        directory = tempfile.mkdtemp(prefix="omniretarget-jax-tests-cache-")
        config._omniretarget_cache = (directory, os.environ.get(_CACHE_ENV))
        os.environ[_CACHE_ENV] = directory
    import jax

    from omniretarget_jax.solve.programs import enable_compilation_cache

    enable_compilation_cache(directory)
    jax.monitoring.register_event_duration_secs_listener(_count_compile)


def pytest_unconfigure(config):
    directory, previous = getattr(config, "_omniretarget_cache", (None, None))
    if directory is None:  # a worker process: the first process removes the folder
        return
    shutil.rmtree(directory, ignore_errors=True)
    if previous is None:
        os.environ.pop(_CACHE_ENV, None)
    else:
        os.environ[_CACHE_ENV] = previous


_COMPILE_EVENTS = ("/jax/core/compile/jaxpr_trace_duration", "/jax/core/compile/jaxpr_to_mlir_module_duration",
                   "/jax/core/compile/backend_compile_duration")  # fmt: skip
_compile_seconds: dict[str, list[float]] = {}  # test id -> [seconds tracing, lowering and compiling, programs]
_current_test = ["(collection)"]


def _count_compile(event: str, seconds: float, **_) -> None:
    if event in _COMPILE_EVENTS:
        entry = _compile_seconds.setdefault(_current_test[0], [0.0, 0])
        entry[0] += seconds
        entry[1] += event == _COMPILE_EVENTS[-1]


_peaks: dict[str, float] = {}  # test id -> its process's peak resident memory (MB), when the test raised it


def _peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    """Charge JAX's tracing and compiling to the running test, and a new peak of the process's
    resident memory (for the summary below)."""
    _current_test[0] = item.nodeid
    before = _peak_mb()
    yield
    if _peak_mb() > before + 50:
        _peaks[item.nodeid] = _peak_mb()
    _current_test[0] = "(between tests)"


def pytest_sessionfinish(session):
    """A worker process hands its compile times and peaks to the first process (pytest-xdist)."""
    if hasattr(session.config, "workeroutput"):
        session.config.workeroutput["compile_seconds"] = json.dumps(_compile_seconds)
        session.config.workeroutput["peaks"] = json.dumps(_peaks)


@pytest.hookimpl(optionalhook=True)
def pytest_testnodedown(node, error):
    """The first process gathers the workers' compile times and peaks (pytest-xdist)."""
    output = getattr(node, "workeroutput", {})
    _compile_seconds.update(json.loads(output.get("compile_seconds", "{}")))
    _peaks.update(json.loads(output.get("peaks", "{}")))


def pytest_terminal_summary(terminalreporter):
    """The tests that spent most time tracing and compiling JAX programs (module fixtures are
    charged to the first test that uses them)."""
    if not _compile_seconds:
        return
    total = sum(s for s, _ in _compile_seconds.values())
    programs = sum(n for _, n in _compile_seconds.values())
    terminalreporter.write_sep("=", f"JAX compile time: {total:.0f} s for {programs} programs; the 15 largest")
    for test, (seconds, count) in sorted(_compile_seconds.items(), key=lambda kv: -kv[1][0])[:15]:
        terminalreporter.write_line(f"{seconds:8.1f} s {count:5d} programs  {test}")
    if _peaks:
        terminalreporter.write_sep("=", "peak resident memory of a test process: the 8 tests that raised it highest")
        for test, peak in sorted(_peaks.items(), key=lambda kv: -kv[1])[:8]:
            terminalreporter.write_line(f"{peak:8.0f} MB  {test}")


HEAVY_COMPILE_SECONDS = 2.0  # a test that traced and compiled this long drops JAX's caches after it


@pytest.fixture(autouse=True, scope="module")
def _release_module_memory():
    """After each module: drop JAX's caches of what the module compiled and collect (see below)."""
    yield
    import jax

    jax.clear_caches()
    gc.collect()
    _malloc_trim()


@pytest.fixture(autouse=True)
def _release_memory(request):
    """After each test: hand the heap back to the system (glibc's malloc_trim), and after a test
    that compiled a solver, drop JAX's caches first. JAX keeps the traced and lowered form of
    every program it compiled (about 0.7 GB for a G1 solver) in its caches for the life of the
    process, and compiling leaves as much again in freed but retained heap: without this the
    pytest process grew to 14 GB. Compiled solvers live on in their retargeters (the session's
    among them); only jitted helpers are traced again, from the on-disk cache."""
    yield
    import jax

    if _compile_seconds.get(request.node.nodeid, (0.0, 0))[0] > HEAVY_COMPILE_SECONDS:
        jax.clear_caches()
        gc.collect()
    _malloc_trim()


def _malloc_trim() -> None:
    try:
        ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):  # not glibc: nothing to trim
        pass


def shared_path(*parts: str) -> Path:
    """Path under ../shared/data, or skip the test when it is absent."""
    path = SHARED_DATA.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"shared data not present: {path}")
    return path


@pytest.fixture
def g1_urdf_path() -> Path:
    return shared_path("robots", "unitree_g1_urdf", "g1_29dof.urdf")


@pytest.fixture(scope="session")
def g1_profile():
    """The shipped G1 profile (its default source, SMPL-X), a RobotProfile loaded once per
    session (tests change it with dataclasses.replace or with_retargeting, not in place)."""
    from omniretarget_jax.robot import load_robot_config

    return load_robot_config()


@pytest.fixture(scope="session")
def g1_retargeter():
    """The shipped G1 retargeter with its default settings (hard constraints, flat ground),
    built once per session and shared (robot_tracking.retargeter's, so the modules that use
    that helper share it too): its compiled solvers are kept between modules. Tests must not
    change it."""
    from robot_tracking import G1_PROFILE, retargeter

    return retargeter(G1_PROFILE)


@pytest.fixture(scope="session")
def small_profile(tmp_path_factory):
    """The small test humanoid's profile (small_robot.py), a RobotProfile loaded once per
    session (tests change it with dataclasses.replace or with_retargeting, not in place)."""
    from small_robot import small_profile

    return small_profile(tmp_path_factory.mktemp("small_robot"))


def _small_retargeter(profile, resolver: str):
    from omniretarget_jax.retargeter import from_profile
    from omniretarget_jax.robot import with_retargeting

    return from_profile(with_retargeting(profile, penetration_resolver=resolver))


@pytest.fixture(scope="session")
def small_retargeter(small_profile):
    """The small test humanoid's retargeter with hard constraints on flat ground, built once per
    session and shared. Tests must not change it."""
    return _small_retargeter(small_profile, "hard_constraint")


@pytest.fixture(scope="session")
def small_unconstrained(small_profile):
    """The small test humanoid's retargeter without constraints (penetration_resolver "none":
    its merit is the energy alone), built once per session and shared. Tests must not change it."""
    return _small_retargeter(small_profile, "none")
