"""The documentation site (docs/): it builds with zero warnings, its gallery scripts run
(sphinx-gallery runs them during the html build) and its doctests pass (docs/_ext/ppc_docs.py
runs them at the end of the same build).

The build needs the ``docs`` extra (``pip install ".[docs]"``); without it the build test
is skipped with the reason. The cheap checks (no untested code block, every ``ppc-marl``
command on the pages parses) run everywhere.
"""

from __future__ import annotations

import importlib.util
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
SPHINX_MODULES = ("sphinx", "furo", "myst_parser", "numpydoc", "sphinx_gallery", "sphinxarg")


def _pages() -> list[Path]:
    skip = {"_build", "auto_examples", "_gen"}
    return [p for p in DOCS.rglob("*.md") if not skip & set(p.relative_to(DOCS).parts)]


def _fences(text: str):
    """(language, body) of every fenced block of a Markdown page."""
    for m in re.finditer(r"^```(\S*)[^\n]*\n(.*?)^```", text, re.S | re.M):
        yield m.group(1), m.group(2)


def test_every_code_block_of_the_pages_runs():
    # Python on a page is a doctest ({testcode}/{doctest}) or a gallery script; a plain
    # ```python block would never run, so it could rot
    for page in _pages():
        for lang, _ in _fences(page.read_text()):
            assert lang not in ("python", "py", "pycon", "ipython"), (
                f"{page.relative_to(ROOT)}: a ```{lang} block is never run; make it a "
                "{testcode} doctest or a gallery script (docs/examples/)"
            )


def test_every_command_on_the_pages_parses():
    from ppc_marl.cli import build_parser

    parser = build_parser()
    seen = 0
    for page in _pages():
        for lang, body in _fences(page.read_text()):
            if lang not in ("console", "bash", "sh", "shell"):
                continue
            for line in body.splitlines():
                for part in line.split("&&"):
                    words = shlex.split(part.split("#")[0])
                    if words[:1] != ["ppc-marl"]:
                        continue
                    seen += 1
                    try:
                        parser.parse_args(words[1:])
                    except SystemExit as exc:  # argparse's way of refusing
                        raise AssertionError(
                            f"{page.relative_to(ROOT)}: {' '.join(words)!r} does not parse"
                        ) from exc
    assert seen >= 5


@pytest.mark.slow
def test_the_docs_build_with_zero_warnings_and_their_doctests_pass(tmp_path):
    missing = [m for m in SPHINX_MODULES if importlib.util.find_spec(m) is None]
    if missing:
        pytest.skip(f"the docs extra is not installed ({', '.join(missing)} missing)")
    # the command of docs/conf.py, with the output in a temporary folder
    cmd = [sys.executable, "-m", "sphinx", "-W", "--keep-going", "-b", "html"]
    cmd += ["-d", str(tmp_path / "doctrees"), str(DOCS), str(tmp_path / "html")]
    env = {**os.environ, "MPLBACKEND": "Agg", "PPC_DOCS_DOCTEST": "1"}
    run = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
    assert run.returncode == 0, run.stdout[-4000:] + run.stderr[-8000:]
    for page in ("index", "envs/torchrl", "cli", "scenarios/gen/default", "api/gen/modules"):
        assert (tmp_path / "html" / f"{page}.html").is_file(), page
    for script in ("plot_01_env_loop", "plot_03_judge_sb3", "plot_05_rendered_episode"):
        assert (tmp_path / "html" / "auto_examples" / f"{script}.html").is_file(), script
    assert re.search(r"\[ppc_docs\] \d+ doctests passed", run.stdout), run.stdout[-3000:]
