"""The shape of the application layer, for review: line counts and the import graph of slam/.

    python benchmarks/code_shape.py --json

Prints per module of ``slam/``: lines, and the ``slam`` modules it imports (module level and
inside functions, the lazy imports that keep `slam --help` light); the strongly connected
components of that graph with more than one module (import cycles; none expected), and the files
over 300 lines. The per-frame loop is ``slam/pipeline/localization.py`` (+ ``reacquire.py``).
"""

from __future__ import annotations

import argparse
import ast
import json
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def module_name(path: Path) -> str:
    rel = path.relative_to(REPO).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def slam_imports(path: Path, known: set[str]) -> dict[str, set[str]]:
    """{"module": ..., "function": ...} -> the known slam modules imported at that level."""
    tree = ast.parse(path.read_text(), filename=str(path))
    out: dict[str, set[str]] = {"module": set(), "function": set()}

    def visit(node: ast.AST, level: str) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and "TYPE_CHECKING" in ast.unparse(child.test):
                continue  # annotations only: no import at run time
            lv = "function" if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)) else level
            names: list[str] = []
            if isinstance(child, ast.Import):
                names = [a.name for a in child.names]
            elif isinstance(child, ast.ImportFrom) and child.level == 0 and child.module:
                names = [child.module] + [f"{child.module}.{a.name}" for a in child.names]
            for n in names:
                while n and n not in known:
                    n = n.rpartition(".")[0]
                if n and n.startswith("slam"):
                    out[lv].add(n)
            visit(child, lv)

    visit(tree, "module")
    return out


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one node (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    counter = [0]
    sys.setrecursionlimit(10000)

    def strong(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                strong(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            strong(v)
    return out


def shape() -> dict:
    files = sorted((REPO / "slam").rglob("*.py"))
    known = {module_name(f) for f in files}
    mods = {}
    for f in files:
        imp = slam_imports(f, known)
        name = module_name(f)
        # a package's __init__ re-exporting its modules is not a dependency of those modules on it
        mods[name] = {"lines": len(f.read_text().splitlines()),
                      "imports_module_level": sorted(imp["module"] - {name}),
                      "imports_in_functions": sorted(imp["function"] - {name})}
    top = {m: {d for d in v["imports_module_level"] if d != m} for m, v in mods.items()}
    every = {m: set(v["imports_module_level"]) | set(v["imports_in_functions"]) for m, v in mods.items()}
    # edges into a package's own __init__ from its modules are the re-export pattern: not a cycle
    def no_init(g):
        return {m: {d for d in ds if not (m.startswith(d + ".") and d in known)} for m, ds in g.items()}
    return {
        "modules": mods,
        "total_lines": sum(v["lines"] for v in mods.values()),
        "over_300_lines": sorted(m for m, v in mods.items() if v["lines"] > 300),
        "cycles_module_level": cycles(no_init(top)),
        "cycles_with_function_imports": cycles(no_init(every)),
        "per_frame_loop": {m: mods[m]["lines"] for m in ("slam.pipeline.localization", "slam.pipeline.reacquire",
                                                          "slam.pipeline.run") if m in mods},
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", action="store_true", help="print the whole graph as JSON")
    args = ap.parse_args()
    s = shape()
    if args.json:
        print(json.dumps(s, indent=1))
    else:
        print(json.dumps({k: v for k, v in s.items() if k != "modules"}, indent=1))


if __name__ == "__main__":
    main()
