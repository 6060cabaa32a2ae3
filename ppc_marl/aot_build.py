"""Build the kernels a first step calls, ahead of time (see :mod:`ppc_marl.core.aot`).

``python -m ppc_marl.aot_build FOLDER`` runs a first PPC-driven ParallelEnv episode start
and step, and a first batched start and step, with numba's JIT, recording the argument
types of every kernel call made from Python (:func:`ppc_marl.core.aot.choose`). It then
compiles one thin entry per kernel and signature with ``numba.pycc`` into the extension
module ``FOLDER/_aot*.so`` and writes the manifest ``FOLDER/_aot.json``, and finally
checks that the module loads and covers every recorded call. It exits non-zero (and
leaves no module behind) when any of that fails.

The install runs it on the installed sources (``setup.py``); a development checkout can
run it on its own package directory: ``python -m ppc_marl.aot_build ppc_marl`` (any later
edit of a source file makes the build unused, as the source hash no longer matches).
"""

from __future__ import annotations

import inspect
import json
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numba
import numpy as np

from .core import aot
from .core.jit import source_hash

__all__ = ["build", "record_first_steps"]


def record_first_steps() -> list[tuple[object, tuple]]:
    """Each (kernel, argument types) that the first steps call from Python, once each.

    The first ParallelEnv step with PPC acting and the first batched step (compiled by the
    JIT on the way).
    """
    import ppc_marl

    with aot.recording() as calls:  # the JIT for every call: it gives the signatures
        env = ppc_marl.parallel_env("default")
        obs, _ = env.reset(seed=0)
        env.step(ppc_marl.PPCPolicy(env).act(obs))
        # fewer copies than the parallel threshold: the serial step, as the batched env
        # calls it while its parallel kernel is not compiled yet
        venv = ppc_marl.FormationBatchEnv("default", n_copies=2, seed=0)
        venv.reset()
        venv.step(np.zeros((venv.num_envs, 6), np.float32))
    return list(dict.fromkeys(calls))  # once each, in order


def _entries_source(calls) -> tuple[str, list]:
    """A module of thin entry functions, one per recorded call, and its export list."""
    lines, exports = [], []
    for k, (kernel, types) in enumerate(calls):
        fn = kernel.py_func
        params = ", ".join(inspect.signature(fn).parameters)
        lines += [
            f"from {fn.__module__} import {fn.__name__} as _k{k}",
            f"def entry_{k}({params}):",
            f"    return _k{k}({params})",
            "",
        ]
        exports.append((f"{fn.__name__}_{k}", f"entry_{k}", kernel, types))
    return "\n".join(lines), exports


def build(folder: str | Path) -> dict:
    """Build ``_aot*.so`` and ``_aot.json`` into ``folder``; returns the manifest."""
    with warnings.catch_warnings():  # pending deprecation: see docs/aot/README.md
        warnings.simplefilter("ignore", numba.NumbaPendingDeprecationWarning)
        from numba.pycc import CC

    folder = Path(folder).resolve()
    calls = record_first_steps()
    source, exports = _entries_source(calls)
    with tempfile.TemporaryDirectory(prefix="ppc_marl_aot_") as tmp:
        (Path(tmp) / "ppc_marl_aot_entries.py").write_text(source)
        sys.path.insert(0, tmp)
        try:
            import ppc_marl_aot_entries as entries
        finally:
            sys.path.remove(tmp)
        cc = CC(aot.MODULE)
        cc.output_dir = str(folder)
        cc.target_cpu = "host"  # as the JIT compiles: the same instructions, bit for bit
        cc.verbose = False
        kernels: dict[str, list] = {}
        for export, entry, kernel, types in exports:
            signature = kernel.overloads[types].signature
            cc.export(export, signature)(getattr(entries, entry))
            sig = aot.signature_text(types)
            kernels.setdefault(kernel.py_func.__name__, []).append([sig, export])
        cc.compile()
    manifest = {
        "source_hash": source_hash(),
        "numba": numba.__version__,
        "numpy": np.__version__,
        "cpu": aot.host_cpu(),
        "kernels": kernels,
    }
    (folder / aot.MANIFEST).write_text(json.dumps(manifest, indent=1))
    return manifest


def _check(folder: Path, manifest: dict) -> None:
    aot.use(folder)
    try:
        table = aot.exports()
        missing = sorted(set(manifest["kernels"]) - set(table))
        if missing or not table:
            raise RuntimeError(f"the built module does not load or lacks {missing}")
    finally:
        aot.use(None)


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        print("usage: python -m ppc_marl.aot_build FOLDER", file=sys.stderr)
        return 2
    folder = Path(args[0]).resolve()
    t0 = time.perf_counter()
    try:
        imported = Path(aot.__file__).resolve().parents[1]
        if (folder / "__init__.py").exists() and folder != imported:
            raise RuntimeError(f"building into the package {folder} but importing {imported}")
        manifest = build(folder)
        _check(folder, manifest)
    except Exception as exc:
        for path in folder.glob(f"{aot.MODULE}*"):
            path.unlink()
        print(f"ppc_marl: ahead-of-time build failed ({exc!r})", file=sys.stderr)
        return 1
    n = sum(len(v) for v in manifest["kernels"].values())
    print(f"ppc_marl: {n} kernels compiled ahead of time in {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
