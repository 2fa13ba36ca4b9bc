"""The import contract: sub-packages import downwards only (docs/architecture.md, "The folders").

Every ``import`` in ``xrm_teleop/`` is read (at module level, inside functions and under
``TYPE_CHECKING`` alike: a lazy import is still a dependency) and checked against one
layering, lowest first (``LAYERS``). A module may import its own layer and any layer below
it, never one above: ``sim`` knows nothing of ``devices`` or ``experiment``; ``analysis``
reads trial files but never imports the ``experiment`` that writes them. The top-level
modules (``signals``, ``paper``, ``trial_file``, ...) import no sub-package. Nothing outside
``cli/`` imports argparse.
"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "xrm_teleop"
TOP = "(top-level modules)"
# Lowest first. A layer may import itself and those before it.
LAYERS: tuple[str, ...] = (
    TOP,
    "sim",
    "predict",
    "reach",
    "subject",
    "devices",
    "analysis",
    "experiment",
    "cli",
)
ENTRY_POINTS = {"xrm_teleop.__main__"}  # `python -m xrm_teleop` runs the command line


def layer_of(module: str, package: Path = PACKAGE) -> str | None:
    """The layer of a dotted module name inside the package (None outside it)."""
    parts = module.split(".")
    if parts[0] != "xrm_teleop":
        return None
    if len(parts) > 1 and (package / parts[1]).is_dir():
        return parts[1]
    return TOP


def _target(node: ast.ImportFrom, module: str, is_package: bool) -> str:
    if not node.level:
        return node.module or ""
    base = module.split(".") if is_package else module.split(".")[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join([*base, *([node.module] if node.module else [])])


def imports(package: Path = PACKAGE) -> list[tuple[str, str, str, int]]:
    """(module, imported name, file, line) of every import in the package."""
    found = []
    for path in sorted(package.rglob("*.py")):
        rel = path.relative_to(package.parent)
        module = ".".join(rel.with_suffix("").parts).removesuffix(".__init__")
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                target = _target(node, module, path.stem == "__init__")
                names = [target] + [f"{target}.{alias.name}" for alias in node.names]
            else:
                continue
            found += [(module, name, str(rel), node.lineno) for name in names]
    return found


def test_the_layers_name_every_sub_package():
    packages = {p.name for p in PACKAGE.iterdir() if (p / "__init__.py").is_file()}
    assert packages == set(LAYERS) - {TOP}, "add the new sub-package to LAYERS (and the doc)"


def test_no_sub_package_imports_one_above_it():
    rank = {name: i for i, name in enumerate(LAYERS)}
    upward = []
    for module, name, where, line in imports():
        if module in ENTRY_POINTS:
            continue
        src, dst = layer_of(module), layer_of(name)
        if dst is not None and src is not None and rank[dst] > rank[src]:
            upward.append(f"{where}:{line}: {module} ({src}) imports {name} ({dst})")
    assert not upward, "upward imports:\n" + "\n".join(upward)


def test_nothing_below_the_command_line_imports_argparse():
    offenders = [
        f"{where}:{line}: {module}"
        for module, name, where, line in imports()
        if name.split(".")[0] == "argparse" and layer_of(module) != "cli"
    ]
    assert not offenders, "argparse outside cli/:\n" + "\n".join(offenders)


def test_the_checker_sees_an_upward_import(tmp_path):
    """The contract can fail: a lazy import of devices inside sim is found, with its line."""
    fake = tmp_path / "xrm_teleop"
    (fake / "sim").mkdir(parents=True)
    (fake / "devices").mkdir()
    for sub in ("", "sim", "devices"):
        (fake / sub / "__init__.py").write_text("")
    (fake / "sim" / "bad.py").write_text("def f():\n    from ..devices import x\n")
    found = [(m, n, line) for m, n, _, line in imports(fake) if layer_of(n, fake) == "devices"]
    assert ("xrm_teleop.sim.bad", "xrm_teleop.devices", 2) in found
    assert layer_of("xrm_teleop.sim.bad", fake) == "sim"
