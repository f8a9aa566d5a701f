"""What the package keeps on disk for later processes: its cache folder, the digests that key
what is kept, and arrays derived from a robot once (the sphere cover of its collision geoms,
the quality figures' support points, the Evaluator's collision surface: about a second of a
converter's set-up), which a later process loads instead of deriving them again.

kept(name, key, derive, sources) = derive(), a dict of numpy arrays, stored in
geometry_folder()/{name}-{digest}.npz with digest = sha256 of name, every part of key (arrays by
dtype, shape and bytes; anything else by repr) and the text of the source files that derive
it. A missing or unreadable file is derived again and written atomically.
"""

from __future__ import annotations

import hashlib
import os
import zipfile
from pathlib import Path
from typing import Callable, Iterable

import numpy as np

from .files import write_atomic_npz


def cache_folder() -> Path:
    """The package's cache folder: JAX's persistent-cache folder when one is set, else
    JAX_COMPILATION_CACHE_DIR, else $XDG_CACHE_HOME/omniretarget_jax/xla (XDG_CACHE_HOME unset
    or empty: ~/.cache). The exported solver programs go in its programs/ subfolder
    (solve.programs.cached_compile), the kept arrays in geometry/."""
    import jax
    user_cache = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(
        jax.config.jax_compilation_cache_dir
        or os.environ.get("JAX_COMPILATION_CACHE_DIR")
        or Path(user_cache) / "omniretarget_jax" / "xla"
    )


def model_digest(model) -> str:
    """Digest of every array of a mujoco.MjModel (the programs bake the kinematic tree in) but
    its mesh bounding-volume hierarchies (bvh_*: two thirds of the G1's 78 MB, derived from the
    mesh vertices and faces, which are hashed)."""
    digest = hashlib.sha256()
    for name in sorted(dir(model)):
        if name.startswith("bvh_"):
            continue
        value = getattr(model, name, None)
        if isinstance(value, np.ndarray):
            digest.update(name.encode())
            digest.update(np.ascontiguousarray(value).data)  # the bytes, not a copy of them
    return digest.hexdigest()


def geometry_folder() -> Path:
    """The kept arrays' folder: cache_folder()/geometry."""
    return cache_folder() / "geometry"


def key_digest(name: str, key: Iterable, sources: Iterable[str | os.PathLike] = ()) -> str:
    """sha256 (hex, 32 characters) of name, the parts of key and the text of the sources."""
    digest = hashlib.sha256(name.encode())
    for part in key:
        if isinstance(part, np.ndarray):
            part = np.ascontiguousarray(part)
            digest.update(f"{part.dtype.str}{part.shape}".encode())
            digest.update(part.data)
        else:
            digest.update(repr(part).encode())
    for source in sources:
        digest.update(Path(source).read_bytes())
    return digest.hexdigest()[:32]


def kept(
    name: str,
    key: Iterable,
    derive: Callable[[], dict[str, np.ndarray]],
    sources: Iterable[str | os.PathLike] = (),
    folder: str | os.PathLike | None = None,
) -> dict[str, np.ndarray]:
    """derive() (name -> array), loaded from folder (default geometry_folder()) where a run with
    the same name, key and sources kept it, else derived and kept there."""
    path = Path(folder or geometry_folder()) / f"{name}-{key_digest(name, key, sources)}.npz"
    if path.is_file():
        try:
            with np.load(path, allow_pickle=False) as stored:
                return {field: stored[field] for field in stored.files}
        except (OSError, ValueError, EOFError, zipfile.BadZipFile):  # a broken file is derived again
            pass
    arrays = {field: np.asarray(value) for field, value in derive().items()}
    try:
        write_atomic_npz(path, **arrays)
    except OSError:  # a read-only cache: the arrays are derived in every process
        pass
    return arrays
