"""The install's one build step beyond copying the sources: the first-use kernels,
compiled ahead of time (``ppc_marl.aot_build``; why and how: ``ppc_marl/core/aot.py``).

Everything else is declared in ``pyproject.toml``. The build runs on the copied sources
in a process of its own, with a temporary kernel cache. If it fails (no C compiler, a
numba without pycc, anything), the install goes on without the compiled kernels and
says so: the package then compiles with numba's JIT on first use, as it always could.
``PPC_MARL_AOT=0`` skips the build; an editable install skips it too (any edit of the
sources would make the build unused).
"""

import os
import subprocess
import sys
import tempfile

from setuptools import setup
from setuptools.command.build_py import build_py


class BuildPyWithKernels(build_py):
    def run(self):
        super().run()
        if getattr(self, "editable_mode", False) or os.environ.get("PPC_MARL_AOT") == "0":
            return
        lib = os.path.abspath(self.build_lib)
        # cwd=lib: `python -m` puts the working directory first on sys.path, and the
        # build must import the copied sources (their hash is the installed one)
        with tempfile.TemporaryDirectory(prefix="ppc_marl_build_cache_") as cache:
            env = {
                **os.environ,
                "PYTHONPATH": lib,
                "PPC_MARL_CACHE_DIR": cache,
                "PPC_MARL_QUIET": "1",
                "PYTHONDONTWRITEBYTECODE": "1",
            }
            cmd = [sys.executable, "-m", "ppc_marl.aot_build", os.path.join(lib, "ppc_marl")]
            try:
                res = subprocess.run(
                    cmd, cwd=lib, env=env, capture_output=True, text=True, timeout=1800
                )
                ok, said = res.returncode == 0, (res.stdout + res.stderr).strip()
            except (OSError, subprocess.SubprocessError) as exc:
                ok, said = False, repr(exc)
        if ok:
            print(said.splitlines()[-1] if said else "ppc_marl: kernels compiled ahead of time")
        else:
            tail = "\n".join(said.splitlines()[-5:])
            print(
                "WARNING: ppc_marl: the kernels were not compiled ahead of time; the first "
                f"run will compile them (about 20 s, cached).\n{tail}",
                file=sys.stderr,
            )


setup(cmdclass={"build_py": BuildPyWithKernels})
