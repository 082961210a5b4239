"""The import graph of ``polarstream`` runs only downwards through its layers (docs/architecture.md).

Every ``import`` of every module (function-level ones included) is read with ``ast``; a module may
import its own layer and the layers below it, never one above.
"""

import ast
import pathlib

import pytest

PACKAGE = pathlib.Path(__file__).resolve().parents[1] / "polarstream"
COMMANDS = "commands"  # any module named ``cli`` or ``__main__``, and ``polarstream.cli``
# Top to bottom, below the commands: (layer, module prefixes). A module belongs to the layer of
# its longest matching prefix; ``polarstream`` itself matches only the package's ``__init__``.
LAYERS = (
    ("applications", ("polarstream.streaming.dataset_stream", "polarstream.streaming.folder_stream",
                      "polarstream.train",
                      "polarstream.demo", "polarstream.export")),
    ("streaming runtime", ("polarstream.streaming",)),
    ("models", ("polarstream.models",)),
    ("evaluation", ("polarstream.eval",)),
    ("data", ("polarstream.data",)),
    ("layers", ("polarstream.nn",)),
    ("ops", ("polarstream.ops", "polarstream._C", "polarstream")),
)
RANKS = [COMMANDS] + [name for name, _ in LAYERS]


def layer(module: str) -> str:
    """The layer of the dotted module name ``module``."""
    if module.rsplit(".", 1)[-1] in ("cli", "__main__"):
        return COMMANDS
    matches = [(len(prefix), name) for name, prefixes in LAYERS for prefix in prefixes
               if module == prefix or (prefix != "polarstream" and module.startswith(prefix + "."))]
    if not matches:
        raise LookupError(f"{module} is in no layer: add it to LAYERS")
    return max(matches)[1]


def module_name(path: pathlib.Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imported(path: pathlib.Path, module: str):
    """(line, dotted name) of every polarstream module that ``path`` (module ``module``) imports."""
    package = module if path.name == "__init__.py" else module.rsplit(".", 1)[0]
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.rsplit(".", node.level - 1)[0] if node.level > 1 else package
                base = f"{anchor}.{base}" if base else anchor
            # ``from a import b`` imports the module a.b when b is one, else a's name b.
            names = [f"{base}.{alias.name}" if _is_module(f"{base}.{alias.name}") else base
                     for alias in node.names]
        else:
            continue
        yield from ((node.lineno, name) for name in names if name.split(".")[0] == "polarstream")


def _is_module(name: str) -> bool:
    path = PACKAGE.parent.joinpath(*name.split("."))
    return path.with_suffix(".py").is_file() or (path / "__init__.py").is_file()


MODULES = sorted(PACKAGE.rglob("*.py"))


def test_every_module_has_a_layer():
    for path in MODULES:
        layer(module_name(path))


def test_no_import_runs_up_the_layers():
    upward = []
    for path in MODULES:
        module = module_name(path)
        rank = RANKS.index(layer(module))
        for line, name in imported(path, module):
            if RANKS.index(layer(name)) < rank:
                upward.append(f"{path.relative_to(PACKAGE.parent)}:{line} ({layer(module)}) "
                              f"imports {name} ({layer(name)})")
    assert not upward, "imports against the layers:\n" + "\n".join(upward)


@pytest.mark.parametrize("module, expected", [
    ("polarstream.cli", COMMANDS), ("polarstream.streaming.cli", COMMANDS),
    ("polarstream.streaming.dataset_stream", "applications"),
    ("polarstream.streaming.runtime", "streaming runtime"), ("polarstream.ops.nms_bev", "ops"),
    ("polarstream", "ops")])
def test_layer_of_a_module(module, expected):
    assert layer(module) == expected
