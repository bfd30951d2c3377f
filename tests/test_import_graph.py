"""No import cycles among the project's modules (function-level imports included), and the
detector finds a planted one."""

from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("thomas_env", "predictors", "scenarios")


def module_files(root: Path, packages=PACKAGES) -> dict[str, Path]:
    mods = {}
    for pkg in packages:
        for f in sorted((root / pkg).rglob("*.py")):
            parts = list(f.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            mods[".".join(parts)] = f
    return mods


def import_graph(root: Path, packages=PACKAGES) -> dict[str, set[str]]:
    """module -> project modules it imports anywhere in its source (module level or inside
    functions; ``from a import b`` counts ``a.b`` when that is a module, else ``a``)."""
    mods = module_files(root, packages)

    def resolve(name: str) -> str | None:
        parts = name.split(".")
        for i in range(len(parts), 0, -1):
            if ".".join(parts[:i]) in mods:
                return ".".join(parts[:i])
        return None

    graph: dict[str, set[str]] = {m: set() for m in mods}
    for m, f in mods.items():
        pkg = m.split(".") if f.name == "__init__.py" else m.split(".")[:-1]
        for node in ast.walk(ast.parse(f.read_text(encoding="utf-8"))):
            targets = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = pkg[: len(pkg) - node.level + 1]
                    full = ".".join(base + ([node.module] if node.module else []))
                else:
                    full = node.module or ""
                subs = [f"{full}.{a.name}" for a in node.names]
                # ``from pkg import submodule`` imports the submodule (its parent package is
                # imported by any submodule import anyway); ``from mod import name``: mod
                targets = [t if t in mods else full for t in subs]
            for t in targets:
                r = resolve(t)
                if r is not None and r != m:
                    graph[m].add(r)
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan, iterative)."""
    index, low, on, stack, out = {}, {}, set(), [], []
    counter = 0
    for root in graph:
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on.add(root)
        while work:
            v, it = work[-1]
            for w in it:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                    break
                if w in on:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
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
    return out


def test_the_project_has_no_import_cycles():
    found = cycles(import_graph(REPO))
    assert found == [], f"import cycles: {found}"


def test_a_planted_cycle_is_found(tmp_path):
    pkg = tmp_path / "thomas_env"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from thomas_env.sub import b\n")
    # the cycle closes through a function-level import, which must count too
    (pkg / "sub" / "b.py").write_text("def f():\n    from .. import a\n    return a\n")
    (pkg / "c.py").write_text("import thomas_env.a\n")
    found = cycles(import_graph(tmp_path, ("thomas_env",)))
    assert found == [["thomas_env.a", "thomas_env.sub.b"]]


def test_the_library_never_imports_the_plugin_packages():
    """Arrows go one way: only the command line (``thomas_env.commands``, ``thomas_env.cli``)
    may import ``predictors`` or ``scenarios``; the library finds the bundled data through the
    ``thomas_env.data`` entry points and predictors through the registry."""
    graph = import_graph(REPO)
    up = {m: sorted(t for t in targets if t.split(".")[0] in ("predictors", "scenarios"))
          for m, targets in graph.items()
          if m.startswith("thomas_env") and not m.startswith(("thomas_env.commands",
                                                               "thomas_env.cli"))}
    assert {m: t for m, t in up.items() if t} == {}
