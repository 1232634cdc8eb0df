"""Traced programs kept on disk between runs of the command line.

JAX's persistent compilation cache stores compiled executables, but it is keyed by the lowered
program, so every run still traces and lowers each function before it can look the executable up;
for `jaximpact fit` and `jaximpact paper` tracing costs more than the rest of a cached run. A
`StoredProgram` is `jax.jit(fn)` that, when a store directory has been set (only the command line
sets one, `set_store`), also keeps the traced program itself on disk, serialized with `jax.export`,
and in a later run loads it instead of tracing again; its compilation then hits JAX's cache.

A stored program is looked up by the function's name, the shapes and dtypes of its arguments, its
static arguments, the versions of jax, jaxlib, diffrax and equinox, and a digest of this package's
source files: any edit to the library invalidates every stored program. Anything that goes wrong on
the way (no `flatbuffers` for serialization, an unreadable or stale file, a function `jax.export`
cannot serialize) falls back to plain `jax.jit`: the store only ever saves time.
"""

import functools
import hashlib
import importlib.metadata
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import numpy as np

_STORE: Path | None = None


def set_store(path: str | os.PathLike | None) -> None:
    """Keep traced programs under `path` from now on (`None`: stop). Called by the command line."""
    global _STORE
    _STORE = None if path is None else Path(path)


def store() -> Path | None:
    """The directory of stored programs, or `None` when none is set."""
    return _STORE


@functools.cache
def _environment_digest() -> str:
    h = hashlib.sha256()
    for dist in ("jax", "jaxlib", "diffrax", "equinox", "optimistix"):
        try:
            h.update(f"{dist}={importlib.metadata.version(dist)};".encode())
        except importlib.metadata.PackageNotFoundError:
            h.update(f"{dist}=?;".encode())
    package = Path(__file__).resolve().parent
    for source in sorted(package.glob("*.py")):
        h.update(source.name.encode())
        h.update(source.read_bytes())
    return h.hexdigest()


def _signature(args: tuple, static: dict) -> str:
    leaves, treedef = jax.tree_util.tree_flatten(args)
    # The default float (float64 with x64 on) decides the traced program as much as the shapes do.
    x64 = str(jax.dtypes.canonicalize_dtype(np.float64))
    parts = [str(treedef), repr(sorted(static.items())), x64]
    for x in leaves:
        # Arrays carry their own shape and dtype; converting them would cost a dispatch per call.
        a = x if hasattr(x, "dtype") and hasattr(x, "shape") else np.asarray(x)
        parts.append(f"{a.dtype}{tuple(a.shape)}")
    return "|".join(parts)


class StoredProgram:
    """`jax.jit(fn, static_argnames=...)`, whose traced program is kept in the store when one is set.

    Static arguments are passed by keyword. Without a store this is exactly the jitted function.
    """

    def __init__(self, fn: Callable, name: str, static_argnames: tuple[str, ...] = ()):
        self.name = name
        self.jitted = jax.jit(fn, static_argnames=static_argnames)
        self._loaded: dict[str, Callable] = {}

    def __call__(self, *args, **static) -> Any:
        directory = _STORE
        if directory is None:
            return self.jitted(*args, **static)
        key = hashlib.sha256(
            (_environment_digest() + self.name + _signature(args, static)).encode()
        ).hexdigest()[:32]
        call = self._loaded.get(key)
        if call is None:
            call = self._load_or_export(directory / f"{self.name}-{key}.jaxexport", args, static)
            self._loaded[key] = call
        return call(*args)

    def _load_or_export(self, path: Path, args: tuple, static: dict) -> Callable:
        try:
            from jax import export

            try:
                exported = export.deserialize(bytearray(path.read_bytes()))
            except FileNotFoundError:
                exported = export.export(self.jitted)(*args, **static)
                _write_atomically(path, exported.serialize())
            return jax.jit(exported.call)
        except Exception:  # the store is an optimisation: any failure means tracing as usual
            return functools.partial(self.jitted, **static)


def _write_atomically(path: Path, data: bytes | bytearray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-", suffix=path.suffix)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise
