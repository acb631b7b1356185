"""The layering rules of docs/architecture.md, checked over the source as its grep commands do.

contract (tumblerlab/, outside app/)  <-  wings (tracking, sim, compare)  <-  roof (tumblerlab/app)

A rule that fails names the file, the line and the import that breaks it.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
WINGS = ("tracking", "sim", "compare")
IMPORT = re.compile(r"^\s*(?:from|import)\s+([A-Za-z_][\w.]*)", re.M)


def _sources(folder: Path, exclude: tuple[str, ...] = ()):
    for path in sorted(folder.rglob("*.py")):
        rel = path.relative_to(ROOT).as_posix()
        if not any(rel.startswith(e) for e in exclude):
            yield path, rel


def _imports(path: Path):
    """(line number, imported module) of every absolute import in a file."""
    text = path.read_text(encoding="utf-8")
    for match in IMPORT.finditer(text):
        yield text.count("\n", 0, match.start()) + 1, match.group(1)


def _top(module: str) -> str:
    return module.split(".")[0]


def _violations(folder, forbidden, exclude=()):
    return [f"{rel}:{line}: imports {mod}" for path, rel in _sources(ROOT / folder, exclude)
            for line, mod in _imports(path) if forbidden(mod)]


@pytest.mark.parametrize("wing", WINGS)
def test_no_wing_imports_another_wing_or_the_roof(wing):
    others = set(WINGS) - {wing}
    bad = _violations(wing, lambda m: _top(m) in others or m.startswith("tumblerlab.app"))
    assert not bad, "\n".join(bad)


def test_the_contract_imports_no_wing_and_no_roof():
    bad = _violations("tumblerlab", lambda m: _top(m) in WINGS or m.startswith("tumblerlab.app"),
                      exclude=("tumblerlab/app/",))
    assert not bad, "\n".join(bad)


def test_pipelines_import_no_cli():
    def is_cli(m):
        return m.startswith("tumblerlab.app.cli")

    bad = _violations("tumblerlab/app/pipelines", is_cli)
    text_bad = [rel for path, rel in _sources(ROOT / "tumblerlab/app/pipelines")
                if re.search(r"^\s*from\s+\.\.cli\b", path.read_text(), re.M)]
    assert not bad + text_bad, "\n".join(bad + text_bad)


def test_no_test_imports_a_file_under_bench():
    pattern = re.compile(r"(spec_from_file_location|run_path|import_module)\([^)]*bench"
                         r"|sys\.path\.\w+\([^)]*bench|^\s*(from|import)\s+bench\b", re.M)
    bad = [rel for path, rel in _sources(ROOT / "tests")
           if pattern.search(path.read_text(encoding="utf-8"))]
    assert not bad, "tests that load bench/ files: " + ", ".join(bad)


def test_every_module_has_its_line_in_architecture_md():
    doc = (ROOT / "docs" / "architecture.md").read_text(encoding="utf-8")
    missing = []
    for folder in ("tumblerlab", *WINGS):
        for path, rel in _sources(ROOT / folder):
            if path.name in ("__init__.py", "__main__.py"):
                continue
            if f"`{rel}`" not in doc:
                missing.append(rel)
    assert not missing, "docs/architecture.md says nothing of: " + ", ".join(missing)


def test_the_rules_catch_a_violation(tmp_path):
    """The checker itself can fail: a wing importing another wing is found."""
    fake = tmp_path / "fake.py"
    fake.write_text("import numpy\nfrom compare.stats import x\n    from tracking import y\n")
    found = [(line, mod) for line, mod in _imports(fake)]
    assert (2, "compare.stats") in found and (3, "tracking") in found
