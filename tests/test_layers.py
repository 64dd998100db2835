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


# ---------------------------------------------------------------------------
# Function length (issue 15: "no function over 100 lines, outside generated code and
# templates"). Measured with the AST from the ``def`` line to the function's last line
# (docstring included; a nested function counts in its own right and inside its parent).
# ---------------------------------------------------------------------------

#: The packages whose functions are measured (bench/ and tests/ are scripts, not the library).
LENGTH_CHECKED = ("fsmc_sym", "verification", "tuning", "fsmc_cli")
#: The hard limit of the project's style rule (aim: under ~80 lines).
MAX_FUNCTION_LINES = 100
#: The only file whose functions may be excluded: the C templates of the code generator.
TEMPLATE_FILE = "fsmc_sym/codegen/_ctemplates.py"
#: Excluded C-template functions, ``"path::name": reason``. Only functions of TEMPLATE_FILE
#: that are a C text template may stand here. Empty: no template function is over the limit
#: (the templates ``_MAIN``, ``_BATCH_C``, ... are module-level strings, not functions;
#: ``header`` builds documentation text with logic and is split into section helpers).
TEMPLATE_EXCLUSIONS: dict[str, str] = {}
#: Functions still over the limit, ``"path::name": branch that splits them``. For the lead:
#: remove an entry once its branch is merged (``test_allow_list_is_current`` says which).
LONG_FUNCTIONS_ALLOWED: dict[str, str] = {}


def _function_lengths(source: str, path: str) -> dict[str, int]:
    """``{"path::qualified.name": lines}`` of every function and method in ``source``."""
    import ast

    out: dict[str, int] = {}

    def visit(node: ast.AST, prefix: str) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef):
                name = f"{prefix}{child.name}"
                out[f"{path}::{name}"] = child.end_lineno - child.lineno + 1
                visit(child, name + ".")
            elif isinstance(child, ast.ClassDef):
                visit(child, f"{prefix}{child.name}.")
            else:
                visit(child, prefix)

    visit(ast.parse(source, filename=path), "")
    return out


def _repo_function_lengths() -> dict[str, int]:
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    out: dict[str, int] = {}
    for pkg in LENGTH_CHECKED:
        files = sorted((root / pkg).rglob("*.py"))
        assert files, f"no Python files under {root / pkg}"
        for f in files:
            rel = f.relative_to(root).as_posix()
            out.update(_function_lengths(f.read_text(encoding="utf-8"), rel))
    return out


def _too_long(lengths: dict[str, int]) -> dict[str, int]:
    return {k: v for k, v in lengths.items() if v > MAX_FUNCTION_LINES}


def test_no_function_over_100_lines():
    long = _too_long(_repo_function_lengths())
    bad = sorted(f"{k}: {v} lines" for k, v in long.items()
                 if k not in TEMPLATE_EXCLUSIONS and k not in LONG_FUNCTIONS_ALLOWED)
    assert not bad, (f"functions over {MAX_FUNCTION_LINES} lines (split them into named "
                     "stages):\n" + "\n".join(bad))


def test_exclusions_are_templates_with_a_reason():
    for key, reason in TEMPLATE_EXCLUSIONS.items():
        assert key.startswith(TEMPLATE_FILE + "::"), f"{key}: only C templates may be excluded"
        assert reason.strip(), f"{key}: an exclusion needs its reason"


def test_allow_list_is_current():
    """Every allowed long function still exists and is still too long: an entry whose
    branch has been merged must leave the list (then this test names it)."""
    lengths = _repo_function_lengths()
    stale = sorted(f"{k} (branch {b}): " + (f"now {lengths[k]} lines" if k in lengths
                                              else "no such function")
                   for k, b in LONG_FUNCTIONS_ALLOWED.items()
                   if lengths.get(k, 0) <= MAX_FUNCTION_LINES)
    stale += sorted(f"{k}: now {lengths.get(k, 0)} lines" for k in TEMPLATE_EXCLUSIONS
                    if lengths.get(k, 0) <= MAX_FUNCTION_LINES)
    assert not stale, "remove from the allow-list / exclusions:\n" + "\n".join(stale)


def test_length_measure_counts_def_to_last_line():
    """The measure itself: 101 lines is flagged, 100 is not; methods and nested functions
    are named by their qualified name."""
    body = "".join(f"    x{i} = {i}\n" for i in range(99))
    src = (f"def ok():\n{body}\n"  # def line + 99 body lines = 100 lines
           f"class K:\n    def long(self):\n        def inner():\n            return 0\n"
           + "".join(f"        y{i} = {i}\n" for i in range(97)) + "        return inner\n")
    lengths = _function_lengths(src, "m.py")
    assert lengths["m.py::ok"] == 100
    assert lengths["m.py::K.long"] == 101
    assert lengths["m.py::K.long.inner"] == 2
    assert _too_long(lengths) == {"m.py::K.long": 101}


# ---------------------------------------------------------------------------
# Generated C is an artefact (issue 15 item 5): reports/*/c/ is not tracked, and
# reports/regenerate.sh --c-only writes it on demand (reports/README.md says why).
# ---------------------------------------------------------------------------

def _git(*args: str):
    import shutil
    import subprocess
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    if shutil.which("git") is None or not (root / ".git").exists():
        pytest.skip("not a git checkout")
    return subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True)


def test_generated_report_c_is_not_tracked():
    tracked = _git("ls-files", "reports").stdout.splitlines()
    assert tracked, "git ls-files reports listed nothing"
    c_files = [p for p in tracked if len(p.split("/")) > 3 and p.split("/")[2] == "c"]
    assert not c_files, f"generated C tracked under reports/*/c/: {c_files[:5]}"
    probe = "reports/paper_numerical/c/fsmc.h"
    assert _git("check-ignore", "-q", probe).returncode == 0, f"{probe} is not ignored"


def test_regenerate_refuses_an_unknown_argument():
    import subprocess
    from pathlib import Path

    script = Path(__file__).resolve().parent.parent / "reports" / "regenerate.sh"
    res = subprocess.run(["bash", str(script), "--c-onyl"], capture_output=True, text=True)
    assert res.returncode == 2
    assert "unknown argument '--c-onyl' (expected none or --c-only)" in res.stderr
