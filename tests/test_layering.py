"""Which packages may import which: the layers of the design, checked on the source.

``ace_plug`` (the plug-ins) <- ``integrations.common`` (the runtime the agents share) <- the
agents <- the study runner and the analysis; the adapters to other libraries
(``ace_plug/sb3/``, its former name ``integrations/sb3_ace.py``, ``integrations/torchrl_ace.py``)
import only ``ace_plug``, and ``ace_plug``'s core imports no optional adapter (``import
ace_plug`` works without their libraries). Every
``import`` counts, also one inside a function (a lazy import still ties two modules
together), and no module may reach itself through its imports (no circle).

The graph is read with :mod:`ast`, nothing is imported; the rules are checked again on a copy
of the tree with a planted upward import, so a rule that can no longer fail fails here.
"""

from __future__ import annotations

import ast
import shutil
from collections.abc import Iterable
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("ace_plug", "integrations")

#: The adapters to other libraries: they import ace_plug and their library, nothing of integrations
#: (a package counts with its submodules). ``integrations.sb3_ace`` re-exports ``ace_plug.sb3``.
ADAPTERS = ("ace_plug.sb3", "integrations.sb3_ace", "integrations.torchrl_ace")

#: Upward imports of the training runtime into the analysis that are known and not yet gone.
#: The test fails on any other one, and when one of these disappears (then delete it here).
#: None is left: the end-of-run figures come through a hook (integrations.common.runtime.console.Figures).
KNOWN_RUNTIME_TO_ANALYSIS: frozenset[tuple[str, str]] = frozenset()


def _module_name(root: Path, path: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def import_graph(root: Path, packages: Iterable[str] = PACKAGES) -> dict[str, set[str]]:
    """``{module: modules of the tree it imports}``, every import statement included."""
    files = {_module_name(root, p): p for pkg in packages for p in sorted((root / pkg).rglob("*.py"))}

    def resolve(name: str) -> str | None:
        parts = name.split(".")
        for k in range(len(parts), 0, -1):
            if ".".join(parts[:k]) in files:
                return ".".join(parts[:k])
        return None

    graph: dict[str, set[str]] = {}
    for module, path in files.items():
        targets: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.Import):
                targets.update(t for a in node.names if (t := resolve(a.name)))
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    here = module.split(".") if path.name == "__init__.py" else module.split(".")[:-1]
                    here = here[: len(here) - node.level + 1]
                    base = ".".join(here + ([node.module] if node.module else []))
                for a in node.names:
                    target = resolve(f"{base}.{a.name}") or resolve(base)
                    if target:
                        targets.add(target)
        targets.discard(module)
        graph[module] = targets
    return graph


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(found)


def violations(graph: dict[str, set[str]]) -> dict[str, set[tuple[str, str]]]:
    """Each rule's offending ``(importer, imported)`` pairs."""
    def edges(where: str) -> set[tuple[str, str]]:
        return {(m, t) for m, ts in graph.items() if m == where or m.startswith(where + ".") for t in ts}

    def within(m: str, where: str) -> bool:
        return m == where or m.startswith(where + ".")

    agents = {m for m in graph if m.count(".") == 1 and m.startswith("integrations.")
              and m not in ("integrations.common", "integrations.analysis", "integrations.study")}
    runtime = edges("integrations.common")
    return {
        "ace_plug imports integrations": {e for e in edges("ace_plug") if e[1].startswith("integrations")},
        "an adapter imports integrations": {e for a in ADAPTERS for e in edges(a) if e[1].startswith("integrations")},
        "ace_plug's core imports an adapter": {e for e in edges("ace_plug") if not any(within(e[0], a) for a in ADAPTERS)
                                               and any(within(e[1], a) for a in ADAPTERS)},
        "the runtime imports an agent": {e for e in runtime if e[1] in agents},
        "the runtime imports the analysis": {e for e in runtime if e[1].startswith("integrations.analysis")}
        - KNOWN_RUNTIME_TO_ANALYSIS,
    }


def test_no_import_circle_anywhere() -> None:
    assert circles(import_graph(ROOT)) == []


def test_the_layers_hold() -> None:
    graph = import_graph(ROOT)
    assert {rule: pairs for rule, pairs in violations(graph).items() if pairs} == {}
    still = {e for e in KNOWN_RUNTIME_TO_ANALYSIS if e[1] in graph.get(e[0], set())}
    assert still == KNOWN_RUNTIME_TO_ANALYSIS, f"gone, delete from KNOWN_RUNTIME_TO_ANALYSIS: {KNOWN_RUNTIME_TO_ANALYSIS - still}"


@pytest.fixture(scope="module")
def planted_tree(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("tree")
    for pkg in PACKAGES:
        shutil.copytree(ROOT / pkg, root / pkg, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    return root


def _plant(root: Path, module: str, line: str) -> None:
    path = root.joinpath(*module.split(".")).with_suffix(".py")
    path.write_text(path.read_text() + f"\n\ndef _planted():\n    {line}\n")


@pytest.mark.parametrize(("module", "line", "rule"), [
    ("ace_plug.entropy", "import integrations.sac_ace", "ace_plug imports integrations"),
    ("integrations.sb3_ace", "from integrations.common import loop", "an adapter imports integrations"),
    ("ace_plug.sb3.callback", "from integrations.common import loop", "an adapter imports integrations"),
    ("ace_plug.ace", "from ace_plug.sb3 import ACESAC", "ace_plug's core imports an adapter"),
    ("integrations.common.buffer", "from integrations import td3_ace", "the runtime imports an agent"),
    ("integrations.common.runlog", "from integrations.analysis import report", "the runtime imports the analysis"),
])
def test_a_planted_upward_import_fails_its_rule(planted_tree: Path, module: str, line: str, rule: str) -> None:
    before = (planted_tree / Path(*module.split("."))).with_suffix(".py").read_text()
    try:
        _plant(planted_tree, module, line)
        assert violations(import_graph(planted_tree))[rule], rule
    finally:
        (planted_tree / Path(*module.split("."))).with_suffix(".py").write_text(before)


def test_a_planted_circle_is_found(planted_tree: Path) -> None:
    path = planted_tree / "ace_plug" / "presets.py"
    before = path.read_text()
    try:
        _plant(planted_tree, "ace_plug.presets", "from ace_plug.ace import ACE")  # presets is a leaf: ace imports it
        assert any({"ace_plug.ace", "ace_plug.presets"} <= set(c) for c in circles(import_graph(planted_tree)))
    finally:
        path.write_text(before)
