"""The package's layers: every import, at module level or inside a function, points down.

Layers (``fishlab/__init__.py``): core <- symbolic, scaling, identification <- control <-
hardware <- experiment <- viz <- cli, reproduce, publish (and every subpackage's command line,
``X/cli.py`` and ``X/__main__.py``: applications too, so they may print tables from viz).
Within a layer a module may import its own subpackage and the layer's other members only where
the table below allows it.
"""

import ast
import pathlib

import pytest

import fishlab

PACKAGE = pathlib.Path(fishlab.__file__).parent

CORE = {"config", "angles", "params", "fins", "model", "reference", "metrics", "settings",
        "calibration", "sessionlog", "__init__"}  # fmt: skip
RANK = {
    "core": 0,
    "symbolic": 1,
    "scaling": 1,
    "identification": 1,
    "control": 2,
    "hardware": 3,
    "experiment": 4,
    "viz": 5,
    "app": 6,
}
# within rank 1, these may import each other (none today)
SAME_RANK_ALLOWED: set[tuple[str, str]] = set()


def layer(module: str) -> str:
    parts = module.split(".")
    assert parts[0] == "fishlab", module
    if len(parts) == 1:
        return "core"
    head = parts[1]
    if head in CORE:
        return "core"
    if head in ("cli", "reproduce", "publish", "__main__") or parts[-1] in ("cli", "__main__"):
        return "app"  # the applications, and every subpackage's command line (X/cli.py, X/__main__.py)
    if head in fishlab.ALIASES.values() or f"fishlab.{head}" in fishlab.ALIASES:
        return layer(fishlab.ALIASES[f"fishlab.{head}"])
    return head


def modules():
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE.parent).with_suffix("")
        name = ".".join(rel.parts)
        if name.endswith(".__init__"):
            name = name[: -len(".__init__")]
        yield name, path


def imports(path: pathlib.Path, module: str):
    tree = ast.parse(path.read_text())
    package = module if path.name == "__init__.py" else module.rsplit(".", 1)[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.startswith("fishlab"):
                    yield alias.name, node.lineno
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.rsplit(".", node.level - 1)[0] if node.level > 1 else package
                target = f"{base}.{node.module}" if node.module else base
            else:
                target = node.module or ""
            if target == "fishlab":
                for alias in node.names:
                    yield f"fishlab.{alias.name}", node.lineno
            elif target.startswith("fishlab"):
                yield target, node.lineno


def test_every_subpackage_says_what_it_holds_and_may_import():
    for init in PACKAGE.rglob("__init__.py"):
        doc = ast.get_docstring(ast.parse(init.read_text()))
        assert doc, f"{init} has no docstring"
        if init.parent != PACKAGE:
            assert "May import" in doc, f"{init}: the docstring must say what the folder may import"


def test_known_layers():
    for name, _ in modules():
        assert layer(name) in RANK, f"{name}: unknown layer {layer(name)!r}"


@pytest.mark.parametrize("name,path", list(modules()), ids=lambda v: str(v) if isinstance(v, str) else "")
def test_imports_point_down(name, path):
    mine = layer(name)
    for target, line in imports(path, name):
        if target in fishlab.ALIASES:
            raise AssertionError(f"{path}:{line} imports the short public path {target}; "
                                 f"inside the package use {fishlab.ALIASES[target]}")
        theirs = layer(target)
        if theirs == mine:
            continue
        assert RANK[theirs] < RANK[mine] or (mine, theirs) in SAME_RANK_ALLOWED, (
            f"{path}:{line}: {name} ({mine}) imports {target} ({theirs}); layers point one way: "
            + " <- ".join(sorted(RANK, key=RANK.get))
        )


def test_aliases_are_the_same_module_objects():
    import importlib

    for alias, target in fishlab.ALIASES.items():
        assert importlib.import_module(alias) is importlib.import_module(target)
