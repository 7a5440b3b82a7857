"""The import graph of dgbench (and the built-in agents): modules, levels, edges, loops, lines per part.

Every ``import`` and ``from … import`` inside the packages counts, at module level or inside a
function (a lazy import is still a dependency; ``--module-level`` counts only those run at import time); an import of a package counts as one of its
``__init__``. Levels: the longest chain of imports below a module, loops contracted. Writes a
JSON summary and a layered picture (networkx + matplotlib; no graphviz needed).

    python benchmarks/import_graph.py --out results/bench/import_graph_before.json --png docs/import_graph_before.png
"""

from __future__ import annotations

import argparse
import ast
import json
from collections import defaultdict
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("dgbench", "agents", "dgbench_agents")


def _modules(repo: Path) -> dict[str, Path]:
    mods = {}
    for pkg in PACKAGES:
        root = repo / pkg
        if not root.is_dir():
            continue
        for f in sorted(root.rglob("*.py")):
            parts = list(f.relative_to(repo).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            mods[".".join(parts)] = f
    return mods


def _resolve(name: str, mods: dict[str, Path]) -> str | None:
    while name and name not in mods:
        name = name.rpartition(".")[0]
    return name or None


def _nodes(tree: ast.AST, lazy: bool):
    """Every node, or (lazy=False) those outside function bodies: the imports run at import time."""
    if lazy:
        yield from ast.walk(tree)
        return
    todo = [tree]
    while todo:
        node = todo.pop()
        yield node
        todo += [c for c in ast.iter_child_nodes(node) if not isinstance(c, (ast.FunctionDef, ast.AsyncFunctionDef))]


def edges(repo: Path = REPO, lazy: bool = True) -> tuple[dict[str, Path], set[tuple[str, str]]]:
    mods = _modules(repo)
    out: set[tuple[str, str]] = set()
    for mod, path in mods.items():
        is_pkg = path.name == "__init__.py"
        tree = ast.parse(path.read_text(), str(path))
        for node in _nodes(tree, lazy):
            targets = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = mod.split(".")
                    base = base[: len(base) - node.level + (1 if is_pkg else 0)]
                    prefix = ".".join(base + ([node.module] if node.module else []))
                else:
                    prefix = node.module or ""
                targets = [f"{prefix}.{a.name}" for a in node.names] if prefix else []
            for t in targets:
                r = _resolve(t, mods)
                if r and r != mod:
                    out.add((mod, r))
    return mods, out


def summary(repo: Path = REPO, lazy: bool = True) -> dict:
    import networkx as nx

    mods, es = edges(repo, lazy)
    g = nx.DiGraph()
    g.add_nodes_from(mods)
    g.add_edges_from(es)
    loops = [sorted(c) for c in nx.strongly_connected_components(g) if len(c) > 1]
    cond = nx.condensation(g)
    level = {}
    for n in reversed(list(nx.topological_sort(cond))):
        level[n] = 1 + max((level[s] for s in cond.successors(n)), default=0)
    mod_level = {m: level[cond.graph["mapping"][m]] for m in mods}
    lines: dict[str, int] = defaultdict(int)
    for m, p in mods.items():
        rel = p.relative_to(repo).parts
        part = "/".join(rel[:2]) if len(rel) > 2 else f"{rel[0]} (top level)"
        lines[part] += len(p.read_text().splitlines())
    return {"imports": "all (lazy ones in functions too)" if lazy else "module level only",
            "modules": len(mods), "levels": max(mod_level.values(), default=0), "edges": len(es),
            "loops": loops, "lines_per_part": dict(sorted(lines.items())),
            "module_levels": dict(sorted(mod_level.items())), "edge_list": sorted(map(list, es))}


def draw(s: dict, png: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import networkx as nx

    g = nx.DiGraph()
    g.add_nodes_from(s["module_levels"])
    g.add_edges_from(map(tuple, s["edge_list"]))
    by_level: dict[int, list[str]] = defaultdict(list)
    for m, lv in s["module_levels"].items():
        by_level[lv].append(m)
    pos = {}
    for lv, ms in by_level.items():
        for i, m in enumerate(sorted(ms)):
            pos[m] = (i - (len(ms) - 1) / 2, lv)
    in_loop = {m for loop in s["loops"] for m in loop}
    width = max(len(v) for v in by_level.values())
    fig, ax = plt.subplots(figsize=(max(8, 0.9 * width), 1.0 + 0.75 * s["levels"]), dpi=100)
    groups = sorted({m.split(".")[1] if m.count(".") else m for m in g})
    cmap = plt.get_cmap("tab20")
    colour = {m: cmap(groups.index(m.split(".")[1] if m.count(".") else m) % 20) for m in g}
    nx.draw_networkx_edges(g, pos, ax=ax, alpha=0.18, arrows=True, arrowsize=6, width=0.6)
    nx.draw_networkx_nodes(g, pos, ax=ax, node_size=60, node_color=[colour[m] for m in g],
                           edgecolors=["red" if m in in_loop else "none" for m in g], linewidths=1.5)
    nx.draw_networkx_labels(g, pos, ax=ax, labels={m: m.removeprefix("dgbench.") for m in g}, font_size=5.5,
                            verticalalignment="bottom")
    ax.set_title(f"{title}: {s['modules']} modules, {s['levels']} levels, {s['edges']} import edges, "
                 f"{len(s['loops'])} loops (red)", fontsize=9)
    ax.set_ylabel("level (longest import chain below)")
    ax.set_yticks(range(1, s["levels"] + 1))
    ax.tick_params(left=True, labelleft=True)
    ax.set_frame_on(False)
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=None, help="JSON summary")
    ap.add_argument("--png", type=Path, default=None, help="layered picture")
    ap.add_argument("--title", default="dgbench import graph")
    ap.add_argument("--module-level", action="store_true", help="count only the imports run at import time")
    a = ap.parse_args()
    s = summary(lazy=not a.module_level)
    print(f"{s['modules']} modules, {s['levels']} levels, {s['edges']} edges, loops: {s['loops'] or 'none'}")
    for part, n in s["lines_per_part"].items():
        print(f"  {part:32s} {n:6d} lines")
    if a.out:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(json.dumps(s, indent=1) + "\n")
    if a.png:
        draw(s, a.png, a.title)


if __name__ == "__main__":
    main()
