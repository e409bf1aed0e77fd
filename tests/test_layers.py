"""The layer rule, read from the source: a stage imports only ``core`` and earlier stages.

Every import statement counts, at module level or inside a function (a lazy import is still a
dependency). ``pipeline`` sees every stage; ``bench`` and ``cli`` see everything; ``world``
(the stand-in world that makes recordings) is no stage, and no stage may import it.
``evaluate`` (the evaluation against the truth) is no stage either: it sees every stage, and
only ``bench`` and ``cli`` may import it. Within ``cli``, only the bench command imports
``bench`` (the parser reads the benchmarks' names from ``bench.registry``). And no module
imports, even lazily, a module that imports it back: no import circle.
"""

import ast

from conftest import ROOT

PACKAGE = ROOT / "ar_relight"
# The data flow, earliest first (docs/ARCHITECTURE.md, "Packages and what they may import").
STAGES = ("core", "objects", "tracking", "capture", "envmap", "lighting", "prt", "relight",
          "render", "sinks", "pipeline")
# Not stages: what each may import besides itself.
OUTSIDE = {"world": {"core", "objects", "tracking"},
           "evaluate": set(STAGES),
           "bench": set(STAGES) | {"world", "evaluate"},
           "cli": set(STAGES) | {"world", "bench", "evaluate"},
           "__main__": {"cli"}}


def _imports(path):
    """Top-level ar_relight packages that the file imports, with the line of each."""
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        names = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module == "ar_relight":
            names = [f"ar_relight.{a.name}" for a in node.names if not a.name.startswith("__")]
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


def test_evaluate_sees_the_stages_and_only_bench_and_cli_see_it(tmp_path):
    (tmp_path / "evaluate").mkdir()
    (tmp_path / "evaluate" / "x.py").write_text(
        "import ar_relight.pipeline\nfrom ar_relight import world\n"
        "def f():\n    from ar_relight.bench import timing\n    import ar_relight.cli\n")
    for package in ("pipeline", "world", "bench", "cli"):
        (tmp_path / package).mkdir()
        (tmp_path / package / "y.py").write_text("from ar_relight.evaluate import evaluate\n")
    assert violations(tmp_path) == ["evaluate/x.py:2: evaluate imports world",
                                    "evaluate/x.py:4: evaluate imports bench",
                                    "evaluate/x.py:5: evaluate imports cli",
                                    "pipeline/y.py:1: pipeline imports evaluate",
                                    "world/y.py:1: world imports evaluate"]


# Within cli, where ar_relight.bench may be imported: a package cli/ keeps the bench command in
# cli/bench.py, and its parser (cli/__init__.py or cli/main.py) reads only the benchmarks' names
# (bench.registry); a single module cli.py, only in its bench command (_cmd_bench) and, for the
# names, anywhere.
BENCH = "ar_relight.bench"
BENCH_NAMES = "ar_relight.bench.registry"
BENCH_COMMAND = {"cli/bench.py": None, "cli.py": "_cmd_bench"}
PARSER = ("cli.py", "cli/__init__.py", "cli/main.py")


def _absolute(node, rel):
    """The dotted module of an ImportFrom in the file at ``rel`` (relative to the package)."""
    if not node.level:
        return node.module or ""
    here = ["ar_relight", *rel.split("/")[:-1]]
    base = here[: len(here) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _imported(tree, rel):
    """(dotted name, line, enclosing top-level function or None) of every import in a tree;
    ``from m import x`` gives ``m.x`` (a module or a name in it)."""
    def walk(node, func):
        for child in ast.iter_child_nodes(node):
            f = func
            if func is None and isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                f = child.name
            if isinstance(child, ast.Import):
                for a in child.names:
                    yield a.name, child.lineno, f
            elif isinstance(child, ast.ImportFrom):
                module = _absolute(child, rel)
                for a in child.names:
                    yield f"{module}.{a.name}", child.lineno, f
            yield from walk(child, f)

    yield from walk(tree, None)


def cli_bench_imports(root=PACKAGE):
    """``file:line name`` of every import of ``ar_relight.bench`` in ``cli`` outside the bench
    command (and, for ``bench.registry``, outside the parser too)."""
    out = []
    paths = [root / "cli.py"] if (root / "cli.py").is_file() else []
    paths += sorted((root / "cli").rglob("*.py")) if (root / "cli").is_dir() else []
    for path in paths:
        rel = path.relative_to(root).as_posix()
        for name, line, func in _imported(ast.parse(path.read_text(), str(path)), rel):
            if name != BENCH and not name.startswith(BENCH + "."):
                continue
            if rel in BENCH_COMMAND and BENCH_COMMAND[rel] in (None, func):
                continue
            if rel in PARSER and (name == BENCH_NAMES or name.startswith(BENCH_NAMES + ".")):
                continue
            out.append(f"{rel}:{line}: {name}")
    return out


def test_only_the_bench_command_imports_bench():
    assert cli_bench_imports() == []


def test_the_bench_rule_catches_another_command(tmp_path):
    # Both forms of cli: one module, and a package with a module per command.
    (tmp_path / "cli.py").write_text(
        "from ar_relight.bench.registry import BENCHMARKS\n"
        "def _cmd_bench(a):\n    from ar_relight.bench import run_benchmark\n"
        "def _cmd_replay(a):\n    from ar_relight.bench.replay import evaluate\n")
    (tmp_path / "cli").mkdir()
    (tmp_path / "cli" / "__init__.py").write_text("from ar_relight.bench import registry\n")
    (tmp_path / "cli" / "bench.py").write_text("from ar_relight.bench import run_benchmark\n")
    (tmp_path / "cli" / "main.py").write_text("from ar_relight import bench\n")
    (tmp_path / "cli" / "replay.py").write_text("def f():\n    from ..bench import timing\n")
    assert cli_bench_imports(tmp_path) == ["cli.py:5: ar_relight.bench.replay.evaluate",
                                           "cli/main.py:1: ar_relight.bench",
                                           "cli/replay.py:2: ar_relight.bench.timing"]


def _module_name(path, root):
    parts = list(path.relative_to(root.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _module_graph(root=PACKAGE):
    """Module -> the project's modules it imports (every statement, lazy ones too; a name
    imported from a package counts as its module where it is one). A module's own parent
    packages are left out: Python runs them first whatever the module imports."""
    paths = {_module_name(p, root): p for p in root.rglob("*.py")}
    graph = {}
    for name, path in paths.items():
        here = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
        out = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    base = ".".join(here[: len(here) - node.level + 1] + ([base] if base else []))
                targets = [base] + [f"{base}.{a.name}" for a in node.names]
            else:
                continue
            out |= {t for t in targets if t in paths and t != name
                    and not name.startswith(t + ".")}
        graph[name] = out
    return graph


def circles(graph):
    """The import circles of ``graph`` (module -> modules it imports): each strongly connected
    set of more than one module, sorted (Tarjan's algorithm, iterative)."""
    index, low, stack, on, found, counter = {}, {}, [], set(), [], [0]
    for start in sorted(graph):
        if start in index:
            continue
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = counter[0]
        counter[0] += 1
        stack.append(start)
        on.add(start)
        while work:
            node, children = work[-1]
            for child in children:
                if child not in index:
                    index[child] = low[child] = counter[0]
                    counter[0] += 1
                    stack.append(child)
                    on.add(child)
                    work.append((child, iter(sorted(graph[child]))))
                    break
                if child in on:
                    low[node] = min(low[node], index[child])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[node])
                if low[node] == index[node]:
                    group = []
                    while True:
                        m = stack.pop()
                        on.discard(m)
                        group.append(m)
                        if m == node:
                            break
                    if len(group) > 1:
                        found.append(sorted(group))
    return sorted(found)


def test_no_import_circle():
    assert circles(_module_graph()) == []


def test_the_circle_check_finds_a_lazy_circle(tmp_path):
    pkg = tmp_path / "ar_relight"
    (pkg / "capture").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "capture" / "__init__.py").write_text("")
    (pkg / "capture" / "a.py").write_text("from ar_relight.capture import b\n")
    (pkg / "capture" / "b.py").write_text("def f():\n    from . import c\n")
    (pkg / "capture" / "c.py").write_text("import ar_relight.capture.a\n")
    (pkg / "capture" / "d.py").write_text("from ar_relight.capture.a import x\n")
    assert circles(_module_graph(pkg)) == [["ar_relight.capture.a", "ar_relight.capture.b",
                                            "ar_relight.capture.c"]]
