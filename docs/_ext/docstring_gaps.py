"""Which public names lack numpydoc sections: ``python docs/_ext/docstring_gaps.py``.

For every name in the ``__all__`` of ``ppc_marl`` and of every public submodule (those
of the API reference, ``ppc_docs.public_modules``), and every public method of a class
among them: no docstring, or no ``Parameters`` / ``Returns`` section where numpydoc's
validator asks for one (PR01, RT01), or no ``Raises`` section where the body raises (a
class's: its constructor's).
Prints one line per module; exit status 0 (a report: the gate is
``tests/test_docstrings.py``, which runs :func:`gaps`).
"""

from __future__ import annotations

import enum
import importlib
import inspect
import re
import sys
import warnings
from collections import defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))


def gaps(skipped: list | None = None) -> dict[str, list[tuple[str, list[str]]]]:
    """``{module: [(qualified name, [missing sections])]}``.

    With a list ``skipped``, a module that needs a package that is not installed (an
    extra's) is skipped and its name appended to it; without, its import error raises.
    """
    import ppc_docs
    from numpydoc.validate import validate

    warnings.filterwarnings("ignore", category=UserWarning)
    out: dict[str, list] = defaultdict(list)
    seen = set()
    for modname in ["ppc_marl", *ppc_docs.public_modules()]:
        try:
            mod = importlib.import_module(modname)
        except ModuleNotFoundError as exc:
            if skipped is None or (exc.name or "").split(".")[0] == "ppc_marl":
                raise
            skipped.append(modname)
            continue
        for name in getattr(mod, "__all__", ()):
            obj = getattr(mod, name, None)
            if not (inspect.isclass(obj) or inspect.isfunction(obj)):
                continue
            home = obj.__module__
            targets = [(f"{home}.{obj.__qualname__}", obj)]
            if inspect.isclass(obj):
                targets += [
                    (f"{home}.{obj.__qualname__}.{k}", v)
                    for k, v in vars(obj).items()
                    if not k.startswith("_") and inspect.isfunction(v)
                ]
            for path, target in targets:
                if path in seen:
                    continue
                seen.add(path)
                missing = _missing(validate(path), target)
                if missing:
                    out[home].append((path[len(home) + 1 :], missing))
    return out


def _missing(result: dict, obj) -> list[str]:
    codes = {code for code, _ in result["errors"]}
    if "GL08" in codes:
        return ["docstring"]
    if inspect.isclass(obj) and issubclass(obj, enum.Enum):
        return []  # an Enum's "constructor" is the member lookup, not called by its users
    doc = obj.__doc__ or ""
    missing = []
    if "PR01" in codes:
        missing.append("Parameters" if "Parameters" not in doc else "Parameters (some)")
    if "RT01" in codes:
        missing.append("Returns")
    if _raises(obj) and "Raises" not in doc:
        missing.append("Raises")
    return missing


def _raises(obj) -> bool:
    """Whether the body raises: a function's own, a class's constructor's.

    A class's docstring documents its constructor (``__init__``, ``__new__`` or a
    dataclass's ``__post_init__``, its own or inherited from a class of this package),
    so only those count there; each method's raises belong in that method's docstring.
    """
    if inspect.isclass(obj):
        names = ("__new__", "__init__", "__post_init__")
        parts = [getattr(obj, k, None) for k in names]
        parts = [f for f in parts if (getattr(f, "__module__", None) or "").startswith("ppc_marl")]
        return any(_raises(f) for f in parts if inspect.isfunction(f))
    try:
        source = inspect.getsource(obj)
    except (OSError, TypeError):
        return False
    body = source.split('"""', 2)[-1] if source.count('"""') >= 2 else source
    return bool(re.search(r"^\s+raise \w", body, re.M))


def main() -> int:
    found = gaps()
    total = sum(len(v) for v in found.values())
    for module in sorted(found):
        items = "; ".join(f"{name} [{', '.join(m)}]" for name, m in found[module])
        print(f"{module} ({len(found[module])}): {items}")
    print(f"{total} public names lack a numpydoc section")
    return 0


if __name__ == "__main__":
    sys.exit(main())
