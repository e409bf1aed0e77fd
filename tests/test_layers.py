"""The layer rule, read from the source: a stage imports only ``core`` and earlier stages.

Every import statement counts, at module level or inside a function (a lazy import is still a
dependency). ``pipeline`` sees every stage; ``bench`` and ``cli`` see everything; ``world``
(the stand-in world that makes recordings) is no stage, and no stage may import it.
"""

import ast

from conftest import ROOT

PACKAGE = ROOT / "ar_relight"
# The data flow, earliest first (docs/ARCHITECTURE.md, "Packages and what they may import").
STAGES = ("core", "objects", "tracking", "capture", "envmap", "lighting", "prt", "relight",
          "render", "sinks", "pipeline")
# Not stages: what each may import besides itself.
OUTSIDE = {"world": {"core", "objects", "tracking"},
           "bench": set(STAGES) | {"world"},
           "cli": set(STAGES) | {"world", "bench"},
           "__main__": {"cli"}}


def _imports(path):
    """Top-level ar_relight packages that the file imports, with the line of each."""
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        names = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        for name in names:
            parts = name.split(".")
            if parts[0] == "ar_relight" and len(parts) > 1:
                yield parts[1], node.lineno


def allowed(package):
    if package in STAGES:
        return set(STAGES[: STAGES.index(package) + 1])
    return OUTSIDE[package] | {package}


def violations(root=PACKAGE):
    out = []
    for path in sorted(root.rglob("*.py")):
        rel = path.relative_to(root)
        package = rel.parts[0] if len(rel.parts) > 1 else rel.stem
        if package == "__init__":
            continue  # ar_relight/__init__.py: the version only
        for target, line in _imports(path):
            if target not in allowed(package):
                out.append(f"{rel}:{line}: {package} imports {target}")
    return out


def test_every_package_is_placed():
    found = {p.name for p in PACKAGE.iterdir() if p.is_dir() and (p / "__init__.py").exists()}
    found |= {p.stem for p in PACKAGE.glob("*.py") if p.stem != "__init__"}
    assert found == set(STAGES) | set(OUTSIDE)


def test_no_stage_imports_a_later_one():
    assert violations() == []


def test_the_rule_catches_a_later_import(tmp_path):
    # The checker itself, on a tree that breaks the rule (lazily, inside a function).
    (tmp_path / "capture").mkdir()
    (tmp_path / "capture" / "x.py").write_text("def f():\n    from ar_relight.relight import y\n")
    (tmp_path / "relight").mkdir()
    (tmp_path / "relight" / "y.py").write_text("import ar_relight.world.room\n")
    assert violations(tmp_path) == ["capture/x.py:2: capture imports relight",
                                    "relight/y.py:1: relight imports world"]
