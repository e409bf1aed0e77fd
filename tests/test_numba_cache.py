"""The package's compiled kernels: numba taken from one place (``core.numba_cache``), every
cached kernel in the user's cache, none closing over another, numba imported only when a
kernel is first needed.

Whole runs (two identical ``relight`` and ``replay`` runs add no cache entry) are in
``test_extreme_values``; these read the source and the kernels themselves.
"""

import ast
import json
import os
import subprocess
import sys

import pytest

from conftest import ROOT

PACKAGE = ROOT / "ar_relight"
HOME = "core/numba_cache.py"
# Every module that makes kernels, and how a process gets them all: module-level kernels
# are its globals, factories are called.
KERNEL_SOURCES = {
    "lighting/kernels.py": "import ar_relight.lighting.kernels",
    "relight/kernels.py": "import ar_relight.relight.kernels",
    "render/kernels.py": "import ar_relight.render.kernels",
    "render/skybox.py": "import ar_relight.render.skybox",
    "world/sphere_truth.py": "import ar_relight.world.sphere_truth",
    "capture/merge.py": "from ar_relight.capture.merge import _kernel; _kernel()",
    "evaluate/vertex_truth.py": "from ar_relight.evaluate.vertex_truth import _kernels; _kernels()",
}


def _sources(root=PACKAGE):
    for path in sorted(root.rglob("*.py")):
        yield path.relative_to(root).as_posix(), ast.parse(path.read_text(), str(path))


def numba_imports(root=PACKAGE):
    """``file:line`` of every import of numba itself, outside :data:`HOME`."""
    out = []
    for rel, tree in _sources(root):
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            if rel != HOME and any(n.split(".")[0] == "numba" for n in names):
                out.append(f"{rel}:{node.lineno}")
    return out


def _is_jit(decorator):
    """``@njit``, ``@nb.njit(...)``, ``@jit`` and the like."""
    node = decorator.func if isinstance(decorator, ast.Call) else decorator
    name = node.attr if isinstance(node, ast.Attribute) else getattr(node, "id", "")
    return name in ("njit", "jit")


def nested_kernel_calls(root=PACKAGE):
    """``file:line name -> other`` for every kernel made inside a function that uses another
    kernel made in the same function (through the closure: a new cache entry every run)."""
    out = []
    for rel, tree in _sources(root):
        for outer in ast.walk(tree):
            if not isinstance(outer, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            inner = [f for f in ast.walk(outer) if f is not outer and isinstance(
                f, ast.FunctionDef) and any(_is_jit(d) for d in f.decorator_list)]
            names = {f.name for f in inner}
            for f in inner:
                used = {n.id for n in ast.walk(f) if isinstance(n, ast.Name)} & (names - {f.name})
                out += [f"{rel}:{f.lineno} {f.name} -> {u}" for u in sorted(used)]
    return out


def kernel_sources(root=PACKAGE):
    """Files that take numba from :data:`HOME` (so make kernels)."""
    return {rel for rel, tree in _sources(root) if rel != HOME and any(
        isinstance(n, ast.ImportFrom) and n.module == "ar_relight.core.numba_cache"
        for n in ast.walk(tree))}


def test_only_the_cache_module_imports_numba():
    assert numba_imports() == []


def test_no_kernel_made_in_a_function_uses_another_made_there():
    assert nested_kernel_calls() == []


def test_the_source_checks_catch_what_they_look_for(tmp_path):
    # The checkers themselves, on the pattern that grew the cache (a factory whose kernel
    # called its sibling) and on numba imported the old way.
    (tmp_path / "render").mkdir()
    (tmp_path / "render" / "c.py").write_text(
        "def _kernel():\n    import numba as nb\n\n    @nb.njit(cache=True)\n"
        "    def encode(x):\n        return x\n\n    @nb.njit(cache=True)\n"
        "    def composite(x):\n        return encode(x)\n\n    return composite\n")
    (tmp_path / "capture").mkdir()
    (tmp_path / "capture" / "m.py").write_text("def k():\n    from numba import njit\n")
    assert numba_imports(tmp_path) == ["capture/m.py:2", "render/c.py:2"]
    assert nested_kernel_calls(tmp_path) == ["render/c.py:9 composite -> encode"]


def test_every_file_that_makes_kernels_is_checked_below():
    assert kernel_sources() == set(KERNEL_SOURCES)


# Every dispatcher of the package alive once the kernels are made: where it caches, and the
# kernels its closure holds.
_INSPECT = """
import gc, json
from numba.core.caching import FunctionCache
from numba.core.dispatcher import Dispatcher
{loads}
found = {{f"{{d.py_func.__module__}}.{{d.py_func.__qualname__}}": d for d in gc.get_objects()
         if isinstance(d, Dispatcher) and d.py_func.__module__.startswith("ar_relight")}}
print(json.dumps({{name: {{
    "cache": d._cache.cache_path if isinstance(d._cache, FunctionCache) else None,
    "closes_over": [c.cell_contents.py_func.__name__ for c in d.py_func.__closure__ or ()
                    if isinstance(c.cell_contents, Dispatcher)]}} for name, d in found.items()}}))
"""


@pytest.mark.parametrize("source", sorted(KERNEL_SOURCES))
def test_every_cached_kernel_is_in_the_user_cache_and_closes_over_no_kernel(tmp_path, source):
    # Each file's kernels in a process of their own: whatever the order, where a kernel is
    # cached must not depend on another module having taken numba first.
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env["AR_RELIGHT_CACHE"] = str(tmp_path)
    code = _INSPECT.format(loads=KERNEL_SOURCES[source])
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True,
                       text=True, check=True)
    kernels = json.loads(r.stdout)
    module = "ar_relight." + source[:-3].replace("/", ".")
    cached = {k: v["cache"] for k, v in kernels.items() if v["cache"] is not None}
    assert any(k.startswith(module + ".") for k in cached), sorted(kernels)
    root = str(tmp_path / "numba") + os.sep
    assert {k: p for k, p in cached.items() if not p.startswith(root)} == {}
    assert {k: v["closes_over"] for k, v in kernels.items() if v["closes_over"]} == {}


def test_importing_the_package_or_building_the_help_imports_no_numba():
    code = ("import contextlib, io, sys\n"
            "import ar_relight.capture, ar_relight.lighting.grid, "
            "ar_relight.evaluate.vertex_truth\n"
            "import ar_relight.render, ar_relight.pipeline.live, ar_relight.pipeline.replay\n"
            "from ar_relight.cli import main\n"
            "for cmd in ([], ['replay'], ['live'], ['relight'], ['capture']):\n"
            "    with contextlib.redirect_stdout(io.StringIO()), contextlib.suppress("
            "SystemExit):\n"
            "        main([*cmd, '--help'])\n"
            "print('numba' in sys.modules)")
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                       check=True)
    assert r.stdout.strip() == "False"
