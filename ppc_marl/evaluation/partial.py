"""The finished pieces of one ``ppc-marl evaluate`` run, kept so that ``--resume`` can go on.

Every unit of work the judge does (one policy on one scenario's seeded episodes, one cell
of the guarantee map) is written, as soon as it is done, to ``OUT/partial/KEY.pkl``:
first to a temporary file, then moved into place with :func:`os.replace`, so a run killed
at any moment leaves either the whole piece or nothing. A run that ends deletes its pieces
(its output folder then holds its files only). ``KEY`` digests everything that
determines the piece: the policy's spec and the content of the files it names (a model
folder, a ``.py`` factory, a module's source), the scenario's content, the episodes, the
seeds and options, and the code that judges (the versions of the package, numpy, numba
and Python). ``--resume`` reuses the pieces whose key matches and computes the rest; the
final files are then the bytes an uninterrupted run writes. An edit of the package's source
within one version is not in the key: each piece records the digest of the source that
computed it, and ``--resume`` says how many of the pieces it reused another source
computed (start over, without ``--resume``, when that edit changes results). A policy
given as a Python object (the API's, not the CLI's) has no spec to key it by and is always
computed again.

The pieces are pickles (the reports hold numpy arrays and tuples that a text format
would not give back unchanged): load only folders that your own runs wrote.
"""

from __future__ import annotations

import hashlib
import importlib.util
import json
import os
import pickle
import platform
import tempfile
from pathlib import Path

__all__ = [
    "PARTIAL_DIR",
    "PartialResults",
    "spec_fingerprint",
    "code_fingerprint",
    "source_digest",
    "scenario_fingerprint",
]

#: The folder under the output folder that holds the finished pieces.
PARTIAL_DIR = "partial"

_SUFFIX = ".pkl"
#: A piece being written (moved to ``KEY.pkl`` once whole).
_TMP_PREFIX, _TMP_SUFFIX = ".tmp-", ".part"


def _digest_bytes(h, path: Path) -> None:
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)


def _digest_path(path: Path) -> str:
    """A digest of a file, or of every file under a folder (names and contents)."""
    h = hashlib.sha256()
    if path.is_file():
        _digest_bytes(h, path)
        return h.hexdigest()
    for p in sorted(q for q in path.rglob("*") if q.is_file()):
        rel = p.relative_to(path).as_posix()
        if "__pycache__" in rel:
            continue
        h.update(rel.encode() + b"\0")
        _digest_bytes(h, p)
        h.update(b"\0")
    return h.hexdigest()


def spec_fingerprint(spec) -> str | None:
    """What a policy spec resolves to, as a string that changes when its policy can.

    The spec, with the digest of the files it names; None for a policy given as an object
    (nothing to key its results by).

    Parameters
    ----------
    spec : str, path or object
        A policy spec of :func:`~ppc_marl.evaluation.policy_spec.resolve_policy`.

    Returns
    -------
    str or None
        ``spec@DIGEST`` for a file or folder (a run folder, a ``.zip``, the ``.py`` or
        module of ``"module:function"``), ``shield:`` before the inner policy's, the
        spec itself for a name; None for an object.
    """
    from .policy_spec import SHIELD_PREFIX

    if not isinstance(spec, (str, os.PathLike)):
        return None
    spec = str(spec)
    if spec.startswith(SHIELD_PREFIX):
        inner = spec_fingerprint(spec[len(SHIELD_PREFIX) :])
        return None if inner is None else SHIELD_PREFIX + inner
    path = Path(spec)
    if path.exists():
        return f"{spec}@{_digest_path(path)}"
    if ":" in spec:
        target = spec.rsplit(":", 1)[0]
        if target.endswith(".py"):
            file = Path(target)
        else:
            try:
                found = importlib.util.find_spec(target)
            except (ImportError, ValueError):
                found = None
            origin = getattr(found, "origin", None)
            file = Path(origin) if origin and origin not in ("built-in", "frozen") else None
        if file is not None and file.is_file():
            return f"{spec}@{_digest_path(file)}"
    return spec


def code_fingerprint() -> str:
    """The judging code's versions: ppc_marl's, numpy's, numba's and Python's.

    A piece computed by other versions is not reused.

    Returns
    -------
    str
        A JSON list of the four version strings.
    """
    import numba
    import numpy

    import ppc_marl

    versions = [ppc_marl.__version__, numpy.__version__, numba.__version__]
    return json.dumps([*versions, platform.python_version()])


def source_digest() -> str:
    """A digest of ppc_marl's Python source (recorded in each piece, not in its key).

    Returns
    -------
    str
        The SHA-256 (hex) of every ``.py`` file of the package, names and contents.
    """
    import ppc_marl

    root = Path(ppc_marl.__file__).resolve().parent
    h = hashlib.sha256()
    for p in sorted(root.rglob("*.py")):
        h.update(p.relative_to(root).as_posix().encode() + b"\0")
        _digest_bytes(h, p)
    return h.hexdigest()


def scenario_fingerprint(scn_name) -> str:
    """The content of a scenario (by name or path): every field, not its file's name.

    Parameters
    ----------
    scn_name : str or Path
        A scenario name or a ``.toml`` path.

    Returns
    -------
    str
        The SHA-256 (hex) of its :meth:`~ppc_marl.scenario.model.Scenario.to_dict`.
    """
    from ..scenario import load_scenario

    scn = load_scenario(scn_name)
    text = json.dumps(scn.to_dict(), sort_keys=True, default=repr)
    return hashlib.sha256(text.encode()).hexdigest()


class PartialResults:
    """The pieces of one run under ``out/partial``.

    Parameters
    ----------
    out : Path
        The run's output folder.
    resume : bool
        Reuse the pieces already there whose key matches; ``False``: start over (the
        pieces of an earlier run are deleted).
    """

    def __init__(self, out: Path, resume: bool):
        self.root = Path(out) / PARTIAL_DIR
        self.resume = bool(resume)
        self.reused = 0
        self.wanted = 0
        #: Reused pieces that another source of the package computed.
        self.other_source = 0
        self.source = source_digest()
        if self.root.is_dir() and not self.resume:
            for p in self.root.glob("*" + _SUFFIX):
                p.unlink()
            self._drop_temporaries()
        self.root.mkdir(parents=True, exist_ok=True)

    @staticmethod
    def key(kind: str, spec, **fields) -> str | None:
        """The key of one piece, or None when ``spec`` cannot be keyed (an object).

        Parameters
        ----------
        kind : str
            What the piece is (a report, a map cell); the key's prefix.
        spec : str, path or object
            The policy spec (:func:`spec_fingerprint`).
        **fields
            Everything else the piece depends on (scenario content, episodes, seed,
            options).

        Returns
        -------
        str or None
            ``KIND-HASH``: the SHA-256 of the policy's fingerprint, the code's versions
            and ``fields``, cut to 32 hex digits.
        """
        fp = spec_fingerprint(spec)
        if fp is None:
            return None
        text = json.dumps(
            {"kind": kind, "policy": fp, "code": code_fingerprint(), **fields},
            sort_keys=True,
            default=repr,
        )
        return f"{kind}-{hashlib.sha256(text.encode()).hexdigest()[:32]}"

    def get(self, key: str | None):
        """``(True, value)`` of a matching piece (with ``resume``), else ``(False, None)``.

        Parameters
        ----------
        key : str or None
            A piece's key (:meth:`key`); None is never found.

        Returns
        -------
        found : bool
            Whether a stored piece of that key was read.
        value : object or None
            Its value.
        """
        self.wanted += 1
        if key is None or not self.resume:
            return False, None
        path = self.root / (key + _SUFFIX)
        try:
            with open(path, "rb") as f:
                stored_key, source, value = pickle.load(f)
        except Exception:  # missing, torn or foreign: computed again
            return False, None
        if stored_key != key:
            return False, None
        self.reused += 1
        self.other_source += source != self.source
        return True, value

    def put(self, key: str | None, value) -> None:
        """Write one piece atomically (a temporary file, then :func:`os.replace`).

        Parameters
        ----------
        key : str or None
            The piece's key (:meth:`key`); None writes nothing.
        value : object
            What is stored (pickled).
        """
        if key is None:
            return
        fd, tmp = tempfile.mkstemp(dir=self.root, prefix=_TMP_PREFIX, suffix=_TMP_SUFFIX)
        try:
            with os.fdopen(fd, "wb") as f:
                pickle.dump((key, self.source, value), f, protocol=pickle.HIGHEST_PROTOCOL)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, self.root / (key + _SUFFIX))
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise

    def finish(self) -> None:
        """The run wrote its files: delete the pieces and their folder."""
        for p in self.root.glob("*" + _SUFFIX):
            p.unlink(missing_ok=True)
        self._drop_temporaries()
        try:
            self.root.rmdir()
        except OSError:  # something else in it: left alone
            pass

    def _drop_temporaries(self) -> None:
        """Delete the pieces a killed run left half written."""
        for p in self.root.glob(_TMP_PREFIX + "*" + _TMP_SUFFIX):
            p.unlink(missing_ok=True)
