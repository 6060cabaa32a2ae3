"""Which build of the step and the episode start an engine calls.

Where the install compiled them ahead of time (:mod:`ppc_marl.core.aot`), the engine
calls those builds and a first step needs no compiling. Else it calls numba's JIT
dispatchers, which compile on first use, as they always have.

The parallel step (:func:`~ppc_marl.environments.step.step_parallel`, ``prange``)
cannot be compiled ahead of time. A batched engine with compiled builds steps all its
copies with the serial build until the JIT parallel kernel is in the on-disk cache.
A helper process compiles it there (one core of two), taking a file lock so that
processes started together compile it once. The engine loads it when the helper is
done and steps on every core from then on, bit for bit as before (the parallel kernel
runs the same serial body on chunks of copies).
"""

from __future__ import annotations

import fcntl
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from ..core.aot import choose, layout_key, load_cached, types_of
from ..core.jit import cache_dir, source_hash
from .step import CHUNKS, start_range, step_parallel, step_range

__all__ = ["StepKernels", "compile_parallel_step", "wait_for_helpers"]

_helpers: dict[str, subprocess.Popen] = {}  # obs dtype -> the helper compiling for it


class StepKernels:
    """The builds one engine calls, chosen for its ``records``.

    Its batch, setup, sampling spec and task record, which it may replace but whose arrays
    never change type: :meth:`owns` tells whether they are still the engine's.

    The serial step is chosen at the first step, the episode start again whenever the
    caller's observation buffer has another layout. :meth:`parallel_ready` says whether
    to call ``step_parallel``.
    """

    def __init__(self, records):
        self._records = records
        self.serial = None  # step_range's build, from the first step's arguments
        self.compiled = False  # whether that is a build compiled ahead of time
        self._parallel = False  # set at the first step (JIT only: the parallel step)
        self._failed = False
        self._start = None  # (observation buffer layout, start_range's build)

    @property
    def parallel(self) -> bool:
        """Whether the engine steps large batches with the parallel kernel by now."""
        return self._parallel

    @property
    def start_build(self):
        """The build the last episode start called (None before one)."""
        return None if self._start is None else self._start[1]

    def owns(self, records) -> bool:
        """Whether ``records`` are the ones these builds were chosen for."""
        return all(a is b for a, b in zip(records, self._records, strict=True))

    def step(self, args):
        """The serial step's build for ``args``.

        The step kernels' arguments after the chunk bounds
        (:meth:`StepEngine.step_arguments`).
        """
        if self.serial is None:
            self.serial = choose(step_range, (0, 1, *args))
            self.compiled = self.serial is not step_range
            # without a compiled serial step, the JIT parallel one compiles on first call
            self._parallel = not self.compiled
        return self.serial

    def start(self, args):
        """``start_range``'s build for ``args`` (``obs`` is the caller's, argument 6)."""
        key = layout_key(args[6])
        if self._start is None or self._start[0] != key:
            self._start = (key, choose(start_range, args))
        return self._start[1]

    def parallel_ready(self, args) -> bool:
        """Whether the JIT parallel step runs without compiling: in this process or the disk cache.

        If not, a helper process compiles it (once per process and dtype); its result is
        loaded at the first call after the helper has ended.
        """
        if self._parallel or self._failed:
            return self._parallel
        dtype = args[-1].obs.dtype.name
        helper = _helpers.get(dtype)
        if helper is not None and helper.poll() is None:
            return False
        self._parallel = load_cached(step_parallel, (CHUNKS, *args))
        if not self._parallel:
            if helper is None:
                _helpers[dtype] = _start_helper(dtype)
            else:  # it ended and its kernel does not match: stay serial
                self._failed = True
        return self._parallel


def wait_for_helpers() -> None:
    """Wait until the helper processes this process started have ended."""
    for helper in _helpers.values():
        helper.wait()


def _start_helper(dtype: str) -> subprocess.Popen:
    """A process compiling the parallel step into this process's cache directory."""
    import ppc_marl

    root = str(Path(ppc_marl.__file__).resolve().parents[1])
    env = {
        **os.environ,
        "PPC_MARL_QUIET": "1",
        "PPC_MARL_CACHE_DIR": str(cache_dir().parent),
        "PYTHONPATH": os.pathsep.join([root, os.environ.get("PYTHONPATH", "")]),
    }
    if os.environ.get("PPC_MARL_QUIET", "") in ("", "0"):
        print(
            "ppc_marl: the parallel step compiles in a helper process (first run only, "
            "cached); the batched env steps on one core until then",
            file=sys.stderr,
            flush=True,
        )
    code = (
        f"from {__name__} import compile_parallel_step; "
        f"compile_parallel_step({dtype!r}, {source_hash()!r})"
    )
    # cwd=root: `python -c` puts the working directory first on sys.path, and the helper
    # must import this package (its source hash names the cache directory)
    return subprocess.Popen(
        [sys.executable, "-c", code],
        cwd=root,
        env=env,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )


def compile_parallel_step(dtype: str, expected_hash: str | None = None) -> None:
    """Compile (or load) the JIT parallel step for observations of ``dtype`` into the cache.

    A file lock in the cache directory is held while doing so; refuse when the imported
    sources are not the ones of ``expected_hash`` (the caller's).
    """
    if expected_hash is not None and source_hash() != expected_hash:
        raise RuntimeError(
            f"the helper imported other sources ({source_hash()}, not {expected_hash})"
        )
    from ..scenario.loading import load_scenario
    from ..task.reward import RewardWeights
    from .engine import StepEngine

    eng = StepEngine(
        load_scenario("default"),
        2,
        weights=RewardWeights(),
        team_reward=False,
        terminate_on=(),
        max_cycles=1,
        n_slots=1,
        observe_position=False,
        obs_dtype=np.dtype(dtype),
        autoreset=False,
    )
    n = eng.scenario.n_agents
    _, args = eng.step_arguments(np.ones(2, bool), np.zeros((2, n, 6)), 64)
    cache_dir().mkdir(parents=True, exist_ok=True)
    with open(cache_dir() / "step_parallel.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        step_parallel.compile(types_of((CHUNKS, *args)))
