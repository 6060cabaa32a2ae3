"""Scenario files: names and paths, TOML parsing, ``extends``, validated overrides.

A **name** (letters, digits, ``_``, ``-``, ``.``; no path separator, no ``.toml``) is a
file shipped in ``envs/`` and never anything else; a **path** (a ``Path``, or a string
with a separator or ending in ``.toml``) is a file, taken as given. ``extends`` inside a
file takes either; a relative path is relative to the file that extends it.
"""

from __future__ import annotations

import re
import sys
from importlib import resources
from pathlib import Path
from typing import Any

from .model import FIELD_SECTION, SECTIONS, Scenario

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = ["load_scenario", "random_tree_scenario", "scenario_names", "apply_overrides"]

_NAME = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]*$")


def _envs_dir():
    try:
        return resources.files("ppc_marl.envs")
    except ModuleNotFoundError:  # running from a source tree without installing
        return Path(__file__).resolve().parents[2] / "envs"


def scenario_names() -> list[str]:
    """Names of the scenario files shipped in ``envs/``.

    Returns
    -------
    list of str
        The file names without ``.toml``, sorted; each is a valid ``name_or_path`` of
        :func:`load_scenario`.
    """
    return sorted(p.name[:-5] for p in _envs_dir().iterdir() if p.name.endswith(".toml"))


def _is_name(ref) -> bool:
    return isinstance(ref, str) and not ref.endswith(".toml") and bool(_NAME.match(ref))


def _read(ref, base_dir: Path | None) -> tuple[dict, str, str]:
    """``(data, source label, identity key)`` of a scenario name or path."""
    if isinstance(ref, (str, Path)) and _is_name(ref):
        res = _envs_dir() / f"{ref}.toml"
        if not res.is_file():
            raise ValueError(
                f"unknown scenario {ref!r}; shipped scenarios: {', '.join(scenario_names())} "
                "(or give a path to a .toml file)"
            )
        text, label, key = res.read_bytes(), f"envs/{ref}.toml", f"envs:{ref}"
    elif isinstance(ref, (str, Path)):
        p = Path(ref)
        if not p.is_absolute() and base_dir is not None:
            p = base_dir / p
        if not p.is_file():
            raise FileNotFoundError(f"scenario file {str(p)!r} does not exist")
        text, label, key = p.read_bytes(), str(p), str(p.resolve())
    else:
        raise TypeError(
            f"a scenario is a name (str), a path (str or Path) or a Scenario, got "
            f"{type(ref).__name__} {ref!r}"
        )
    try:
        data = tomllib.loads(text.decode("utf-8"))
    except UnicodeDecodeError:
        raise ValueError(f"{label}: not a text file (TOML must be UTF-8)") from None
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{label}: malformed TOML: {exc}") from None
    return data, label, key


def _flatten(data: dict, source: str) -> dict:
    flat: dict[str, Any] = {}
    for key, val in data.items():
        if isinstance(val, dict):
            if key not in SECTIONS or key == "":
                valid = ", ".join(f"[{s}]" for s in SECTIONS if s)
                raise ValueError(f"{source}: unknown section [{key}]; valid sections: {valid}")
            for sub, v in val.items():
                if sub not in SECTIONS[key]:
                    raise ValueError(
                        f"{source}: unknown key {sub!r} in [{key}]; valid keys: "
                        f"{', '.join(SECTIONS[key])}"
                    )
                flat[sub] = v
        elif key == "extends":
            if not isinstance(val, str):
                raise ValueError(
                    f"{source}: extends must be a scenario name or a path (a string), got "
                    f"{type(val).__name__} {val!r}"
                )
            flat[key] = val
        else:
            if key not in SECTIONS[""]:
                where = FIELD_SECTION.get(key)
                hint = f" (it belongs in [{where}])" if where else ""
                raise ValueError(
                    f"{source}: unknown top-level key {key!r}{hint}; valid: "
                    f"{', '.join(SECTIONS[''])}, extends, and the sections "
                    f"{', '.join(s for s in SECTIONS if s)}"
                )
            flat[key] = val
    return flat


def _load_flat(ref, base_dir: Path | None = None, chain: tuple = ()) -> tuple[dict, str]:
    """A file's flat key dict with ``extends`` resolved (the base's keys first)."""
    data, source, key = _read(ref, base_dir)
    if key in chain:
        raise ValueError(f"{source}: extends makes a cycle ({' -> '.join(chain + (key,))})")
    flat = _flatten(data, source)
    base = flat.pop("extends", None)
    if base is not None:
        here = None if key.startswith("envs:") else Path(source).parent
        base_flat, _ = _load_flat(base, here, chain + (key,))
        for k in ("name", "description"):
            base_flat.pop(k, None)
        base_flat.update(flat)
        flat = base_flat
        # an explicit choice in this file replaces the base's alternative
        for a, b in (("positions", "distance_range"), ("edges", "topology")):
            if a in data.get(FIELD_SECTION[a], {}):
                flat.pop(b, None)
            if b in data.get(FIELD_SECTION[b], {}):
                flat.pop(a, None)
    if "n_agents" not in flat:
        raise ValueError(f"{source}: n_agents is required")
    return flat, source


def apply_overrides(base: Scenario | dict, overrides: dict) -> Scenario:
    """Build a Scenario from ``base`` (a Scenario's own inputs, or a flat dict) + overrides.

    Derived values are derived again: an override of ``positions`` drops the base's
    ``distance_range``, one of ``edges`` drops its ``topology``, and the other way round.

    Parameters
    ----------
    base : Scenario or dict
        A scenario (its :attr:`~ppc_marl.scenario.model.Scenario.spec` is used) or flat
        field names and values.
    overrides : dict
        Flat field names and their new values.

    Returns
    -------
    Scenario
        The validated scenario.

    Raises
    ------
    TypeError
        If ``overrides`` names a field that does not exist.
    ValueError
        If the resulting scenario is invalid (raised by :class:`Scenario`).
    """
    unknown = sorted(set(overrides) - set(FIELD_SECTION) - {"source"})
    if unknown:
        raise TypeError(
            f"unknown scenario field(s) {', '.join(unknown)}; valid fields: "
            f"{', '.join(sorted(FIELD_SECTION))}"
        )
    # derived values (edges from a topology, C from the geometry) are re-derived
    fields = dict(base.spec if isinstance(base, Scenario) else base)
    if "positions" in overrides:
        fields.pop("distance_range", None)
    if "distance_range" in overrides:
        fields.pop("positions", None)
    if "edges" in overrides:
        fields.pop("topology", None)
    if "topology" in overrides:
        fields.pop("edges", None)
    fields.update(overrides)
    return Scenario(**fields)


def load_scenario(name_or_path: str | Path = "default", **overrides) -> Scenario:
    """Load a scenario by name (a file in ``envs/``) or path, with validated overrides.

    Parameters
    ----------
    name_or_path : str or Path
        ``"paper_n4"``, ``"default"``, ... (see :func:`scenario_names`) or a ``.toml`` path.
    **overrides
        Flat field names (e.g. ``n_agents=6``, ``dt=1e-3``). Unknown names raise ``TypeError``.

    Returns
    -------
    Scenario
        Validated; every rejection names the file, the field, agent or edge and the
        allowed range.

    Raises
    ------
    ValueError
        If the name is not a shipped scenario, the file is not UTF-8 or not valid TOML,
        has an unknown section or key, lacks ``n_agents``, its ``extends`` make a cycle,
        or the scenario is invalid.
    FileNotFoundError
        If a path does not exist.
    TypeError
        If ``name_or_path`` is neither a str nor a Path, or an override is unknown.

    Examples
    --------
    >>> from ppc_marl.scenario.loading import load_scenario
    >>> scn = load_scenario("default", n_agents=6)
    >>> scn.n_agents, scn.n_edges
    (6, 5)
    """
    flat, source = _load_flat(name_or_path)
    flat.setdefault("name", Path(str(name_or_path)).stem)
    flat["source"] = source
    try:
        return apply_overrides(flat, overrides)
    except (ValueError, TypeError) as exc:
        raise type(exc)(f"{source}: {exc}") from None


def random_tree_scenario(
    n_agents: int, seed: int = 0, base: str | Scenario = "default", **overrides
) -> Scenario:
    """A scenario on a random tree of ``n_agents``, its formation sampled per episode.

    The tree is a random recursive tree (``max_degree`` 3 by default) drawn from
    ``seed``; every other parameter comes from ``base`` (a name or a Scenario) and
    ``overrides``.

    Parameters
    ----------
    n_agents : int
        Number of agents N.
    seed : int
        ``tree_seed`` of the random tree.
    base : str or Scenario
        The scenario the other fields come from; it must sample its formation.
    **overrides
        Further flat field names (they win over the tree's fields).

    Returns
    -------
    Scenario
        Named ``random_tree_nN_sSEED`` unless ``overrides`` names it.

    Raises
    ------
    ValueError
        If ``base`` has explicit ``positions``, or the scenario is invalid.
    TypeError
        If an override is unknown.
    """
    scn = load_scenario(base) if not isinstance(base, Scenario) else base
    if scn.positions is not None:
        raise ValueError("random_tree_scenario needs a base scenario that samples its formation")
    fields = dict(
        n_agents=n_agents,
        topology="random",
        tree_seed=seed,
        name=f"random_tree_n{n_agents}_s{seed}",
    )
    fields.update(overrides)
    return apply_overrides(scn, fields)
