"""The import rule of the package layers, read from the source (ast, nothing imported).

Layers, lowest first (a module imports only its own layer or lower ones)::

    0  totalcap.sim.core, totalcap.humanoid_models (data), the package roots totalcap, totalcap.sim
    1  totalcap.sim.formats
    2  totalcap.sim.preprocess | totalcap.sim.studio   (siblings: neither imports the other)
    3  totalcap.estimator       (reads sequences through the preprocessing; never the studio)
    4  totalcap.cli

Every import counts for the layer rule, also those inside functions (lazy imports), and
no import cycle between modules may close, whether through module-level or lazy imports.
"""
from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
FOLDERS = {"sim": "totalcap.sim", "estimator": "totalcap.estimator", "cli": "totalcap.cli",
           "humanoid_models": "totalcap.humanoid_models"}

# (module prefix, layer, group): the longest matching prefix wins; the group tells siblings apart
LAYERS = [
    ("totalcap.sim.core", 0, "core"),
    ("totalcap.humanoid_models", 0, "data"),
    ("totalcap.sim.formats", 1, "formats"),
    ("totalcap.sim.studio", 2, "studio"),
    ("totalcap.sim.preprocess", 2, "preprocess"),
    ("totalcap.estimator", 3, "estimator"),
    ("totalcap.cli", 4, "cli"),
    ("totalcap.sim", 0, "root"),      # the package __init__ only (headless rendering default, version)
    ("totalcap", 0, "root"),
]


def _modules() -> dict[str, Path]:
    """Every module of the four folders: dotted name -> file."""
    out = {}
    for folder, pkg in FOLDERS.items():
        for f in sorted((REPO / folder).rglob("*.py")):
            parts = list(f.relative_to(REPO / folder).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join([pkg] + parts)] = f
    return out


MODULES = _modules()


def layer_of(module: str) -> tuple[int, str]:
    for prefix, layer, group in LAYERS:
        if module == prefix or module.startswith(prefix + "."):
            return layer, group
    raise KeyError(module)


def _resolve(name: str) -> str:
    """The module a dotted import name runs: the longest prefix that is one of ours."""
    while name not in MODULES and "." in name:
        name = name.rsplit(".", 1)[0]
    return name


def _is_package(module: str) -> bool:
    return MODULES[module].name == "__init__.py"


class _Imports(ast.NodeVisitor):
    """``(target module, line, lazy)`` of every ``totalcap`` import of one module."""

    def __init__(self, module: str):
        self.module = module
        self.found: list[tuple[str, int, bool]] = []
        self.depth = 0

    def visit_FunctionDef(self, node):
        self.depth += 1
        self.generic_visit(node)
        self.depth -= 1

    visit_AsyncFunctionDef = visit_FunctionDef
    visit_Lambda = visit_FunctionDef

    def _add(self, name: str, line: int):
        if name == "totalcap" or name.startswith("totalcap."):
            self.found.append((_resolve(name), line, self.depth > 0))

    def visit_Import(self, node):
        for a in node.names:
            self._add(a.name, node.lineno)

    def visit_ImportFrom(self, node):
        base = node.module or ""
        if node.level:
            pkg = self.module if _is_package(self.module) else self.module.rsplit(".", 1)[0]
            for _ in range(node.level - 1):
                pkg = pkg.rsplit(".", 1)[0]
            base = f"{pkg}.{base}" if base else pkg
        for a in node.names:
            full = f"{base}.{a.name}"
            self._add(full if full in MODULES else base, node.lineno)


def _imports() -> dict[str, list[tuple[str, int, bool]]]:
    out = {}
    for mod, path in MODULES.items():
        v = _Imports(mod)
        v.visit(ast.parse(path.read_text(), str(path)))
        out[mod] = v.found
    return out


IMPORTS = _imports()


def test_every_module_has_a_layer():
    assert len(MODULES) > 50
    unknown = [m for m in MODULES if not any(m == p or m.startswith(p + ".") for p, _, _ in LAYERS)]
    assert not unknown


def _violations(imports=None) -> dict[tuple[str, str], str]:
    bad = {}
    for mod, found in (IMPORTS if imports is None else imports).items():
        lm, gm = layer_of(mod)
        for target, line, lazy in found:
            lt, gt = layer_of(target)
            how = "lazy import" if lazy else "import"
            where = f"{MODULES[mod].relative_to(REPO) if mod in MODULES else mod}:{line}"
            if lt > lm:
                bad[mod, target] = f"{where}: {mod} (layer {lm}, {gm}) has an upward {how} of {target} (layer {lt}, {gt})"
            elif lm == 3 and gt == "studio":
                bad[mod, target] = f"{where}: {mod} (estimator) has a {how} of the studio's {target}"
            elif lt == lm == 2 and gt != gm:
                bad[mod, target] = f"{where}: {mod} ({gm}) has a sideways {how} of {target} ({gt})"
    return bad


def test_no_module_imports_a_higher_layer_or_a_sibling():
    bad = _violations()
    assert not bad, "layer rule broken:\n" + "\n".join(msg for _, msg in sorted(bad.items()))


def _sccs(graph: dict[str, list[str]]) -> list[list[str]]:
    """The strongly connected components of more than one node (Tarjan), each sorted."""
    index, low, stack, on, comps = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                comps.append(sorted(comp))

    for m in sorted(graph):
        if m not in index:
            visit(m)
    return comps


def _cycles(lazy: bool) -> list[list[str]]:
    """Import cycles between our modules (module-level imports, plus lazy ones with ``lazy``)."""
    return _sccs({m: sorted({t for t, _, lz in found if (lazy or not lz) and t != m and t in MODULES})
                  for m, found in IMPORTS.items()})


def test_the_checks_find_what_they_look_for():
    """The rule and the cycle search on made-up imports (a check finding nothing passes everything)."""
    fake = {"totalcap.sim.formats.bvh": [("totalcap.sim.studio.humanoid", 3, True)],
            "totalcap.sim.studio.humanoid": [("totalcap.estimator.pvh", 5, False)],
            "totalcap.cli.demo": [("totalcap.estimator.model", 1, False)],
            "totalcap.estimator.evaluate": [("totalcap.sim.preprocess.streams", 2, True),
                                            ("totalcap.sim.studio.generate", 4, True)],
            "totalcap.sim.preprocess.streams": [("totalcap.sim.studio.imu", 6, False)]}
    assert set(_violations(fake)) == {("totalcap.sim.formats.bvh", "totalcap.sim.studio.humanoid"),
                                      ("totalcap.sim.studio.humanoid", "totalcap.estimator.pvh"),
                                      ("totalcap.estimator.evaluate", "totalcap.sim.studio.generate"),
                                      ("totalcap.sim.preprocess.streams", "totalcap.sim.studio.imu")}
    assert _sccs({"a": ["b"], "b": ["c"], "c": ["a"], "d": ["a"]}) == [["a", "b", "c"]]
    assert _sccs({"a": ["b"], "b": []}) == []


def test_no_import_cycles_at_module_level():
    cycles = _cycles(lazy=False)
    assert not cycles, "import cycles (module level):\n" + "\n".join(" <-> ".join(c) for c in cycles)


def test_no_import_cycles_through_lazy_imports():
    cycles = _cycles(lazy=True)
    assert not cycles, "import cycles (lazy imports included):\n" + "\n".join(" <-> ".join(c) for c in cycles)


def test_the_scanner_sees_imports():
    """The scan itself finds known imports (a scanner finding nothing would pass everything)."""
    assert ("totalcap.sim.core.camera", False) in {(t, lz) for t, _, lz in IMPORTS["totalcap.estimator.pvh"]}
    # cli/__init__.py imports its commands by name at run time: not an import statement
    assert ("totalcap.sim.core.errors", True) in {(t, lz) for t, _, lz in IMPORTS["totalcap.cli"]}
    assert layer_of("totalcap.sim.formats.bvh") == (1, "formats")
