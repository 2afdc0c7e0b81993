"""The package's import graph, read from the source (every ``import``, function-local ones
included): no cycles, and no function-local import of the package's own modules except a
deferred heavy or optional dependency that says so (``# deferred: <why>``)."""

from __future__ import annotations

import ast
from pathlib import Path

from dpm4d_torch.paths import REPO_ROOT

PACKAGE = REPO_ROOT / "dpm4d_torch"


def _modules() -> dict[str, Path]:
    out = {}
    for p in sorted(PACKAGE.rglob("*.py")):
        parts = list(p.relative_to(REPO_ROOT).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = p
    return out


def _is_package(name: str, mods: dict[str, Path]) -> bool:
    return mods[name].name == "__init__.py"


def _type_checking_nodes(tree: ast.AST) -> set[int]:
    """ids of the nodes under ``if TYPE_CHECKING:`` (never run)."""
    out = set()
    for n in ast.walk(tree):
        if isinstance(n, ast.If) and "TYPE_CHECKING" in ast.unparse(n.test):
            out |= {id(x) for b in n.body for x in ast.walk(b)}
    return out


def imports(name: str, mods: dict[str, Path]) -> list[tuple[str, int, bool]]:
    """``(imported module, line, function-local)`` of every import of the package's own
    modules in module ``name``."""
    tree = ast.parse(mods[name].read_text(), str(mods[name]))
    skip = _type_checking_nodes(tree)
    local = set()
    for f in ast.walk(tree):
        if isinstance(f, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
            local |= {id(x) for x in ast.walk(f) if x is not f}
    here = name if _is_package(name, mods) else name.rpartition(".")[0]
    out = []
    for n in ast.walk(tree):
        if id(n) in skip:
            continue
        targets = []
        if isinstance(n, ast.Import):
            targets = [a.name for a in n.names]
        elif isinstance(n, ast.ImportFrom):
            if n.level:
                base = here.split(".")
                base = base[: len(base) - (n.level - 1)]
                mod = ".".join(base + ([n.module] if n.module else []))
            else:
                mod = n.module or ""
            for a in n.names:  # ``from pkg import submodule`` imports the submodule
                sub = f"{mod}.{a.name}"
                targets.append(sub if sub in mods else mod)
        for t in targets:
            while t and t not in mods:  # ``import a.b.c`` of a name inside a module
                t = t.rpartition(".")[0]
            if not t or t == name:
                continue
            out.append((t, n.lineno, id(n) in local))
            # importing a.b.c runs a.b's __init__ first (unless a.b is being imported already:
            # an ancestor of this module)
            parent = t.rpartition(".")[0]
            while parent and not (name == parent or name.startswith(parent + ".")):
                out.append((parent, n.lineno, id(n) in local))
                parent = parent.rpartition(".")[0]
    return out


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on, comps = {}, {}, [], set(), []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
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
                comps.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return comps


def _graph() -> tuple[dict[str, set[str]], dict[str, list]]:
    mods = _modules()
    graph, found = {}, {}
    for m in mods:
        found[m] = imports(m, mods)
        graph[m] = {t for t, _, _ in found[m]}
    return graph, found




def test_the_walk_sees_function_local_and_relative_imports(tmp_path):
    """The walker itself, on a hand-made package: a cycle through a function-local import is found."""
    mods = {"p": tmp_path / "p" / "__init__.py", "p.a": tmp_path / "p" / "a.py", "p.b": tmp_path / "p" / "b.py"}
    for path in mods.values():
        path.parent.mkdir(exist_ok=True)
    mods["p"].write_text("")
    mods["p.a"].write_text("from . import b\n")
    mods["p.b"].write_text("def f():\n    from p.a import x\n    return x\n")
    graph = {m: {t for t, _, _ in imports(m, mods)} for m in mods}
    assert graph == {"p": set(), "p.a": {"p.b"}, "p.b": {"p.a"}}
    assert imports("p.b", mods) == [("p.a", 2, True)]
    assert _cycles(graph) == [["p.a", "p.b"]]
    # a package's __init__ runs before its submodule: q.c importing p.a meets p's __init__
    mods["q"], mods["q.c"] = tmp_path / "q" / "__init__.py", tmp_path / "q" / "c.py"
    mods["q"].parent.mkdir()
    mods["q"].write_text("")
    mods["q.c"].write_text("import p.a\n")
    mods["p"].write_text("from q import c\n")
    assert {t for t, _, _ in imports("q.c", mods)} == {"p.a", "p"}
    assert ["p", "q.c"] in _cycles({m: {t for t, _, _ in imports(m, mods)} for m in mods})


def test_no_import_cycles():
    graph, found = _graph()
    cycles = _cycles(graph)
    lines = []
    for comp in cycles:
        for m in comp:
            for t, line, local in found[m]:
                if t in comp:
                    lines.append(f"  {m}:{line} -> {t}{' (function-local)' if local else ''}")
    assert not cycles, "import cycles:\n" + "\n".join(lines)


def test_function_local_imports_of_the_package_say_why():
    """A function-local import of the package's own modules defers a heavy or optional
    dependency, and its line (or the line above) says so: ``# deferred: <why>``."""
    mods = _modules()
    bad = []
    for m, path in mods.items():
        src = path.read_text().splitlines()
        for t, line, local in imports(m, mods):
            if local and "# deferred:" not in src[line - 1] and "# deferred:" not in src[line - 2]:
                bad.append(f"{path.relative_to(REPO_ROOT)}:{line} imports {t}")
    assert not bad, "function-local imports without '# deferred: <why>':\n" + "\n".join(bad)
