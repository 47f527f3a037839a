"""The code's shape (issues 14 and 25): no module in src/ over about 500 lines, no
function over about 60 (its docstring aside) unless it is a table, no module that
imports another's private (underscore) name, subpackages whose private modules only
their own package imports (the others go through its ``__init__``), and no import
cycle between modules. The exceptions are named here, each with its reason, so that a
new one is a decision and not an accident."""

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parent.parent / "src" / "inerjax"
MODULE_LINES = 520
FUNCTION_LINES = 60

#: Functions allowed to be longer, and why.
LONG_FUNCTIONS = {
    # argparse tables: one add_argument per option, nothing else.
    ("cli/optimise.py", "add_parser"): "the option table",
    ("cli/sweep.py", "add_parser"): "the option table",
    ("cli/pareto.py", "add_parser"): "the option table",
    # The traced core: one loop each, whose parts share a carry; editing them rebuilds
    # every cached program, so they are left as they are verified.
    ("robot/_events.py", "integrate_to_event"): "one while_loop and its carry",
    ("gait/_fixed_point.py", "_newton"): "one while_loop and its carry",
    ("robot/_hybrid.py", "step_map"): "the phases of one step, in order",
}


def _modules():
    for path in sorted(SRC.rglob("*.py")):
        yield path.relative_to(SRC).as_posix(), ast.parse(path.read_text()), path


def _body_lines(node) -> int:
    body = node.body
    doc = isinstance(body[0], ast.Expr) and isinstance(
        getattr(body[0], "value", None), ast.Constant
    )
    start = body[0].end_lineno + 1 if doc and len(body) > 1 else node.lineno
    return node.end_lineno - start + 1


def test_no_module_is_over_about_500_lines():
    long = {name: len(path.read_text().splitlines()) for name, _, path in _modules()}
    assert {n: k for n, k in long.items() if k > MODULE_LINES} == {}


def test_no_function_is_over_about_60_lines_but_the_named_ones():
    found = {}
    for name, tree, _ in _modules():
        for node in ast.walk(tree):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                if _body_lines(node) > FUNCTION_LINES:
                    found[(name, node.name)] = _body_lines(node)
    assert set(found) - set(LONG_FUNCTIONS) == set(), found
    # An exception that is no longer needed is removed from the list.
    assert set(LONG_FUNCTIONS) - set(found) == set()


def test_no_module_imports_a_private_name_of_another():
    private = []
    for name, tree, _ in _modules():
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("inerjax"):
                private += [
                    f"{name}: {node.module}.{a.name}"
                    for a in node.names
                    if a.name.startswith("_") and not a.name.startswith("__")
                ]
    assert private == []


def test_the_command_line_loads_matplotlib_only_to_draw():
    # Every subcommand's module is imported by inerjax.cli; none draws at import.
    import subprocess
    import sys

    code = "import sys, inerjax.cli; print(sorted(m for m in sys.modules if 'matplotlib' in m))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


#: The subpackages, in the order they may import each other (a package imports only
#: those before it; cli and plots come after all of them).
LAYERS = ("runs", "robot", "gait", "sweep", "design")


def _package(name: str) -> str:
    return name.split("/")[0] if "/" in name else ""


def _imports(name: str, tree) -> list[str]:
    """The inerjax modules (dotted, relative ones resolved) a module imports, anywhere
    in it."""
    package = "inerjax" + ("." + _package(name) if _package(name) else "")
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = package + ("." + base if base else "")
            if not base.startswith("inerjax"):
                continue
            found.append(base)
            found += [f"{base}.{a.name}" for a in node.names if a.name.startswith("_")]
        elif isinstance(node, ast.Import):
            found += [a.name for a in node.names if a.name.startswith("inerjax")]
    return found


def test_a_subpackage_s_private_modules_are_imported_only_by_it():
    crossing = []
    for name, tree, _ in _modules():
        for target in _imports(name, tree):
            parts = target.split(".")
            private = [p for p in parts[2:] if p.startswith("_")]
            if len(parts) > 2 and private and parts[1] != _package(name):
                crossing.append(f"{name}: {target}")
    assert crossing == []


def test_subpackages_import_only_the_layers_below_them():
    upward = []
    for name, tree, _ in _modules():
        own = _package(name)
        if own not in LAYERS:
            continue
        for target in _imports(name, tree):
            parts = target.split(".")
            other = parts[1] if len(parts) > 1 else ""
            if other in LAYERS and LAYERS.index(other) > LAYERS.index(own):
                upward.append(f"{name}: {target}")
            elif other in ("cli", "plots"):
                upward.append(f"{name}: {target}")
    assert upward == []


def test_no_import_cycle_between_modules():
    modules = {}
    for name, tree, _ in _modules():
        dotted = "inerjax." + name[:-3].replace("/", ".").removesuffix(".__init__")
        if dotted.endswith("__init__"):
            dotted = "inerjax"
        modules[dotted] = tree
    graph = {}
    for name, tree, _ in _modules():
        dotted = "inerjax." + name[:-3].replace("/", ".")
        dotted = dotted.removesuffix(".__init__")
        graph[dotted] = {t for t in _imports(name, tree) if t in modules and t != dotted}
    # A package's __init__ imports its modules; a module importing its own package's
    # __init__ (``from . import x``) is not a cycle through the package's surface.
    for mod, targets in graph.items():
        graph[mod] = {t for t in targets if not mod.startswith(t + ".")}
    cycles, state = [], {}

    def visit(node, path):
        state[node] = "open"
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == "open":
                cycles.append(path[path.index(nxt) :] + [nxt] if nxt in path else [node, nxt])
            elif nxt not in state:
                visit(nxt, [*path, nxt])
        state[node] = "done"

    for node in sorted(graph):
        if node not in state:
            visit(node, [node])
    assert cycles == []


def test_each_public_name_of_a_subpackage_is_defined_in_it_once():
    import importlib

    for package in LAYERS:
        module = importlib.import_module(f"inerjax.{package}")
        for name in module.__all__:
            obj = getattr(module, name)
            home = getattr(obj, "__module__", None)
            if callable(obj) and home and home.startswith("inerjax."):
                assert home.startswith(f"inerjax.{package}."), f"{package}.{name}: {home}"


def test_the_docs_layout_table_names_every_module_in_its_layer_order():
    import re

    page = (SRC.parents[1] / "docs" / "development.md").read_text()
    rows = re.findall(r"^\| (`\w+/`)? *\| (`_.*?) \|", page, flags=re.MULTILINE)
    packages = [p.strip("`/") for p, _ in rows if p]
    assert packages == list(LAYERS)
    listed = set(re.findall(r"`(_\w+)`", " ".join(m for _, m in rows)))
    for package in LAYERS:
        modules = {p.stem for p in (SRC / package).glob("_*.py") if p.stem != "__init__"}
        assert modules <= listed, f"{package}/: {sorted(modules - listed)} not in the table"


def test_nothing_below_the_command_line_and_the_plots_draws():
    drawing = []
    for name, tree, _ in _modules():
        if _package(name) in ("cli", "plots"):
            continue
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom | ast.Import):
                modules = [node.module or ""] if isinstance(node, ast.ImportFrom) else []
                modules += [a.name for a in node.names] if isinstance(node, ast.Import) else []
                names = [a.name for a in node.names] if isinstance(node, ast.ImportFrom) else []
                if any(m.startswith(("matplotlib", "inerjax.plots")) for m in modules) or (
                    node.__class__ is ast.ImportFrom
                    and node.module == "inerjax"
                    and "plots" in names
                ):
                    drawing.append(f"{name}:{node.lineno}")
    assert drawing == []
