"""The shape of the package: imports go one way (no cycles), no private names in ``__all__``.

The import graph is read from the source with :mod:`ast` (nothing is imported): an edge
A -> B for every ``import B``/``from B import ...`` in module A, at module level or inside a
function alike (a deferred import that closes a cycle is still a cycle of the design), except
the imports under ``if TYPE_CHECKING:``, which never run.
"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "forcestate"


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _modules() -> dict:
    return {_module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def _type_checking_nodes(tree: ast.AST) -> set:
    """Ids of the nodes under ``if TYPE_CHECKING:`` (imports only for annotations)."""
    skipped = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If):
            test = node.test
            name = test.id if isinstance(test, ast.Name) else getattr(test, "attr", None)
            if name == "TYPE_CHECKING":
                skipped.update(id(inner) for stmt in node.body for inner in ast.walk(stmt))
    return skipped


def _imports_of(name: str, path: Path, modules: dict) -> set:
    """The package modules ``name`` imports (a ``from P import m`` of a submodule counts as m)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    skipped = _type_checking_nodes(tree)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = set()
    for node in ast.walk(tree):
        if id(node) in skipped:
            continue
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, *([base] if base else [])])
            targets = [base] + [f"{base}.{alias.name}" for alias in node.names]
        else:
            continue
        out.update(t for t in targets if t in modules and t != name)
    return out


def import_graph() -> dict:
    modules = _modules()
    return {name: _imports_of(name, path, modules) for name, path in modules.items()}


def _cycles(graph: dict) -> list:
    """Strongly connected components with more than one module (Tarjan), sorted."""
    index, low, stack, on_stack, found = {}, {}, [], set(), []
    counter = [0]

    def visit(node):
        index[node] = low[node] = counter[0]
        counter[0] += 1
        stack.append(node)
        on_stack.add(node)
        for succ in graph[node]:
            if succ not in index:
                visit(succ)
                low[node] = min(low[node], low[succ])
            elif succ in on_stack:
                low[node] = min(low[node], index[succ])
        if low[node] == index[node]:
            component = set()
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.add(member)
                if member == node:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return sorted(found)


def _package_parents(graph: dict) -> dict:
    """The graph without the edges from a package's ``__init__`` to its own submodules.

    A package re-exporting its submodules' names is the one allowed way down; a submodule
    importing the package (``from forcestate.estimation import X`` inside
    ``forcestate.estimation.smoother``) then closes a cycle and is reported.
    """
    return {
        name: {t for t in targets if not t.startswith(name + ".")}
        for name, targets in graph.items()
    }


def test_the_cycle_finder_finds_a_cycle():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}, "e": set()}
    assert _cycles(graph) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def test_the_graph_sees_deferred_and_relative_imports():
    graph = import_graph()
    # pipeline imports fit.selection inside a function (terms="auto"): still an edge
    assert "forcestate.fit.selection" in graph["forcestate.pipeline"]
    assert "forcestate.terms" in graph["forcestate.model"]


# Edges allowed to close a cycle (none today; the Bouc-Wen w integrator moved to
# memory.boucwen_state so terms no longer reaches the simulator through boucwen_sim).
KNOWN_EDGES: set[tuple[str, str]] = set()


def test_no_import_cycles():
    graph = _package_parents(import_graph())
    for source, target in KNOWN_EDGES:
        assert target in graph[source], f"{source} -> {target} is gone: drop it from KNOWN_EDGES"
        graph[source] = graph[source] - {target}
    cycles = _cycles(graph)
    assert cycles == [], f"import cycles in forcestate: {cycles}"


def test_no_known_cycle_left():
    assert _cycles(_package_parents(import_graph())) == []


def _all_of(path: Path):
    tree = ast.parse(path.read_text(), filename=str(path))
    for node in tree.body:
        targets = getattr(node, "targets", None) or [getattr(node, "target", None)]
        for target in targets:
            if isinstance(target, ast.Name) and target.id == "__all__":
                return ast.literal_eval(node.value)
    return None


def test_no_private_names_in_all():
    """No ``_name`` in any module's ``__all__`` (dunders such as ``__version__`` are public)."""
    declared = {name: _all_of(path) for name, path in _modules().items()}
    declared = {name: names for name, names in declared.items() if names is not None}
    assert len(declared) >= 10, f"only {sorted(declared)} declare __all__"
    private = {
        name: [n for n in names if n.startswith("_") and not n.endswith("__")]
        for name, names in declared.items()
    }
    private = {name: names for name, names in private.items() if names}
    assert private == {}, f"private names in __all__: {private}"
    twice = [name for name, names in declared.items() if len(set(names)) != len(names)]
    assert twice == [], f"__all__ lists a name twice in {twice}"


# ----------------------------------------------------------------------------- sizes, hints
MAX_MODULE_LINES = 620  # "modules under ~600 lines"
# the functions issue 13 cut into named steps: their bodies (docstring excluded) fit a screen
STEPPED = {
    "forcestate.pipeline": ("identify",),
    "forcestate.cli": ("build_parser",),
    "forcestate.memory.analysis": ("analyse_memory",),
    "forcestate.stream.result": ("finish",),
    # cut into steps in the seventh round
    "forcestate.refine": ("refine_simulation",),
    "forcestate.fit.selection_stats": ("select_from_chunks",),
    "forcestate.estimation.smoother_noise": ("design_smoother",),
    "forcestate.stream.chunked": ("plan_identification",),
    "forcestate.fit.selection": ("_stepwise", "select_terms"),
    "forcestate.fit.separable": ("fit_separable",),
}
MAX_BODY_LINES = 65
BARE = {"tuple", "dict", "list", "set", "object", "Callable", "Any"}
# dataclass fields still typed by a bare container, in files other issues own (14, 15)
UNTYPED_ELSEWHERE = {"forcestate.fit.selection", "forcestate.fit.relevance", "forcestate.refine"}


def test_modules_stay_under_about_600_lines():
    long = {
        name: n
        for name, path in _modules().items()
        if (n := len(path.read_text().splitlines())) > MAX_MODULE_LINES
    }
    assert long == {}, f"modules over {MAX_MODULE_LINES} lines: {long}"


def _body_lines(function: ast.FunctionDef) -> int:
    first = function.body[0]
    has_doc = isinstance(first, ast.Expr) and isinstance(
        getattr(first, "value", None), ast.Constant
    )
    start = first.end_lineno + 1 if has_doc else first.lineno
    return function.end_lineno - start + 1


def test_the_stepped_functions_fit_on_a_screen():
    modules = _modules()
    sizes = {}
    for module, names in STEPPED.items():
        tree = ast.parse(modules[module].read_text())
        found = {n.name: n for n in tree.body if isinstance(n, ast.FunctionDef)}
        for name in names:
            sizes[f"{module}.{name}"] = _body_lines(found[name])
    too_long = {name: n for name, n in sizes.items() if n > MAX_BODY_LINES}
    assert too_long == {}, f"bodies over {MAX_BODY_LINES} lines: {too_long}"


def _bare(annotation) -> bool:
    if isinstance(annotation, ast.Constant) and isinstance(annotation.value, str):
        return _bare(ast.parse(annotation.value, mode="eval").body)
    if isinstance(annotation, ast.BinOp):  # X | None
        return _bare(annotation.left) or _bare(annotation.right)
    name = getattr(annotation, "id", None) or getattr(annotation, "attr", None)
    return name in BARE


def test_dataclass_fields_say_what_they_hold():
    """No dataclass field typed ``tuple``, ``dict``, ``object``... without what it holds."""
    bare = []
    for module, path in _modules().items():
        if module in UNTYPED_ELSEWHERE:
            continue
        for cls in ast.walk(ast.parse(path.read_text())):
            if isinstance(cls, ast.ClassDef) and any(
                "dataclass" in ast.unparse(d) for d in cls.decorator_list
            ):
                bare += [
                    f"{module}.{cls.name}.{ast.unparse(st.target)}: {ast.unparse(st.annotation)}"
                    for st in cls.body
                    if isinstance(st, ast.AnnAssign) and _bare(st.annotation)
                ]
    assert bare == [], f"dataclass fields with a bare type: {bare}"


def test_the_hint_check_sees_a_bare_field():
    tree = ast.parse("x: tuple\ny: tuple[str, ...]\nz: dict | None\nw: 'object'")
    flags = [_bare(st.annotation) for st in tree.body]
    assert flags == [True, False, True, True]


def test_io_exports_what_it_names():
    """forcestate.io's lazy names (PEP 562) are exactly its ``__all__``, and each resolves."""
    import forcestate.io as io_package

    assert sorted(io_package.__all__) == sorted(io_package._HOME), "io.__all__ and its homes"
    for name in io_package.__all__:
        assert getattr(io_package, name) is not None, name
