"""The package's layers import only downwards: base, synthetic < model < matching, training < sfm < benchmarks < cli.

Every import of every module counts, those inside functions included, so a lazy import cannot
hide a cycle of layers.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pmatch_sfm

PACKAGE = Path(pmatch_sfm.__file__).resolve().parent
# Top-level module or subpackage -> layer; the rest (configuration, coordinates, images, devices,
# storage, errors, strict_json, colmap_files, log, metrics, weights) is the base, layer 0. synthetic
# (rendered scenes, homography pairs, COLMAP scenes) uses only the base, so it is layer 0 too. benchmarks runs
# matchers (the sfm suite through the reconstruction) and only the cli runs it.
LAYERS = {"synthetic": 0, "model": 1, "matching": 2, "training": 2, "visualize": 2, "sfm": 3, "benchmarks": 4,
          "cli": 5}
SIBLINGS = {"matching", "training"}  # same layer, independent of each other


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imported_modules(path: Path) -> list[str]:
    """Absolute names of the pmatch_sfm modules that ``path`` imports, anywhere in it."""
    name = module_name(path)
    package = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.level:
            base = package[:len(package) - node.level + 1]
            found.append(".".join(base + ([node.module] if node.module else [])))
        elif isinstance(node, ast.ImportFrom) and node.module:
            found.append(node.module)
        elif isinstance(node, ast.Import):
            found.extend(alias.name for alias in node.names)
    return [module for module in found if module.split(".")[0] == "pmatch_sfm"]


def top(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def violates(importer: str, imported: str) -> bool:
    a, b = top(importer), top(imported)
    if a == b:
        return False
    if {a, b} == SIBLINGS:
        return True
    return LAYERS.get(b, 0) > LAYERS.get(a, 0)


def test_no_module_imports_a_higher_layer():
    modules = [path for path in sorted(PACKAGE.rglob("*.py")) if path != PACKAGE / "__init__.py"]  # the facade
    violations = [f"{module_name(path)} imports {imported}"
                  for path in modules
                  for imported in imported_modules(path) if violates(module_name(path), imported)]
    assert not violations, "imports against the layering:\n" + "\n".join(violations)


def test_the_check_catches_upward_and_sideways_imports():
    assert violates("pmatch_sfm.model.pmatch", "pmatch_sfm.sfm.tracks")
    assert violates("pmatch_sfm.matching.dense", "pmatch_sfm.training.loop")
    assert violates("pmatch_sfm.images", "pmatch_sfm.model.result")
    assert not violates("pmatch_sfm.sfm.reconstruct", "pmatch_sfm.matching.dense")
    assert not violates("pmatch_sfm.training.finetune", "pmatch_sfm.synthetic.rendering")
    assert violates("pmatch_sfm.synthetic.colmap_scenes", "pmatch_sfm.sfm.evaluate")
    assert violates("pmatch_sfm.sfm.reconstruct.run", "pmatch_sfm.cli.options")  # only the cli imports the cli
    assert not violates("pmatch_sfm.cli.reconstruct", "pmatch_sfm.sfm.reconstruct.config")
    assert not violates("pmatch_sfm.benchmarks.sfm_suite", "pmatch_sfm.sfm.reconstruct")
    assert not violates("pmatch_sfm.cli.benchmark", "pmatch_sfm.benchmarks.config")
    assert violates("pmatch_sfm.sfm.reconstruct.run", "pmatch_sfm.benchmarks.methods")  # nothing below runs them
    assert violates("pmatch_sfm.benchmarks.run", "pmatch_sfm.cli.options")
    assert "pmatch_sfm.model.spec" in imported_modules(PACKAGE / "sfm" / "reconstruct" / "config.py")
    assert "pmatch_sfm.matching.types" in imported_modules(PACKAGE / "sfm" / "tracks.py")
