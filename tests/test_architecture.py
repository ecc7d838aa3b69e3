"""The layering of docs/architecture.md: no module imports from a layer above its own.

Every module of the installed package (``monocloth_warp/``, with ``kernels/`` and ``training/`` mapped
into it) is parsed with ``ast``; each import of ``monocloth_warp.<package>`` (absolute or relative, at
module level or inside a function) must name its own package or one of a lower layer. Packages of one
layer do not import each other either (``cloth`` and ``data``; ``avatar``, ``synth`` and ``prepare``).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# The layer of each top-level package (or module) of monocloth_warp; a module may import its own
# package and packages of lower layers only. "" is the root package itself (``__version__``).
LAYERS: dict[str, int] = {
    "kernels": 0,  # Warp kernels, their torch bridges and references: nothing else of monocloth_warp
    "": 1,
    "atomic": 1,
    "errors": 1,
    "body": 2,
    "metrics": 2,
    "cloth": 3,  # the XPBD simulator and procedural garments
    "data": 3,  # subjects: format, loaders, cameras (a sibling of cloth: neither imports the other)
    "avatar": 4,
    "synth": 4,  # the synthetic-video studio
    "prepare": 4,  # a person's own video → a subject
    "export": 5,
    "evaluation": 6,  # the evaluation protocol, its figures and tables: the fit imports it, not the reverse
    "training": 7,
    "viewer": 8,  # the browser viewer (it may watch a fit)
    "cli": 9,
}

# Where the package's folders live in the repository (pyproject's package-dir).
SOURCES = {"monocloth_warp": ROOT / "monocloth_warp", "monocloth_warp.kernels": ROOT / "kernels",
           "monocloth_warp.training": ROOT / "training"}  # fmt: skip


def module_name(path: Path) -> tuple[str, bool]:
    """The dotted name of a source file of the package and whether it is a package's ``__init__``."""
    for prefix, folder in sorted(SOURCES.items(), key=lambda kv: -len(kv[0])):
        if path.is_relative_to(folder):
            parts = list(path.relative_to(folder).with_suffix("").parts)
            is_package = parts[-1] == "__init__"
            return ".".join([prefix, *(parts[:-1] if is_package else parts)]), is_package
    raise ValueError(f"{path} is not part of the package")


def imported_modules(source: str, module: str, is_package: bool) -> list[tuple[int, str]]:
    """``(line, dotted name)`` of every ``monocloth_warp`` module that ``source`` imports."""
    package = module.split(".") if is_package else module.split(".")[:-1]
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - node.level + 1]
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module or ""
            # `from monocloth_warp import kernels` imports the subpackage; `__version__` is the root's.
            if name == "monocloth_warp":
                subs = [name if a.name.startswith("__") else f"{name}.{a.name}" for a in node.names]
            else:
                subs = [name]
            found += [(node.lineno, s) for s in subs]
    return [(line, name) for line, name in found if name == "monocloth_warp" or name.startswith("monocloth_warp.")]


def layer_of(name: str) -> str:
    """The top-level package of a dotted ``monocloth_warp`` name ("" for the root package itself)."""
    parts = name.split(".")
    return parts[1] if len(parts) > 1 else ""


def violations(module: str, source: str, is_package: bool = False) -> list[str]:
    """What is wrong with the imports of ``module`` (its source text) against :data:`LAYERS`."""
    own = layer_of(module)
    if own not in LAYERS:
        return [
            f"{module}: package {own!r} is not in the layer table (tests/test_architecture.py, docs/architecture.md)"
        ]
    problems = []
    for line, name in imported_modules(source, module, is_package):
        target = layer_of(name)
        if target == own:
            continue
        if target not in LAYERS:
            problems.append(f"{module}:{line} imports {name}, whose package is not in the layer table")
        elif LAYERS[target] >= LAYERS[own]:
            problems.append(
                f"{module}:{line} imports {name}: layer {LAYERS[target]} ({target or 'monocloth_warp'}) "
                f"is not below {own}'s ({LAYERS[own]})"
            )
    return problems


def package_files() -> list[Path]:
    return sorted(p for folder in SOURCES.values() for p in folder.rglob("*.py"))


def test_no_import_runs_up_the_layers():
    problems = []
    for path in package_files():
        module, is_package = module_name(path)
        problems += violations(module, path.read_text(encoding="utf-8"), is_package)
    assert not problems, "\n".join(problems)


def test_every_package_is_in_the_table():
    packages = {layer_of(module_name(p)[0]) for p in package_files()}
    assert packages <= set(LAYERS), sorted(packages - set(LAYERS))


@pytest.mark.parametrize(
    ("module", "source", "is_package", "expected"),
    [
        ("monocloth_warp.data.fake", "from monocloth_warp.synth import make_default_subject\n", False, ["synth"]),
        ("monocloth_warp.data.fake", "def f():\n    from ..avatar.model import GaussianAvatar\n", False, ["avatar"]),
        ("monocloth_warp.data.fake", "from monocloth_warp.cloth.wearing import simulate\n", False, ["cloth"]),
        ("monocloth_warp.kernels.fake", "from monocloth_warp.atomic import write_png\n", False, ["atomic"]),
        ("monocloth_warp.kernels.fake", "from monocloth_warp import errors\n", False, ["errors"]),
        ("monocloth_warp.body.fake", "import monocloth_warp.cloth.solver\n", False, ["cloth"]),
        ("monocloth_warp.avatar.fake", "from monocloth_warp.synth.scene import SynthMesh\n", False, ["synth"]),
        ("monocloth_warp.training", "from ..cli import main\n", True, ["cli"]),
        (
            "monocloth_warp.evaluation.protocol",
            "from monocloth_warp.training.losses import cloth_loss\n",
            False,
            ["training"],
        ),
        ("monocloth_warp.training.fake", "from monocloth_warp.nowhere import x\n", False, ["not in the layer table"]),
        # Allowed: downward, within the package, relative within the package.
        (
            "monocloth_warp.data.fake",
            "from monocloth_warp.kernels.raycast import RayCaster\nfrom . import files\n",
            False,
            [],
        ),
        (
            "monocloth_warp.cli.fake",
            "from monocloth_warp import __version__\nfrom ..training.run import fit\n",
            False,
            [],
        ),
        ("monocloth_warp.kernels.fake", "from .bridge import launch\nfrom .reference import splat\n", False, []),
    ],
)
def test_the_checker_catches_a_planted_violation(module, source, is_package, expected):
    problems = violations(module, source, is_package)
    assert len(problems) == len(expected), problems
    for problem, word in zip(problems, expected, strict=True):
        assert word in problem


def test_the_checker_reads_files_of_the_mapped_folders(tmp_path, monkeypatch):
    fake = tmp_path / "training" / "fake.py"
    fake.parent.mkdir()
    fake.write_text("from monocloth_warp.cli import main\n")
    monkeypatch.setitem(SOURCES, "monocloth_warp.training", tmp_path / "training")
    module, is_package = module_name(fake)
    assert (module, is_package) == ("monocloth_warp.training.fake", False)
    assert violations(module, fake.read_text(), is_package) != []
