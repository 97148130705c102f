"""House rules for the code: every module of the package under 450 lines, every function under
80, and no file imports another module's private name (``from jaxnav.x import _name``,
``import jaxnav._x``); a package's ``__init__`` may import its own submodules' names."""

import ast
import glob
import os

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PACKAGE = os.path.join(ROOT, "jaxnav")
MAX_MODULE_LINES = 450
MAX_FUNCTION_LINES = 80


def _package_files():
    return sorted(glob.glob(os.path.join(PACKAGE, "**", "*.py"), recursive=True))


def _python_files():
    """The package, the tests, benchmarks, tools, investigations and the command lines."""
    files = _package_files()
    for pattern in ("tests/**/*.py", "bench/**/*.py", "tools/**/*.py", "research/**/*.py", "*.py"):
        files += glob.glob(os.path.join(ROOT, pattern), recursive=True)
    return sorted(set(files))


def _rel(path):
    return os.path.relpath(path, ROOT).replace(os.sep, "/")


def _module_name(path):
    """``jaxnav/sim/env.py`` -> ``jaxnav.sim.env``; ``jaxnav/sim/__init__.py`` -> ``jaxnav.sim``."""
    return _rel(path)[:-3].replace("/", ".").removesuffix(".__init__")


def _long_functions(source: str, limit: int = MAX_FUNCTION_LINES):
    """``(name, first line, lines)`` of every function (methods and nested ones included) of
    ``source`` longer than ``limit`` lines, its decorators and docstring counted."""
    out = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            start = min([node.lineno] + [d.lineno for d in node.decorator_list])
            lines = node.end_lineno - start + 1
            if lines > limit:
                out.append((node.name, node.lineno, lines))
    return out


def _private(name: str) -> bool:
    return any(part.startswith("_") and not part.startswith("__") for part in name.split("."))


def _private_imports(source: str, module: str, is_package: bool):
    """``(line, what)`` of every import in ``source`` (the file of ``module``) of another
    module's private name or of a private module. Relative imports are resolved against
    ``module``; a package's ``__init__`` importing from its own submodules is allowed."""
    package = module if is_package else module.rpartition(".")[0]
    out = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names if a.name.startswith("jaxnav") and _private(a.name)]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[:len(package.split(".")) - (node.level - 1)]
                source_module = ".".join(base + ([node.module] if node.module else []))
            else:
                source_module = node.module or ""
            if not (source_module == "jaxnav" or source_module.startswith("jaxnav.")):
                continue
            own = is_package and source_module.startswith(module + ".")
            for a in node.names:
                target = f"{source_module}.{a.name}"
                if (_private(source_module) or _private(a.name)) and not own and source_module != module:
                    out.append((node.lineno, target))
    return out


def test_no_module_over_450_lines():
    long = {_rel(f): n for f in _package_files()
            if (n := len(open(f, encoding="utf-8").read().splitlines())) > MAX_MODULE_LINES}
    assert not long, f"modules over {MAX_MODULE_LINES} lines (split them by concern): {long}"


def test_no_function_over_80_lines():
    long = [f"{_rel(f)}:{line} {name} ({n} lines)" for f in _package_files()
            for name, line, n in _long_functions(open(f, encoding="utf-8").read())]
    assert not long, f"functions over {MAX_FUNCTION_LINES} lines (split them into named stages): {long}"


def test_no_import_of_another_modules_private_name():
    bad = []
    for f in _python_files():
        source = open(f, encoding="utf-8").read()
        for line, what in _private_imports(source, _module_name(f), f.endswith("__init__.py")):
            bad.append(f"{_rel(f)}:{line} imports {what}")
    assert not bad, "imports of private names across modules (make the name public):\n" + "\n".join(bad)


def test_the_walkers_see_what_they_look_for():
    body = "\n".join(f"    x = {i}" for i in range(79))
    assert _long_functions(f"def f():\n{body}\n") == []                      # 80 lines
    assert _long_functions(f"@decorator\ndef f():\n{body}\n") == [("f", 2, 81)]
    method = "\n".join(f"        x = {i}" for i in range(80))
    assert _long_functions(f"class C:\n    def m(self):\n{method}\n") == [("m", 2, 81)]
    bad = _private_imports("from jaxnav.sim.env import _draw, make\nimport jaxnav._launch\n"
                           "from jaxnav import _launch\nfrom ._helpers import x\nfrom .env import _y\n",
                           "jaxnav.sim.other", False)
    assert [w for _, w in bad] == ["jaxnav.sim.env._draw", "jaxnav._launch", "jaxnav._launch",
                                   "jaxnav.sim._helpers.x", "jaxnav.sim.env._y"]
    # a package's __init__ re-exporting its own submodules' names, and dunders, are fine
    assert _private_imports("from jaxnav.sim._impl import thing\nfrom ._impl import _other\n"
                            "from jaxnav.sim import __version__\n", "jaxnav.sim", True) == []
    assert _module_name(os.path.join(PACKAGE, "sim", "__init__.py")) == "jaxnav.sim"
