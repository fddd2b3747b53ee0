"""The house's plan, read from the source: packages and `train/`'s rooms import downward only, and a library
module names its dependencies at its top (issue 26). Pure `ast` reading: no module is imported."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("dynamics", "sims", "mppi", "train")

# what each may import of fmplan (besides itself): dynamics ← sims and mppi ← train; mppi never imports sims
ALLOWED = {"dynamics": set(), "sims": {"dynamics"}, "mppi": {"dynamics"}, "train": {"dynamics", "sims", "mppi"}}

# train's rooms, top to bottom: a room may import only the rooms below it (the CLI is the one front end)
ROOMS = ("train.cli", "train.experiments", "train.sweep", "train.viz", "train.fitting", "train.benchtools",
         "train.io", "train.logs", "train.stats")

# function-local imports a library module keeps, each with its reason in a comment beside it
CALL_TIME = {
    ("train/io/data.py", "train.io.checkpoint"),   # the checkpoint writes through train.io.data
    ("train/io/provenance.py", "jax"),             # the CLI's entry loads it, and `fmplan --help` loads no JAX
    ("dynamics/fused.py", "jax.experimental.pallas"),  # the GPU's Triton backend, loaded only there
}


def _modules():
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            yield path.relative_to(ROOT).as_posix(), ast.parse(path.read_text("utf-8"))


def _imports(tree):
    """(module imported, inside a function) of every import statement of fmplan's packages."""
    local = {id(n) for f in ast.walk(tree) if isinstance(f, (ast.FunctionDef, ast.AsyncFunctionDef))
             for n in ast.walk(f)}
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and not node.level:
            names = [f"{node.module}.{a.name}" for a in node.names] if node.module == "train" else [node.module]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        else:
            continue
        for name in names:
            yield name, id(node) in local


def _room(name: str) -> str | None:
    return next((r for r in ROOMS if name == r or name.startswith(r + ".")), None)


MODULES = list(_modules())


def test_packages_import_downward_only():
    wrong = [(path, name) for path, tree in MODULES for name, _ in _imports(tree)
             if name.split(".")[0] in PACKAGES and name.split(".")[0] != path.split("/")[0]
             and name.split(".")[0] not in ALLOWED[path.split("/")[0]]]
    assert not wrong, f"imports running up the layers: {wrong}"


def test_trains_rooms_import_only_the_rooms_below_them():
    wrong = []
    for path, tree in MODULES:
        here = _room(path[:-3].replace("/", ".").removesuffix(".__init__"))
        if here is None:  # train/__init__: the package's lazy facade over the rooms
            continue
        for name, _ in _imports(tree):
            there = _room(name)
            if there is not None and there != here and ROOMS.index(there) < ROOMS.index(here):
                wrong.append((path, name))
    assert not wrong, f"a room importing one above it: {wrong}"


def test_only_the_front_end_imports_the_experiments():
    importers = {path for path, tree in MODULES for name, _ in _imports(tree)
                 if _room(name) == "train.experiments" and not path.startswith("train/experiments/")}
    assert importers <= {"train/__init__.py"} | {p for p, _ in MODULES if p.startswith("train/cli/")}, importers


def test_a_library_module_imports_at_its_top():
    unexplained = []
    for path, tree in MODULES:
        if path.startswith("train/cli/"):  # the CLI's commands import their work when they run
            continue
        for f in ast.walk(tree):
            if not isinstance(f, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            for n in ast.walk(f):
                names = [a.name for a in n.names] if isinstance(n, ast.Import) else \
                    [n.module] if isinstance(n, ast.ImportFrom) and not n.level else []
                unexplained += [(path, m) for m in names
                                if not any(path == p and (m == k or m.startswith(k + ".")) for p, k in CALL_TIME)]
    assert not unexplained, f"imports inside functions: {unexplained}"
