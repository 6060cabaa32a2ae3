"""Every public name has its numpydoc sections: ``docs/_ext/docstring_gaps.py`` as a gate.

For every name in the ``__all__`` of ``ppc_marl`` and of every public submodule, and
every public method of a class among them: a docstring, a ``Parameters`` section when it
takes arguments, ``Returns`` when it returns something, ``Raises`` when its body raises
(numpydoc's validator, PR01 and RT01, and a look at the body). The pydocstyle side (the
summary line, blank lines, the numpy convention) is ruff's D rules in ``.ci/run``.

Needs numpydoc and Sphinx (the ``docs`` or ``test`` extra); a module whose own extra is
missing is left out, with the reason.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

DOCS_EXT = Path(__file__).resolve().parent.parent / "docs" / "_ext"

#: Modules whose gaps are left for now, and why. An entry goes when its module has no gap
#: left (the test says so): the list only shrinks.
KNOWN_GAPS: dict[str, str] = {}


@pytest.fixture(scope="module")
def found():
    pytest.importorskip("numpydoc", reason="the docstring check needs numpydoc (docs extra)")
    pytest.importorskip("sphinx", reason="docs/_ext/ppc_docs.py needs Sphinx (docs extra)")
    sys.path.insert(0, str(DOCS_EXT))
    try:
        import docstring_gaps
    finally:
        sys.path.remove(str(DOCS_EXT))
    skipped: list[str] = []
    return docstring_gaps.gaps(skipped), skipped


def test_every_public_name_has_its_numpydoc_sections(found):
    gaps, skipped = found
    bad = {m: items for m, items in gaps.items() if m not in KNOWN_GAPS}
    lines = [
        f"{m}.{name}: no {', '.join(missing)}"
        for m, items in sorted(bad.items())
        for name, missing in items
    ]
    assert not lines, (
        f"{len(lines)} public name(s) lack numpydoc sections (python "
        "docs/_ext/docstring_gaps.py lists them):\n" + "\n".join(lines)
    )
    if skipped:
        pytest.skip(f"not checked, their extra is not installed: {', '.join(skipped)}")


def test_the_known_gaps_are_still_gaps(found):
    gaps, skipped = found
    done = sorted(m for m in KNOWN_GAPS if m not in gaps and m not in skipped)
    assert not done, f"no gap left in {done}: remove them from KNOWN_GAPS"
