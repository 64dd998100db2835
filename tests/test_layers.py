"""The layering of the project (issue 15): no import circles, no import upwards.

The packages form a stack, from the bottom up (README "Layout")::

    fsmc_sym.base -> fsmc_sym.blocks -> fsmc_sym.design -> fsmc_sym.model
      -> fsmc_sym.codegen -> fsmc_sym.campaign -> verification -> tuning -> fsmc_cli

A module may import its own layer and the layers below it, never one above. Every import
counts, also one inside a function (a lazy import must not hide a circle); only imports
under ``if TYPE_CHECKING:`` are left out, because they do not run. The graph is read by
grimp from the source, independently of the code under test.
"""

from __future__ import annotations

import pytest

grimp = pytest.importorskip("grimp", reason="grimp is a test dependency (pip install grimp)")

#: Bottom first.
LAYERS = ("fsmc_sym.base", "fsmc_sym.blocks", "fsmc_sym.design", "fsmc_sym.model",
          "fsmc_sym.codegen", "fsmc_sym.campaign", "verification", "tuning", "fsmc_cli")
#: The public facade: ``fsmc_sym/__init__.py`` re-exports the API of every fsmc_sym layer.
#: It sits just above fsmc_sym.campaign; nothing inside fsmc_sym imports it.
FACADE = "fsmc_sym"


@pytest.fixture(scope="module")
def graph():
    return grimp.build_graph("fsmc_sym", "verification", "tuning", "fsmc_cli",
                             include_external_packages=False, cache_dir=None,
                             exclude_type_checking_imports=True)


def _layer(module: str) -> int:
    if module == FACADE:
        return LAYERS.index("fsmc_sym.campaign") + 0.5
    for i, name in sorted(enumerate(LAYERS), key=lambda t: -len(t[1])):
        if module == name or module.startswith(name + "."):
            return i
    raise AssertionError(f"module {module} belongs to no layer: add it to a package of LAYERS")


def _edges(graph):
    for mod in sorted(graph.modules):
        for dep in sorted(graph.find_modules_directly_imported_by(mod)):
            yield mod, dep


def test_every_module_is_in_a_layer(graph):
    for mod in graph.modules:
        _layer(mod)


def test_no_upward_import(graph):
    bad = [f"{a} (layer {LAYERS[int(_layer(a))]}) imports {b} (layer {LAYERS[int(_layer(b))]})"
           for a, b in _edges(graph)
           if _layer(b) > _layer(a)]
    assert not bad, "upward imports:\n" + "\n".join(bad)


def test_nothing_inside_fsmc_sym_imports_the_facade(graph):
    bad = sorted(m for m in graph.find_modules_that_directly_import(FACADE)
                 if m.startswith("fsmc_sym."))
    assert not bad, f"modules of fsmc_sym importing the facade fsmc_sym: {bad}"


def _cycles(graph) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan, iterative)."""
    succ = {m: sorted(graph.find_modules_directly_imported_by(m)) for m in graph.modules}
    index, low, on, stack, out, counter = {}, {}, set(), [], [], [0]
    for root in sorted(succ):
        if root in index:
            continue
        work = [(root, iter(succ[root]))]
        index[root] = low[root] = counter[0]
        counter[0] += 1
        stack.append(root)
        on.add(root)
        while work:
            v, it = work[-1]
            w = next(it, None)
            if w is None:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    comp = []
                    while True:
                        x = stack.pop()
                        on.discard(x)
                        comp.append(x)
                        if x == v:
                            break
                    if len(comp) > 1:
                        out.append(sorted(comp))
            elif w not in index:
                index[w] = low[w] = counter[0]
                counter[0] += 1
                stack.append(w)
                on.add(w)
                work.append((w, iter(succ[w])))
            elif w in on:
                low[v] = min(low[v], index[w])
    return out


def test_no_import_circle(graph):
    cycles = _cycles(graph)
    assert not cycles, "import circles:\n" + "\n".join(" <-> ".join(c) for c in cycles)


def test_cycle_finder_finds_a_circle():
    """The finder itself: a graph with a known circle a -> b -> c -> a."""
    g = grimp.ImportGraph()
    for m in ("p", "p.a", "p.b", "p.c", "p.d"):
        g.add_module(m)
    for a, b in (("p.a", "p.b"), ("p.b", "p.c"), ("p.c", "p.a"), ("p.c", "p.d")):
        g.add_import(importer=a, imported=b)
    assert _cycles(g) == [["p.a", "p.b", "p.c"]]
