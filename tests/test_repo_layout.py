"""The folders around the package import it, and it imports none of them: no import cycle between
the repository's folders, lazy imports included, read from the source with `ast`."""
from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SCRIPT_FOLDERS = ("benchmarks", "experiments", "scripts", "examples")


def _imported(path: Path) -> set[str]:
    """The top-level names every import statement of `path` reaches, at any depth."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names


def test_the_package_imports_no_folder_of_the_repository() -> None:
    outside = {"tests", "helpers", *SCRIPT_FOLDERS}
    outside |= {p.stem for folder in SCRIPT_FOLDERS for p in (REPO / folder).glob("*.py")}
    offenders = {str(p.relative_to(REPO)): sorted(_imported(p) & outside)
                 for p in (REPO / "litematch_sdk").rglob("*.py") if _imported(p) & outside}
    assert offenders == {}


def test_experiments_scripts_and_examples_import_no_sibling_script() -> None:
    """A script shares code through the package, never by importing another script (which works
    only when run from its own folder, and is how import cycles between scripts begin)."""
    for folder in ("experiments", "scripts", "examples"):
        siblings = {p.stem for p in (REPO / folder).glob("*.py")}
        for path in (REPO / folder).glob("*.py"):
            assert not _imported(path) & (siblings - {path.stem}), path.relative_to(REPO)
