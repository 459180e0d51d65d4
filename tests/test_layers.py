"""The package's layers (docs/design.md): no import cycle between modules or between folders, no import
from a lower layer up to a higher one, and inside layer 4 none up its stack of folders, read from the
source with `ast`. Lazy imports (inside functions) count; imports under ``if TYPE_CHECKING:`` are
annotations, not imports, and are left out."""
from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "litematch_sdk"
#: Bottom to top; a module may import its own layer and the ones below.
LAYERS = [
    {"litematch_sdk", "core"},
    {"io"},
    {"geometry", "camera"},
    {"model", "data"},
    {"exporting", "weights", "backends", "runtime"},
    {"training", "evaluation"},
    {"cli", "serve", "ray_inference", "video"},
]
#: Layer 4's folders bottom to top: each imports only its own folder and the ones before it.
STACK = ["exporting", "weights", "backends", "runtime"]
STACK_LAYER = 4
#: At most this many modules sit at the package top (beside the layer subpackages).
TOP_MODULES = 8
MAX_LINES = 450


def module_name(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {module_name(p): p for p in PACKAGE.rglob("*.py")}


def _runtime_nodes(tree: ast.AST) -> list[ast.AST]:
    """Every node but those under ``if TYPE_CHECKING:``."""
    out, todo = [], [tree]
    while todo:
        node = todo.pop()
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            todo.extend(node.orelse)
            continue
        out.append(node)
        todo.extend(ast.iter_child_nodes(node))
    return out


def imports(name: str) -> set[str]:
    """The package's modules `name` imports (a ``from pkg import mod`` names the module)."""
    path = MODULES[name]
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    found = set()
    for node in _runtime_nodes(ast.parse(path.read_text())):
        targets = []
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            targets = [f"{target}.{a.name}" for a in node.names if f"{target}.{a.name}" in MODULES] or [target]
        elif isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        for t in targets:
            while t and t not in MODULES:
                t = t.rpartition(".")[0]
            if t and t != name:
                found.add(t)
    return found


def layer(name: str) -> int:
    parts = name.split(".")
    key = parts[1] if len(parts) > 1 else parts[0]
    for i, members in enumerate(LAYERS):
        if key in members:
            return i
    raise AssertionError(f"{name} is in no layer: add its folder to LAYERS and docs/design.md")


GRAPH = {m: imports(m) for m in MODULES}


def folder(name: str) -> str:
    """The folder (subpackage, or top module) a module belongs to: ``litematch_sdk.runtime.matcher`` -> runtime."""
    parts = name.split(".")
    return parts[1] if len(parts) > 1 else parts[0]


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Tarjan's strongly connected components of `graph` with more than one node."""
    index, low, stack, on, found, counter = {}, {}, [], set(), [], [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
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
                found.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def folder_graph(graph: dict[str, set[str]]) -> dict[str, set[str]]:
    """Which folder imports which other folder (module A importing module B links their folders)."""
    out: dict[str, set[str]] = {}
    for m, ts in graph.items():
        out.setdefault(folder(m), set()).update(folder(t) for t in ts if folder(t) != folder(m))
    return out


def test_no_module_imports_a_higher_layer() -> None:
    upward = [f"{m} ({layer(m)}) imports {t} ({layer(t)})" for m, ts in GRAPH.items() for t in ts
              if layer(t) > layer(m)]
    assert not upward


def test_no_import_cycles() -> None:
    """Every strongly connected component of the module graph is a single module. A package's
    ``__init__`` importing its own submodules (re-exports) is not a cycle back."""
    graph = {m: {t for t in ts if not m.startswith(t + ".")} for m, ts in GRAPH.items()}
    assert not cycles(graph)


def test_no_folder_level_cycles() -> None:
    """No two folders import each other, directly or round a longer loop (a knot the module graph
    misses when each module imports only one way)."""
    assert not cycles(folder_graph(GRAPH))


def test_layer_four_is_a_stack() -> None:
    """exporting <- weights <- backends <- runtime: no module imports a folder above its own."""
    assert set(STACK) == LAYERS[STACK_LAYER]
    upward = [f"{m} imports {t}" for m, ts in GRAPH.items() for t in ts
              if folder(m) in STACK and folder(t) in STACK and STACK.index(folder(t)) > STACK.index(folder(m))]
    assert not upward


def test_the_checks_see_a_knot() -> None:
    """The counting itself: a two-folder loop made of one-way module imports is found, and an import
    inside a function (opening's weights import) counts."""
    knot = {"litematch_sdk.weights.a": {"litematch_sdk.runtime.b"}, "litematch_sdk.runtime.b": set(),
            "litematch_sdk.runtime.c": {"litematch_sdk.weights.d"}, "litematch_sdk.weights.d": set()}
    assert cycles(knot) == []
    assert cycles(folder_graph(knot)) == [["runtime", "weights"]]
    opening = ast.parse(MODULES["litematch_sdk.runtime.opening"].read_text())
    assert not any(isinstance(n, ast.ImportFrom) and n.module == "weights" for n in opening.body)
    assert "litematch_sdk.weights" in imports("litematch_sdk.runtime.opening")


def test_the_top_is_short_and_files_are_small() -> None:
    top = sorted(p.name for p in PACKAGE.glob("*.py"))
    assert len(top) <= TOP_MODULES, top
    long = {str(p.relative_to(PACKAGE)): n for p in PACKAGE.rglob("*.py")
            if (n := len(p.read_text().splitlines())) > MAX_LINES}
    assert not long


def test_the_old_flat_names_are_gone() -> None:
    """No release carried the flat layout (``litematch_sdk.config``): its names do not import."""
    import importlib

    import pytest

    for old in ("config", "matcher", "cache", "export"):
        with pytest.raises(ModuleNotFoundError):
            importlib.import_module(f"litematch_sdk.{old}")


#: The longest a function may be, and the most parameters a CLI command may take.
MAX_FUNCTION_LINES = 60
MAX_COMMAND_PARAMETERS = 25
#: Functions still over the limit, each to be cut into its steps (the list may only shrink).
LONG_PENDING: set[str] = set()
#: Commands still over the limit, each to have its options grouped (the list may only shrink).
WIDE_PENDING: set[str] = set()


def test_functions_are_short() -> None:
    long = {f"{p.relative_to(PACKAGE)}:{n.name}" for p in PACKAGE.rglob("*.py")
            for n in ast.walk(ast.parse(p.read_text())) if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))
            and n.end_lineno - n.lineno + 1 > MAX_FUNCTION_LINES}
    assert long <= LONG_PENDING, sorted(long - LONG_PENDING)


def test_no_command_takes_more_than_25_parameters() -> None:
    """Counted on the command's function; one taking ``**kwargs`` is counted by its click parameters."""
    import inspect

    import click

    from litematch_sdk.cli import SUBCOMMANDS, main

    ctx = click.Context(main)
    wide = {}
    for name in SUBCOMMANDS:
        cmd = main.get_command(ctx, name)
        for sub in cmd.commands.values() if isinstance(cmd, click.Group) else [cmd]:
            params = inspect.signature(sub.callback).parameters.values()
            count = (len([p for p in sub.params if not getattr(p, "hidden", False)])
                     if any(p.kind is p.VAR_KEYWORD for p in params) else len(params))
            if count > MAX_COMMAND_PARAMETERS:
                wide[sub.name] = count
    assert set(wide) <= WIDE_PENDING, wide
