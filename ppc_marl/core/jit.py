"""The one way the package compiles: :func:`kernel`, and the first-run compile notice.

Every compiled function is ``numba.njit`` with

* ``cache=True``: compiled once per machine, loaded from disk afterwards;
* ``error_model="numpy"``: a division by zero gives ``inf`` or ``nan`` instead of raising
  ``ZeroDivisionError`` from inside a kernel (a diverging state is then detected and
  ends that copy's episode, see :mod:`ppc_marl.sim.monitor`);
* ``nogil=True``;
* for ``kernel(internal=True)`` (reached only from other kernels): no Python wrapper
  and no reference counting (see :func:`kernel`).

``kernel(inline=True)`` marks a *template*: a function taking another kernel as an
argument (a controller's law). numba inlines it into each caller, where the law is a
static call, so the callers stay cacheable (a kernel passed as a value would not be).

**Where the cache lives.** numba's on-disk cache does not notice a change in *another*
file that a cached kernel calls or whose constants it baked in: it would load stale
machine code. So the package keeps its kernels in a cache directory of its own, keyed
by a hash of every source file of the package: ``$PPC_MARL_CACHE_DIR``, else
``$NUMBA_CACHE_DIR/ppc_marl``, else ``~/.cache/ppc_marl`` (``$XDG_CACHE_HOME``), each
with one subdirectory per source hash. Any edit starts a fresh cache; identical sources
share one. Only the package's kernels go there (numba's global setting is untouched).

The first time a process compiles one of the package's kernels (an empty cache, or
sources that changed), one line goes to stderr: ``PPC_MARL_QUIET=1`` silences it.
"""

from __future__ import annotations

import hashlib
import os
import sys
import time
import weakref
from pathlib import Path

from numba import njit
from numba.core import config, event, types

__all__ = [
    "kernel",
    "compile_seconds",
    "cache_dir",
    "source_hash",
    "is_uncounted",
    "load_from_disk_cache",
    "NUMBA_INTERNALS",
]

# no_cfunc_wrapper: the package never calls a kernel through a C function pointer
_OPTIONS = {"error_model": "numpy", "nogil": True, "no_cfunc_wrapper": True}


def source_hash() -> str:
    """A hash of every ``.py`` file of the package (content, not time stamps)."""
    root = Path(__file__).resolve().parents[1]
    h = hashlib.sha1()
    for path in sorted(root.rglob("*.py")):
        h.update(str(path.relative_to(root)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:16]


def _cache_root() -> Path:
    if os.environ.get("PPC_MARL_CACHE_DIR"):
        return Path(os.environ["PPC_MARL_CACHE_DIR"])
    if os.environ.get("NUMBA_CACHE_DIR"):
        return Path(os.environ["NUMBA_CACHE_DIR"]) / "ppc_marl"
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "ppc_marl"


_CACHE_DIR = _cache_root() / source_hash()


def cache_dir() -> Path:
    """The directory this installation's compiled kernels are cached in."""
    return _CACHE_DIR


def _enable_cache(dispatcher):
    """Cache ``dispatcher`` in :func:`cache_dir` (numba's setting restored at once)."""
    previous = config.CACHE_DIR
    try:
        _CACHE_DIR.mkdir(parents=True, exist_ok=True)
        config.CACHE_DIR = str(_CACHE_DIR)
        dispatcher.enable_caching()
    except OSError:  # an unwritable location: numba's own default place
        config.CACHE_DIR = previous
        dispatcher.enable_caching()
    finally:
        config.CACHE_DIR = previous
    return dispatcher


def kernel(
    fn=None,
    *,
    parallel: bool = False,
    inline: bool = False,
    internal: bool = False,
    allocates: bool = False,
):
    """Compile ``fn`` with the package's options (see the module docstring).

    ``internal``: only ever called from other kernels, never from Python: numba then
    skips the Python wrapper, whose unboxing of record arguments costs compile time.
    (Calling such a kernel from Python crashes the interpreter: give Python callers a
    plain kernel or a numpy twin.) An internal kernel also runs without numba's
    reference counting, unless it ``allocates``: it only works in arrays its callers
    own, and the atomic increments and decrements of every array view it takes (a
    record's field, a row) cost the closed loop about 40 % of its time. Such a kernel
    cannot create an array (numba refuses to compile it) and must not return one
    (its caller would release a reference it was never given): compiling one that does
    raises ``TypeError``.
    """

    def wrap(f):
        if inline:
            return njit(inline="always", error_model="numpy")(f)
        extra = {"no_cpython_wrapper": True} if internal else {}
        # explicit either way: numba hands an unset flag down from the caller
        extra["_nrt"] = allocates or not internal
        dispatcher = _enable_cache(njit(parallel=parallel, **_OPTIONS, **extra)(f))
        if not extra["_nrt"]:
            _UNCOUNTED.add(dispatcher)
        return _one_specialization_per_type(dispatcher)

    return wrap if fn is None else wrap(fn)


#: The kernels compiled without reference counting (checked at every compile of theirs).
_UNCOUNTED: weakref.WeakSet = weakref.WeakSet()


def is_uncounted(dispatcher) -> bool:
    """Whether ``dispatcher`` is a package kernel compiled without numba's reference counting.

    ``kernel(internal=True)`` without ``allocates``.
    """
    try:
        return dispatcher in _UNCOUNTED
    except TypeError:  # not weakly referenceable: not one of ours
        return False


def _one_specialization_per_type(dispatcher):
    """Called from another kernel, ``dispatcher`` compiles for the arguments' plain types.

    Numba types a constant argument (``False``, ``2``) as a literal and would compile, and
    cache, one more copy of the kernel for every constant passed.
    """
    resolve = dispatcher.get_call_template

    def get_call_template(args, kws):
        plain = {k: types.unliteral(v) for k, v in kws.items()}
        return resolve(tuple(types.unliteral(a) for a in args), plain)

    dispatcher.get_call_template = get_call_template
    return dispatcher


def _holds_array(ty) -> bool:
    if isinstance(ty, types.Array):
        return True
    return isinstance(ty, types.BaseTuple) and any(_holds_array(t) for t in ty.types)


def _check_uncounted(dispatcher) -> None:
    """Refuse a kernel without reference counting that returns an array (see :func:`kernel`)."""
    for cres in dispatcher.overloads.values():
        if _holds_array(cres.signature.return_type):
            raise TypeError(
                f"{dispatcher.py_func.__qualname__} runs without reference counting "
                f"(kernel(internal=True)) but returns {cres.signature.return_type}: "
                "return scalars, or mark it kernel(internal=True, allocates=True)"
            )


class _CompileNotice(event.Listener):
    """Prints one line when the package first compiles in this process; sums the time."""

    def __init__(self):
        self.depth = 0
        self.noticed = False
        self.seconds = 0.0
        self._t0 = 0.0

    @staticmethod
    def _ours(ev) -> bool:
        disp = ev.data.get("dispatcher") if isinstance(ev.data, dict) else None
        mod = getattr(getattr(disp, "py_func", None), "__module__", "") or ""
        return mod.startswith("ppc_marl")

    def on_start(self, ev):
        if not self._ours(ev):
            return
        if self.depth == 0:
            self._t0 = time.perf_counter()
            if not self.noticed and os.environ.get("PPC_MARL_QUIET", "") in ("", "0"):
                name = ev.data["dispatcher"].py_func.__qualname__
                print(
                    f"ppc_marl: compiling numba kernels ({name}, ...): first run only, "
                    f"cached in {_CACHE_DIR}",
                    file=sys.stderr,
                    flush=True,
                )
            self.noticed = True
        self.depth += 1

    def on_end(self, ev):
        if self._ours(ev):
            self.depth -= 1
            if self.depth == 0:
                self.seconds += time.perf_counter() - self._t0
        disp = ev.data.get("dispatcher") if isinstance(ev.data, dict) else None
        if disp is not None and is_uncounted(disp):
            _check_uncounted(disp)


_NOTICE = _CompileNotice()
event.register("numba:compile", _NOTICE)


def compile_seconds() -> float:
    """Seconds this process has spent compiling the package's kernels.

    0 when every kernel came from the cache.
    """
    return _NOTICE.seconds


#: The private numba names :func:`load_from_disk_cache` relies on, as
#: ``(owner, attribute)``: ``"dispatcher"`` a ``numba.core.registry.CPUDispatcher`` with
#: caching enabled, ``"cache"`` its ``_cache``, ``"targetctx"`` its target context.
#: ``tests/test_loose_ends.py`` checks every one against the installed numba.
NUMBA_INTERNALS = (
    ("dispatcher", "_cache"),
    ("dispatcher", "targetctx"),
    ("dispatcher", "overloads"),
    ("dispatcher", "add_overload"),
    ("cache", "load_overload"),
    ("targetctx", "insert_user_function"),
)


def load_from_disk_cache(dispatcher, sig: tuple) -> bool:
    """Give ``dispatcher`` its machine code for argument types ``sig`` from its disk cache.

    Without compiling; True when it has it (already in this process, or loaded now).

    This is what numba's own ``Dispatcher.compile`` does before it compiles, and the one
    place the package reaches into numba's private API (the names in
    :data:`NUMBA_INTERNALS`: ``Dispatcher._cache.load_overload``,
    ``BaseContext.insert_user_function``, ``Dispatcher.add_overload``). numba 0.61-0.68
    have them; a numba that renames any of them fails ``tests/test_loose_ends.py``, and
    here raises ``RuntimeError`` naming the missing one rather than compiling silently.
    """
    from numba.core.compiler_lock import global_compiler_lock

    if sig in dispatcher.overloads:
        return True
    cache = getattr(dispatcher, "_cache", None)
    for owner, obj, name in (
        ("dispatcher", dispatcher, "_cache"),
        ("cache", cache, "load_overload"),
        ("targetctx", getattr(dispatcher, "targetctx", None), "insert_user_function"),
        ("dispatcher", dispatcher, "add_overload"),
    ):
        if not hasattr(obj, name):
            raise RuntimeError(
                f"numba {_numba_version()} has no {owner}.{name}: "
                "ppc_marl.core.jit.load_from_disk_cache needs updating for it"
            )
    with global_compiler_lock:
        cres = cache.load_overload(sig, dispatcher.targetctx)
        if cres is None:
            return False
        if not cres.objectmode:
            dispatcher.targetctx.insert_user_function(cres.entry_point, cres.fndesc, [cres.library])
        dispatcher.add_overload(cres)
    return True


def _numba_version() -> str:
    import numba

    return numba.__version__
