"""The code's shape, as issue 14 states it: no module in src/ over about 500 lines, no
function over about 60 (its docstring aside) unless it is a table, and no module that
imports another's private (underscore) name. The exceptions are named here, each with
its reason, so that a new one is a decision and not an accident."""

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
    ("events.py", "integrate_to_event"): "one while_loop and its carry",
    ("fixed_point.py", "_newton"): "one while_loop and its carry",
    ("hybrid.py", "step_map"): "the phases of one step, in order",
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
