"""The package's layers: every import of a jaxnav module (function-level ones included) points
down the layer order of LAYERS below (README.md's "How it fits together" draws it), no two
files import each other in a circle, and the simulator imports without flax or optax."""

import ast
import os
import subprocess
import sys

ROOT = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "jaxnav")

# lowest first; a module imports from its own package and from lower layers only (two packages
# of one layer never import each other, except the pairs in ORDERED)
LAYERS = [
    {"jaxnav.launch", "jaxnav.files", "jaxnav.checkpoint", "jaxnav.plots"},   # utilities
    {"jaxnav.sim"},
    {"jaxnav.policies", "jaxnav.nets"},                                      # parallel: neither imports the other
    {"jaxnav.methods"},
    {"jaxnav.config", "jaxnav.config_sections", "jaxnav.config_compat"},
    {"jaxnav.cli_args"},
    {"jaxnav.learn"},
    {"jaxnav.evaluate"},
    {"jaxnav.study"},
    {"jaxnav"},                                                              # the package's lazy facade
]
# (importer, imported) inside one layer: config -> config_sections -> config_compat
ORDERED = {("jaxnav.config", "jaxnav.config_compat"), ("jaxnav.config", "jaxnav.config_sections"),
           ("jaxnav.config_sections", "jaxnav.config_compat")}
# function-level imports of jaxnav modules, each for an optional dependency
OPTIONAL = {("jaxnav.sim", "jaxnav.sim.gymnax_env")}


def _modules():
    out = {}
    for dirpath, _, files in os.walk(ROOT):
        for f in files:
            if f.endswith(".py"):
                path = os.path.join(dirpath, f)
                rel = os.path.relpath(path, os.path.dirname(ROOT))[:-3].replace(os.sep, ".")
                out[rel.removesuffix(".__init__")] = path
    return out


MODULES = _modules()


def _target(module: str, name: str | None) -> str:
    """The module an import binds: ``from X import name`` is module ``X.name`` when that is a file."""
    if name and f"{module}.{name}" in MODULES:
        return f"{module}.{name}"
    return module


def _edges():
    """``(importer, imported, function_level)`` for every import of a jaxnav module."""
    edges = []
    for mod, path in MODULES.items():
        tree = ast.parse(open(path).read())
        top = {id(n) for n in tree.body}
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module and \
                    (node.module == "jaxnav" or node.module.startswith("jaxnav.")):
                for alias in node.names:
                    edges.append((mod, _target(node.module, alias.name), id(node) not in top))
            elif isinstance(node, ast.Import):
                for alias in node.names:
                    if alias.name.startswith("jaxnav"):
                        edges.append((mod, alias.name, id(node) not in top))
    return edges


def _group(mod: str) -> tuple[int, str]:
    """``(layer index, package)`` of a module: the longest layer entry that prefixes it."""
    best = None
    for i, layer in enumerate(LAYERS):
        for pkg in layer:
            if (mod == pkg or mod.startswith(pkg + ".")) and (best is None or len(pkg) > len(best[1])):
                best = (i, pkg)
    assert best is not None, f"{mod} belongs to no layer: add it to LAYERS"
    return best


EDGES = _edges()


def test_every_module_belongs_to_a_layer():
    for mod in MODULES:
        _group(mod)


def test_imports_point_down_the_layers():
    bad = []
    for a, b, _ in EDGES:
        (la, pa), (lb, pb) = _group(a), _group(b)
        if pa == pb:
            continue
        if lb > la or (lb == la and (pa, pb) not in ORDERED):
            bad.append(f"{a} -> {b} (layer {la} {pa} imports layer {lb} {pb})")
    assert not bad, "imports against the layer order:\n" + "\n".join(bad)


def test_no_import_circles_between_files():
    graph = {}
    for a, b, _ in EDGES:
        if a != b:
            graph.setdefault(a, set()).add(b)
    state, cycles = {}, []

    def visit(node, stack):
        state[node] = "open"
        stack.append(node)
        for nxt in graph.get(node, ()):
            if state.get(nxt) == "open":
                cycles.append(stack[stack.index(nxt):] + [nxt])
            elif nxt not in state:
                visit(nxt, stack)
        stack.pop()
        state[node] = "done"

    for node in sorted(graph):
        if node not in state:
            visit(node, [])
    assert not cycles, "import circles:\n" + "\n".join(" -> ".join(c) for c in cycles)


def test_function_level_imports_only_for_optional_dependencies():
    inner = sorted({(a, b) for a, b, fn in EDGES if fn} - OPTIONAL)
    assert not inner, f"function-level imports of jaxnav modules (import at the top instead): {inner}"


def test_the_walker_sees_a_bad_edge():
    # the checks above rely on _group and _target: a simulator module importing learn is caught
    assert _group("jaxnav.sim.env")[0] < _group("jaxnav.learn.run")[0]
    assert _target("jaxnav.sim", "layout") == "jaxnav.sim.layout"
    assert _target("jaxnav.sim", "make") == "jaxnav.sim"


def test_the_simulator_imports_without_flax_or_optax():
    code = ("import sys, jax, jaxnav.sim; env = jaxnav.sim.make('four_way'); "
            "bad = [m for m in ('flax', 'optax', 'gymnax', 'jaxnav.nets', 'jaxnav.learn') if m in sys.modules]; "
            "assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)
