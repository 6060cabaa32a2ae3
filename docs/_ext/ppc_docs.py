"""Sphinx extension of the ppc_marl docs: one page per shipped scenario, made at build time.

For every ``envs/*.toml`` it writes ``docs/scenarios/gen/NAME.md`` (gitignored) with the
scenario's parameters in a table (every field, resolved through ``extends``; per-agent
and per-edge arrays summarized), its graph drawn on the first episode's formation (a
figure made here, ``NAME_graph.png``), what PPC achieves on it (the judge on a few seeded
episodes, for teams of at most ``PPC_MAX_AGENTS`` agents), the file itself, and, when
the package has it, the sufficient control period of ``ppc_marl.sampling_bound``.
A page is rewritten only when its text changes, so a second build re-reads nothing.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from sphinx.util import logging

logger = logging.getLogger(__name__)

#: Episodes of the judge per scenario page (seeds 0 ... PPC_EPISODES - 1).
PPC_EPISODES = 4
#: Teams larger than this get no judged row on their page (a build-time budget).
PPC_MAX_AGENTS = 100
#: Summary columns shown on a page, with their meaning.
PPC_COLUMNS = (
    ("envelopes_held", "fraction of episodes with every envelope held"),
    ("min_margin", "smallest normalized margin (1 at zero error, 0 on the bound)"),
    ("settling_time", "median time to settle in the rho_inf band [s]"),
    ("final_distance_error", "mean final max distance error [m]"),
    ("final_orientation_error", "mean final max orientation error [rad]"),
    ("saturation_fraction", "fraction of saturated agent-steps"),
)


def _value_text(value) -> str:
    """A field's value as table text: scalars as they are, equal entries once."""
    if value is None:
        return "(none)"
    if isinstance(value, str):
        return f"`{value}`" if value else "(empty)"
    arr = np.asarray(value, dtype=object)
    if arr.ndim == 0:
        return f"`{value}`"
    try:
        num = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        return f"`{value}`"
    if num.ndim == 1 and num.size <= 3:
        return "`" + str(num.tolist()) + "`"
    rows = num.reshape(num.shape[0], -1)
    if num.size and np.all(rows == rows[0]):
        one = rows[0].tolist()
        one_text = one[0] if len(one) == 1 else one
        return f"`{one_text}` (each of {num.shape[0]})"
    if num.ndim == 2 and num.shape[0] <= 8:
        return "`" + str(num.tolist()) + "`"
    return f"{num.shape[0]} rows, from `{num.min():.4g}` to `{num.max():.4g}`"


def _raw_keys(path: Path) -> set[str]:
    """The fields a TOML file sets itself (not inherited through ``extends``)."""
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib
    data = tomllib.loads(path.read_text())
    keys = set()
    for key, val in data.items():
        if isinstance(val, dict):
            keys.update(val)
        else:
            keys.add(key)
    return keys


def _parameter_table(scn, own: set[str]) -> list[str]:
    from ppc_marl.scenario.model import SECTIONS

    lines = ["| section | field | value | set in this file |", "|---|---|---|---|"]
    for section, names in SECTIONS.items():
        for name in names:
            value = getattr(scn, name)
            if value is None:
                continue
            mark = "yes" if name in own else ""
            lines.append(f"| `[{section}]` | `{name}` | {_value_text(value)} | {mark} |")
    return lines


def _graph_figure(scn, path: Path) -> None:
    """The tree on the first episode's formation (seed 0), projected on the x-y plane."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    init = scn.sample_initial_state(np.random.default_rng(0))
    p = np.asarray(init.p)
    edges = np.asarray(scn.graph.edges)
    degree = np.bincount(edges.ravel(), minlength=scn.n_agents)
    big = scn.n_agents > 40
    fig, ax = plt.subplots(figsize=(5.0, 4.2), dpi=90)
    for a, b in edges:
        ax.plot(p[[a, b], 0], p[[a, b], 1], color="0.55", lw=0.6 if big else 1.4, zorder=1)
    sc = ax.scatter(
        p[:, 0],
        p[:, 1],
        c=degree,
        cmap="viridis",
        s=6 if big else 120,
        zorder=2,
        vmin=1,
        vmax=max(2, int(degree.max())),
    )
    if not big:
        for i, (x, y) in enumerate(p[:, :2]):
            ax.annotate(str(i), (x, y), ha="center", va="center", fontsize=8, color="w", zorder=3)
    fig.colorbar(sc, ax=ax, label="degree", ticks=range(1, max(2, int(degree.max())) + 1))
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"{scn.name}: {scn.n_agents} agents, {len(edges)} edges (seed 0)", fontsize=9)
    fig.subplots_adjust(left=0.14, right=0.97, bottom=0.12, top=0.91)
    fig.savefig(path)
    plt.close(fig)


def _ppc_rows(name: str) -> list[str]:
    import ppc_marl

    t0 = time.perf_counter()
    report = ppc_marl.evaluate("ppc", name, episodes=PPC_EPISODES, seed=0)
    took = time.perf_counter() - t0
    logger.info(f"[ppc_docs] judged PPC on {name} in {took:.1f} s")
    s = report.summary
    lines = [
        f"PPC acting from observations through the env, judged on {PPC_EPISODES} seeded "
        f"episodes (seeds 0-{PPC_EPISODES - 1}), computed by this build with "
        f'`ppc_marl.evaluate("ppc", "{name}", episodes={PPC_EPISODES}, seed=0)`:',
        "",
        "| column | value | meaning |",
        "|---|---|---|",
    ]
    for key, meaning in PPC_COLUMNS:
        lines.append(f"| `{key}` | {s[key]:.4g} | {meaning} |")
    return lines


def _continuous_rows(name: str) -> list[str]:
    """PPC in continuous time (the paper's setting): one seeded run of the whole episode."""
    import ppc_marl

    roll = ppc_marl.simulate(name, controller="ppc", seed=0, method="continuous")
    m = roll.metrics
    held = "every envelope held" if m["envelopes_held"] else "an envelope was left"
    return [
        f"In continuous time, the paper's setting (the controller inside every right-hand "
        f'side, `ppc_marl.simulate("{name}", controller="ppc", seed=0, method="continuous")`, '
        f"computed by this build): {held}, smallest normalized margins "
        f"p {m['min_margin_p']:.3g}, q {m['min_margin_q']:.3g}, "
        f"v {m['min_margin_v']:.3g} (PPC's own velocity level).",
        "",
    ]


def _sampling_line(scn) -> list[str]:
    """The sufficient control period of ``ppc_marl.sampling_bound(scenario)``, if the
    package has that function (a failure is a build warning naming the scenario)."""
    import ppc_marl

    bound = getattr(ppc_marl, "sampling_bound", None)
    if bound is None:
        return []
    try:
        value = bound(scn)
    except Exception as exc:  # the page is still written; -W fails the build
        logger.warning(f"[ppc_docs] ppc_marl.sampling_bound({scn.name!r}) raised {exc!r}")
        return []
    if value.period > 0.0:
        text = f"T* = {1e3 * value.period:.3g} ms ({'inside' if value.inside else 'outside'} it)"
    else:
        text = f"none proven: {value.limited_by}"
    return [
        f"**Sufficient control period** (`ppc_marl.sampling_bound(scenario)`, `ppc_sd` under "
        f"the shield's certificate; {{doc}}`/theory/sampled_data`): {text}. The "
        f"scenario's own control period is {scn.control_period:g} s.",
        "",
    ]


def _unstable_line(scn) -> list[str]:
    """PPC's sampled-data limit T_u (a necessary condition), if the package computes it."""
    import importlib

    try:
        module = importlib.import_module("ppc_marl.controllers.sampled_bound")
    except ImportError:
        return []
    unstable = getattr(module, "ppc_unstable_period", None)
    if unstable is None:
        return []
    tu = unstable(scn).period
    verdict = "below it" if scn.control_period < tu else "**above it**: held, PPC diverges"
    return [
        f"**PPC's sampled-data limit**: its velocity loop, held for a period, is unstable "
        f"above T_u = {1e3 * tu:.3g} ms; this scenario's control period is "
        f"{1e3 * scn.control_period:g} ms ({verdict}). A necessary condition, not a "
        "sufficient one (`ppc_marl.controllers.sampled_bound.ppc_unstable_period`; "
        "{doc}`../../guarantees`).",
        "",
    ]


def scenario_page(path: Path, out_dir: Path, judge: bool = True) -> str:
    """The Markdown page of one scenario file; draws its graph into ``out_dir``."""
    import ppc_marl

    name = path.stem
    scn = ppc_marl.load_scenario(name)
    _graph_figure(scn, out_dir / f"{name}_graph.png")
    lines = [
        f"# `{name}`",
        "",
        f"{scn.description}",
        "",
        f'`ppc_marl.load_scenario("{name}")` (file `envs/{path.name}`); '
        f"{scn.n_agents} agents, {scn.n_edges} edges, largest degree "
        f"{int(np.bincount(np.asarray(scn.graph.edges).ravel()).max())}; control period "
        f"{scn.control_period:g} s with K = {scn.substeps} RK4 substeps of dt = {scn.dt:g} s; "
        f"episodes of {scn.duration:g} s.",
        "",
        f"```{{image}} {name}_graph.png",
        f":alt: the graph of {name}",
        "```",
        "",
    ]
    lines += _sampling_line(scn)
    lines += _unstable_line(scn)
    lines += ["## What PPC achieves", ""]
    if judge and scn.n_agents <= PPC_MAX_AGENTS:
        lines += _continuous_rows(name)
        lines += ["Through the env (the action held for each control period):", ""]
        lines += _ppc_rows(name)
    else:
        lines.append(
            f"Not judged at build time (more than {PPC_MAX_AGENTS} agents); "
            f"`ppc-marl check envs/{path.name}` runs PPC on seeded episodes and the env checks."
        )
    lines += ["", "## Parameters", ""]
    lines.append(
        "Every field of the scenario after `extends` is resolved (documented in "
        "{class}`ppc_marl.Scenario`); equal per-agent or per-edge entries are shown once."
    )
    lines += [""] + _parameter_table(scn, _raw_keys(path)) + [""]
    lines += [
        "## The file",
        "",
        f"```{{literalinclude}} ../../../envs/{path.name}",
        ":language: toml",
        "```",
        "",
    ]
    return "\n".join(lines)


def _write_if_changed(path: Path, text: str) -> None:
    if not path.exists() or path.read_text() != text:
        path.write_text(text)


def generate_scenario_pages(app) -> None:
    src = Path(app.srcdir)
    envs = src.parent / "envs"
    out = src / "scenarios" / "gen"
    out.mkdir(parents=True, exist_ok=True)
    names = []
    for path in sorted(envs.glob("*.toml")):
        _write_if_changed(out / f"{path.stem}.md", scenario_page(path, out))
        names.append(path.stem)
    for stale in out.glob("*.md"):
        if stale.stem not in names:
            stale.unlink()


#: Submodules left out of the API reference: compiled internals and the install's build.
API_INTERNAL = (
    "ppc_marl.core",
    "ppc_marl.sim",
    "ppc_marl.aot_build",
    "ppc_marl.environments.engine",
    "ppc_marl.environments.kernels",
    "ppc_marl.environments.step",
)


def public_modules() -> list[str]:
    """Every importable public submodule of ppc_marl, less ``API_INTERNAL``."""
    import pkgutil

    import ppc_marl

    names = []
    for info in pkgutil.walk_packages(ppc_marl.__path__, "ppc_marl."):
        name = info.name
        if any(part.startswith("_") for part in name.split(".")):
            continue
        if any(name == skip or name.startswith(skip + ".") for skip in API_INTERNAL):
            continue
        names.append(name)
    return sorted(names)


def generate_api_pages(app) -> None:
    """``api/gen/toplevel.md`` and ``api/gen/modules.md``: autosummary tables whose stubs
    (``api/gen/*.rst``) autosummary then writes."""
    import ppc_marl

    out = Path(app.srcdir) / "api" / "gen"
    out.mkdir(parents=True, exist_ok=True)
    top = [
        "# `import ppc_marl`",
        "",
        "The names of `ppc_marl.__all__`.",
        "",
        "```{eval-rst}",
        ".. currentmodule:: ppc_marl",
        "",
        ".. autosummary::",
        "   :toctree: .",
        "",
    ]
    top += [f"   {name}" for name in sorted(ppc_marl.__all__, key=str.lower)]
    top += ["```", ""]
    _write_if_changed(out / "toplevel.md", "\n".join(top))
    mods = [
        "# Submodules",
        "",
        "```{eval-rst}",
        ".. autosummary::",
        "   :toctree: .",
        "",
    ]
    mods += [f"   {name}" for name in public_modules()]
    mods += ["```", ""]
    _write_if_changed(out / "modules.md", "\n".join(mods))


#: Section names numpydoc knows (lower case); any other underlined heading in a docstring
#: would be dropped by numpydoc with only a Python warning.
NUMPYDOC_SECTIONS = {
    "parameters",
    "returns",
    "yields",
    "receives",
    "raises",
    "warns",
    "other parameters",
    "attributes",
    "methods",
    "see also",
    "notes",
    "warnings",
    "references",
    "examples",
}


def keep_unknown_sections(app, what, name, obj, options, lines) -> None:
    """Turn a docstring's heading that numpydoc does not know (``Keys and shapes``) into
    a bold paragraph of its Notes section, so its text is kept (runs before numpydoc)."""
    out, have_notes, i = [], False, 0
    headings = [
        j
        for j in range(len(lines) - 1)
        if lines[j].strip()
        and set(lines[j + 1].strip()) == {"-"}
        and len(lines[j + 1].strip()) >= 3
    ]
    unknown = [j for j in headings if lines[j].strip().lower() not in NUMPYDOC_SECTIONS]
    if not unknown:
        return
    has_notes = any(lines[j].strip().lower() == "notes" for j in headings)
    while i < len(lines):
        if i in unknown:
            title = lines[i].strip()
            if not (has_notes or have_notes):
                out += ["Notes", "-----", ""]
                have_notes = True
            out += [f"**{title}**", ""]
            i += 2
            continue
        out.append(lines[i])
        i += 1
    lines[:] = out


def _is_border(line: str) -> bool:
    parts = line.split()
    return len(parts) > 1 and all(set(p) == {"="} for p in parts)


def _columns(border: str) -> list[tuple[int, int]]:
    import re

    return [(m.start(), m.end()) for m in re.finditer(r"=+", border)]


def _cells(line: str, cols: list[tuple[int, int]]) -> list[str]:
    """A row's cells: each but the last ends at the first blank at or after its border's
    end (a cell that runs past its border keeps its whole word)."""
    cells, pos = [], cols[0][0]
    for _start, end in cols[:-1]:
        cut = end
        while cut < len(line) and not line[cut].isspace():
            cut += 1
        cells.append(line[pos:cut].strip())
        pos = cut
    cells.append(line[pos:].strip())
    return cells


def widen_simple_tables(app, what, name, obj, options, lines) -> None:
    """Widen a simple (``====``) table's columns to their longest cell.

    docutils rejects a simple table one of whose cells runs past its column's border
    ("Malformed table"); this keeps such a docstring's table (runs before numpydoc).
    """
    i = 0
    while i < len(lines):
        if not _is_border(lines[i]):
            i += 1
            continue
        ends = [j for j in range(i + 1, len(lines)) if _is_border(lines[j])]
        if len(ends) < 2:
            return
        start, stop = i, ends[1]
        cols = _columns(lines[start])
        indent = lines[start][: cols[0][0]]
        rows = [None if _is_border(x) else _cells(x, cols) for x in lines[start : stop + 1]]
        widths = [
            max([len(r[c]) for r in rows if r is not None] + [e - b])
            for c, (b, e) in enumerate(cols)
        ]
        if widths[:-1] != [e - b for b, e in cols[:-1]]:
            text = []
            for r in rows:
                if r is None:
                    text.append(indent + "  ".join("=" * w for w in widths))
                else:
                    cells = [c.ljust(w) for c, w in zip(r, widths, strict=True)]
                    text.append((indent + "  ".join(cells)).rstrip())
            lines[start : stop + 1] = text
        i = stop + 1


def skip_reexported(app, what, name, obj, skip, options):
    """A submodule's member that ``import ppc_marl`` exports is documented once, as
    ``ppc_marl.NAME`` (its page also carries the defining module's name)."""
    import ppc_marl

    if what != "module" or skip:
        return None
    top = getattr(ppc_marl, name, None) if name in ppc_marl.__all__ else None
    if top is not None and top is obj and isinstance(obj, type | type(len) | type(_is_border)):
        return True
    return None


def generate_theory_toc(app) -> None:
    """``_gen/theory_toc.md``, included by ``theory.md``: a glob toctree of the pages that
    others write into ``docs/theory/``, or nothing while there are none (an empty glob
    would warn)."""
    src = Path(app.srcdir)
    out = src / "_gen"
    out.mkdir(exist_ok=True)
    pages = sorted((src / "theory").glob("*.md")) if (src / "theory").is_dir() else []
    text = ""
    if pages:
        text = "## More\n\n```{toctree}\n:glob:\n:maxdepth: 1\n\ntheory/*\n```\n"
    _write_if_changed(out / "theory_toc.md", text)


def run_doctests(app, exception) -> None:
    """Run the pages' doctests at the end of the html build, on the doctrees it just
    wrote (one command builds and tests; a second ``-b doctest`` build would read every
    page again). A failure is a warning, so ``-W`` fails the build. ``PPC_DOCS_DOCTEST=0``
    skips them (for quick local rebuilds)."""
    import os

    from sphinx.ext.doctest import DocTestBuilder

    if exception is not None or app.builder.name != "html":
        return
    if os.environ.get("PPC_DOCS_DOCTEST", "1") == "0":
        logger.info("[ppc_docs] doctests skipped (PPC_DOCS_DOCTEST=0)")
        return
    t0 = time.perf_counter()
    tester = DocTestBuilder(app, app.env)
    tester.outdir = Path(app.doctreedir)  # output.txt beside the doctrees, not in the site
    tester.init()
    tester.write_documents(set(app.env.found_docs))
    status = app.statuscode
    tester.finish()
    app.statuscode = status  # the failure is reported as a warning instead
    failures = tester.total_failures + tester.setup_failures + tester.cleanup_failures
    took = time.perf_counter() - t0
    if failures:
        logger.warning(
            f"[ppc_docs] {failures} of {tester.total_tries} doctests failed "
            f"(details above and in {tester.outdir / 'output.txt'})"
        )
    else:
        logger.info(f"[ppc_docs] {tester.total_tries} doctests passed in {took:.1f} s")


def _lookup(path: str):
    """The object at a dotted path (a module, then attributes), or None."""
    import importlib

    parts = path.split(".")
    for cut in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:cut]))
        except ImportError:
            continue
        for name in parts[cut:]:
            obj = getattr(obj, name, None)
            if obj is None:
                return None
        return obj
    return None


def resolve_short_names(app, env, node, contnode):
    """Resolve a docstring's Python reference written relative to where it stands
    (``evaluate``, ``FormationParallelEnv.reset``, ``step_async`` inside its class,
    ``ppc_marl.scenario.Scenario`` for the re-exported ``ppc_marl.Scenario``, a target
    broken across two lines): the object documented under a name ending in the target,
    preferring the one in the same class, then the shortest (the top-level) name. A
    name documented nowhere here but existing (inherited from another project's class,
    an internal record, a dataclass field) is left as text, without a link. A name that
    exists nowhere stays unresolved: nitpicky warns."""
    import re

    if node.get("refdomain") != "py":
        return None
    target = re.sub(r"\s+", "", node.get("reftarget", ""))
    if not target or target.startswith("_"):
        return None
    domain = env.get_domain("py")
    objects = domain.objects
    here = node.get("py:module")
    cls = node.get("py:class")
    if node.get("reftype") == "mod" and "." not in target:
        full = f"{here}.{target}" if here else ""
        if full in objects:
            target = full
        elif any(m.endswith("." + target) for m in API_INTERNAL):
            return contnode  # an internal module: its name, without a link
    tail = target.rsplit(".", 1)[-1]
    names = [n for n in objects if n == target or n.endswith("." + target)]
    if not names and "." in target:  # a re-export: ppc_marl.scenario.Scenario
        names = [n for n in objects if n == f"ppc_marl.{tail}"]
    if cls and len(names) > 1:
        inside = [n for n in names if n.endswith(f"{cls}.{target}")]
        names = inside or names
    if names:
        best = min(names, key=lambda n: (n.count("."), n))
        if sum(1 for n in names if n.count(".") == best.count(".")) > 1 and not cls:
            return None  # ambiguous: leave it to nitpicky
        plain = node.deepcopy()
        plain.attributes.pop("refspecific", None)  # look the full name up as it is
        return domain.resolve_xref(
            env, node["refdoc"], app.builder, node["reftype"], best, plain, contnode
        )
    # documented nowhere here: text (no link) if the name exists where the reference
    # stands (inherited from another project, a dataclass field, an imported record) or
    # at its full path; a name that exists nowhere (a typo, a rename) stays a warning
    for owner in ([f"{here}.{cls}"] if here and cls else []) + ([here] if here else []):
        base = _lookup(owner)
        if base is None:
            continue
        head = target.split(".")[0]
        if head in getattr(base, "__dataclass_fields__", {}) or hasattr(base, head):
            return contnode
    if _lookup(target) is not None:
        return contnode
    return None


def setup(app):
    app.connect("missing-reference", resolve_short_names)
    app.connect("build-finished", run_doctests)
    app.connect("config-inited", lambda app, config: generate_theory_toc(app))
    # before autosummary and Sphinx look for source files (config-inited comes first)
    app.connect("config-inited", lambda app, config: generate_api_pages(app))
    app.connect("config-inited", lambda app, config: generate_scenario_pages(app))
    app.connect("autodoc-process-docstring", keep_unknown_sections, priority=400)
    app.connect("autodoc-process-docstring", widen_simple_tables, priority=400)
    app.connect("autodoc-skip-member", skip_reexported)
    return {"version": "1", "parallel_read_safe": True, "parallel_write_safe": True}
