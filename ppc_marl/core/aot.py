"""Kernels compiled ahead of time at install, so that a first step needs no JIT.

numba's JIT compiles the kernels of a first ParallelEnv step and of a first batched
step in about 17 s and 22 s on a 2-core machine (LLVM alone takes 6 s and 12 s of it).
So the install's build step (``setup.py``, running :mod:`ppc_marl.aot_build`)
compiles those kernels with numba's ahead-of-time compiler ``numba.pycc`` into an
extension module ``ppc_marl/_aot*.so``, for exactly the argument types that those first
steps pass, and writes a manifest ``ppc_marl/_aot.json`` beside it.

At run time :func:`choose` hands a caller the compiled build of a kernel when all of
these hold, and the JIT dispatcher otherwise:

* the manifest's source hash equals :func:`ppc_marl.core.jit.source_hash` (the same
  sources), its numba version is the running one (the same code generator: the builds
  then agree with the JIT bit for bit), its numpy has the running major version and
  its CPU (name and features) is this one (the builds use the host's instructions);
* the extension module imports;
* the types of the caller's arguments (``numba.typeof``) equal an exported signature.
  An ahead-of-time function does no type checks of its own (a wrong layout would read
  the wrong memory), so callers type their arguments once per set of records they own
  and keep the function they got.

``PPC_MARL_AOT=0`` turns the compiled builds off (the JIT kernels only). Nothing else
depends on them: the JIT dispatchers stay the reference, and every compiled build is a
thin entry calling the package's own kernel (its options included). numba's pycc cannot
link the parallel kernel (``numba_parallel_for``); the batched env steps with the serial
build until a helper process has the JIT parallel kernel in the cache
(:func:`load_cached`, :mod:`ppc_marl.environments.engine`).
"""

from __future__ import annotations

import contextlib
import importlib.machinery
import importlib.util
import json
import os
from pathlib import Path

import numba
import numpy as np

from .jit import load_from_disk_cache, source_hash

__all__ = [
    "MANIFEST",
    "MODULE",
    "call",
    "choose",
    "exports",
    "host_cpu",
    "layout_key",
    "load_cached",
    "recording",
    "signature_text",
    "types_of",
    "use",
]

#: File names of the manifest and the extension module (in the package's directory).
MANIFEST = "_aot.json"
MODULE = "_aot"

_table: dict | None = None  # kernel name -> [(signature, compiled function)]
_folder: Path | None = None  # None: the package's directory
_record: list | None = None  # the build's list of (kernel, argument types) seen by choose


def types_of(args) -> tuple:
    """Numba's types of a call's arguments (what its dispatcher would compile for)."""
    return tuple(numba.typeof(a) for a in args)


def signature_text(types) -> str:
    """Argument types as the manifest writes them."""
    return "(" + ", ".join(str(t) for t in types) + ")"


def layout_key(a: np.ndarray) -> tuple:
    """What numba's type of an array depends on: dtype, dimensions, layout, flags."""
    f = a.flags
    return (a.dtype, a.ndim, f.c_contiguous, f.f_contiguous, f.writeable, f.aligned)


def host_cpu() -> str:
    """The CPU the builds are for (``target_cpu="host"``, as the JIT): its name and features.

    A module built on another CPU could use instructions this one lacks.
    """
    import llvmlite.binding as llvm

    return f"{llvm.get_host_cpu_name()} {llvm.get_host_cpu_features().flatten()}"


def _load(folder: Path) -> dict:
    if os.environ.get("PPC_MARL_AOT", "1") == "0":
        return {}
    try:
        man = json.loads((folder / MANIFEST).read_text())
    except (OSError, ValueError):
        return {}
    # the same numba generates the same code (bit for bit the JIT's); numpy only lends the
    # C API of the argument unboxing, stable within a major version
    numpy_major = str(man.get("numpy", "")).split(".")[0]
    if (
        man.get("source_hash") != source_hash()
        or man.get("numba") != numba.__version__
        or numpy_major != np.__version__.split(".")[0]
        or man.get("cpu") != host_cpu()
    ):
        return {}
    suffix = importlib.machinery.EXTENSION_SUFFIXES[0]
    path = folder / f"{MODULE}{suffix}"
    spec = importlib.util.spec_from_file_location(f"ppc_marl_aot_{id(folder)}.{MODULE}", path)
    if spec is None or not path.exists():
        return {}
    try:
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        return {
            name: [(sig, getattr(mod, export)) for sig, export in entries]
            for name, entries in man["kernels"].items()
        }
    except (ImportError, AttributeError, KeyError, TypeError, ValueError):
        return {}


def exports() -> dict:
    """Kernel name -> list of (signature, compiled function) of the usable builds.

    Empty when there are none, or they do not match the running sources and versions.
    """
    global _table
    if _table is None:
        _table = _load(_folder or Path(__file__).resolve().parents[1])
    return _table


def use(folder: str | Path | None) -> None:
    """Load the builds from ``folder`` instead of the package's directory (None: back to it).

    For tests and the build's own checks; callers that already chose keep theirs.
    """
    global _table, _folder
    _folder = None if folder is None else Path(folder)
    _table = None


def choose(kernel, args):
    """The compiled build of ``kernel`` for the types of ``args``, or ``kernel`` itself.

    ``kernel`` is a package kernel; it is returned itself where there is no build. Type the
    arguments once and keep the result: typing them costs what numba's dispatcher spends on
    every call.
    """
    if _record is not None:
        _record.append((kernel, types_of(args)))
    builds = exports().get(kernel.py_func.__name__)
    if builds:
        sig = signature_text(types_of(args))
        for exported, fn in builds:
            if exported == sig:
                return fn
    return kernel


def call(kernel, *args):
    """``kernel(*args)`` through :func:`choose`, typed on this call.

    For rare calls (a formation draw) whose caller keeps no records between calls.
    """
    return choose(kernel, args)(*args)


@contextlib.contextmanager
def recording():
    """Record the signatures :func:`choose` is asked for (the build's source of signatures).

    Within: every :func:`choose` returns the JIT dispatcher (compiled on the way) and
    appends (kernel, argument types) to the yielded list.
    """
    global _record, _table
    _record, _table = [], {}
    try:
        yield _record
    finally:
        _record = None
        use(None)


def load_cached(dispatcher, args) -> bool:
    """Whether ``dispatcher`` has machine code for the types of ``args`` without compiling.

    Already in this process, or loaded now from its on-disk cache
    (:func:`ppc_marl.core.jit.load_from_disk_cache`).
    """
    return load_from_disk_cache(dispatcher, types_of(args))
