"""The project's modules import each other without cycles, counting imports inside functions."""

from __future__ import annotations

from conftest import REPO

from pipeline.dvcgen import PACKAGES, _imports, module_file


def _modules() -> list[str]:
    out = []
    for package in PACKAGES:
        for f in sorted((REPO / package).rglob("*.py")):
            parts = f.relative_to(REPO).with_suffix("").parts
            out.append(".".join(parts[:-1] if parts[-1] == "__init__" else parts))
    return out


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph[v]:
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
                out.append(sorted(comp))

    for v in graph:
        if v not in index:
            visit(v)
    return out


def test_no_import_cycles():
    assert _cycles({"a": {"b"}, "b": {"a"}, "c": {"a"}}) == [["a", "b"]]
    modules = _modules()
    assert "pipeline.cli" in modules and "train.learners" in modules
    graph = {}
    for m in modules:
        # A package's own __init__ and the parents of a module import are not edges here:
        # only the module files a statement names.
        deps = {d for d in _imports(m)[1] if module_file(d) is not None}
        graph[m] = {d for d in deps if d in modules and d != m and not m.startswith(d + ".")}
    assert _cycles(graph) == []
