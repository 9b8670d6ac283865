"""The layers of the code base (docs/architecture.md), checked on the source alone.

Every ``.py`` under navsafe/, centaur/, curation/ and leaderboard/ is parsed (nothing is
imported); every ``import`` / ``from ... import`` anywhere in it (module level, inside functions,
under ``if TYPE_CHECKING``), relative ones resolved, and every ``importlib.import_module("...")`` /
``__import__("...")`` with a literal name counts as an import. A module may import its own layer
and those below it; the plugin packages may import navsafe and themselves, never each other; navsafe
never names a plugin package, not even as a ``"module:attr"`` string (plugins come in through
entry points). A failure names ``file:line`` and the import.
"""

from __future__ import annotations

import ast
import re
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CORE = "navsafe"
PLUGINS: tuple[str, ...] = ("centaur", "curation", "leaderboard")

#: navsafe's layers, bottom to top: (name, modules). A module entry covers the module and, for a
#: package, everything under it. The bare "navsafe" is the package's ``__init__`` only.
LAYERS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("data", ("navsafe", "navsafe.data", "navsafe.geometry", "navsafe.categories", "navsafe.splits",
              "navsafe.parallel", "navsafe.vocab", "navsafe.clikit", "navsafe.safe_text", "navsafe.errors",
              "navsafe.limits", "navsafe.user_files", "navsafe.process_group")),
    ("agents", ("navsafe.agents", "navsafe.compat")),
    ("pdms", ("navsafe.pdms",)),
    ("evaluate", ("navsafe.evaluate",)),
    ("world", ("navsafe.world", "navsafe.render")),
    ("cli", ("navsafe.cli", "navsafe.__main__", "navsafe.demo", "navsafe.demo_cli", "navsafe.scenes_cli")),
)
PLUGIN_LEVEL = len(LAYERS)

_TARGET_RE = re.compile(r"^(?P<module>[A-Za-z_][\w]*(?:\.[A-Za-z_]\w*)*):[A-Za-z_]\w*(?:\.[A-Za-z_]\w*)*$")


@dataclass(frozen=True)
class Import:
    line: int
    target: str  # the dotted module imported
    text: str  # how the source spells it


def layer_of(module: str) -> tuple[int, str] | None:
    """``(level, layer name)`` of a module of ours; None for one no layer lists."""
    top = module.split(".")[0]
    if top in PLUGINS:
        return PLUGIN_LEVEL, top
    best: tuple[int, int, str] | None = None
    for level, (name, prefixes) in enumerate(LAYERS):
        for prefix in prefixes:
            covers = module == prefix or (prefix != CORE and module.startswith(prefix + "."))
            if covers and (best is None or len(prefix) > best[0]):
                best = (len(prefix), level, name)
    return None if best is None else (best[1], best[2])


def imports_of(module: str, is_package: bool, source: str, known: set[str]) -> list[Import]:
    """Every import of ``source`` (the module ``module``) that names a package of ours."""
    tree = ast.parse(source)
    package = module if is_package else module.rpartition(".")[0]
    found: list[Import] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [Import(node.lineno, a.name, f"import {a.name}") for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = package.split(".")
                base = parts[: len(parts) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            text = f"from {'.' * node.level}{node.module or ''} import {', '.join(a.name for a in node.names)}"
            for alias in node.names:
                sub = f"{mod}.{alias.name}"
                found.append(Import(node.lineno, sub if sub in known else mod, text))
        elif isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant) \
                and isinstance(node.args[0].value, str):
            func = node.func
            name = func.attr if isinstance(func, ast.Attribute) else func.id if isinstance(func, ast.Name) else ""
            if name in ("import_module", "__import__"):
                found.append(Import(node.lineno, node.args[0].value, f"{name}({node.args[0].value!r})"))
    ours = (CORE, *PLUGINS)
    return [i for i in found if i.target.split(".")[0] in ours]


def plugin_targets(source: str) -> list[Import]:
    """``"module:attr"`` string literals that name a plugin package."""
    out = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Constant) and isinstance(node.value, str):
            m = _TARGET_RE.match(node.value.strip())
            if m and m["module"].split(".")[0] in PLUGINS:
                out.append(Import(node.lineno, m["module"], repr(node.value)))
    return out


def violations(sources: dict[str, tuple[bool, str, str]]) -> list[str]:
    """Offences against the layers in ``{module: (is_package, file, source)}``, one line each."""
    known = set(sources)
    problems = []
    for module, (is_package, file, source) in sorted(sources.items()):
        mine = layer_of(module)
        if mine is None:
            problems.append(f"{file}: module {module} is in no layer; add it to LAYERS in tests/test_layers.py "
                            "and to docs/architecture.md")
            continue
        level, name = mine
        top = module.split(".")[0]
        for imp in imports_of(module, is_package, source, known):
            theirs = layer_of(imp.target)
            where = f"{file}:{imp.line}: {imp.text}"
            if theirs is None:
                if imp.target.split(".")[0] == top and top != CORE:
                    continue  # inside a plugin package
                problems.append(f"{where}: {imp.target} is in no layer")
                continue
            their_level, their_name = theirs
            if level == PLUGIN_LEVEL:
                if their_level == PLUGIN_LEVEL and their_name != top:
                    problems.append(f"{where}: plugin {top} imports plugin {their_name} (they meet only through "
                                    "navsafe's CLI and files)")
            elif their_level == PLUGIN_LEVEL:
                problems.append(f"{where}: navsafe ({name}) imports plugin {their_name}; register it through an "
                                "entry point instead")
            elif their_level > level:
                problems.append(f"{where}: layer {name} imports {imp.target} of the higher layer {their_name}")
        if top == CORE:
            for imp in plugin_targets(source):
                problems.append(f"{file}:{imp.line}: {imp.text}: navsafe names plugin module {imp.target}; "
                                "register it through an entry point instead")
    return problems


def source_tree() -> dict[str, tuple[bool, str, str]]:
    sources = {}
    for top in (CORE, *PLUGINS):
        for path in sorted((ROOT / top).rglob("*.py")):
            rel = path.relative_to(ROOT)
            parts = list(rel.with_suffix("").parts)
            is_package = parts[-1] == "__init__"
            if is_package:
                parts = parts[:-1]
            sources[".".join(parts)] = (is_package, rel.as_posix(), path.read_text(encoding="utf-8"))
    return sources


def test_every_import_respects_the_layers():
    sources = source_tree()
    assert len(sources) > 100 and "navsafe.evaluate.run" in sources
    problems = violations(sources)
    assert not problems, f"{len(problems)} import(s) against the layers (docs/architecture.md):\n" + "\n".join(problems)


def test_data_imports_neither_world_nor_render_and_evaluate_not_world():
    sources = source_tree()
    known = set(sources)
    for module, (is_package, file, source) in sources.items():
        targets = {i.target for i in imports_of(module, is_package, source, known)}
        if module.startswith("navsafe.data"):
            assert not {t for t in targets if t.startswith(("navsafe.world", "navsafe.render"))}, file
        if module.startswith("navsafe.evaluate"):
            assert not {t for t in targets if t.startswith("navsafe.world")}, file


@pytest.mark.parametrize("module,source,bad", [
    # a lazy import inside a function counts
    ("navsafe.data.x", "def f():\n    from navsafe.world.labels import synthetic_label\n", "navsafe.world.labels"),
    ("navsafe.evaluate.x", "import navsafe.world\n", "navsafe.world"),
    # relative imports are resolved
    ("navsafe.data.x", "from ..render import bev\n", "navsafe.render.bev"),
    # importlib by literal name counts
    ("navsafe.pdms.x", "import importlib\nimportlib.import_module('navsafe.evaluate.run')\n", "navsafe.evaluate.run"),
    # navsafe never imports a plugin, nor names one as a target
    ("navsafe.cli", "import centaur.cli\n", "centaur.cli"),
    ("navsafe.agents.x", "TARGETS = {'hydra': 'centaur.agents:HydraAgent'}\n", "centaur.agents"),
    # plugins do not import each other
    ("leaderboard.x", "def f():\n    import curation.queue\n", "curation.queue"),
])
def test_the_checker_catches(module, source, bad):
    sources = {module: (False, f"{module}.py", source),
               **{m: (False, f"{m}.py", "") for m in ("navsafe.render.bev", "navsafe.evaluate.run")}}
    problems = violations(sources)
    assert any(f"{module}.py:" in p and bad in p for p in problems), problems


@pytest.mark.parametrize("module,source", [
    ("navsafe.world.x", "from navsafe.evaluate.run import evaluate\nfrom navsafe.data.root import DataRoot\n"),
    ("centaur.x", "from navsafe.world.labels import synthetic_label\nfrom centaur.hydra import aggregate\n"),
    ("navsafe.agents.registry", "_R = {'pdm_closed': 'navsafe.pdms.pdm_closed:PDMClosedAgent'}\n"),
    ("navsafe.demo", "STEPS = ['centaur', 'train']\n"),
])
def test_the_checker_allows(module, source):
    assert violations({module: (False, f"{module}.py", source)}) == []


def test_every_layer_module_exists():
    """A layer entry that names no module is a stale table."""
    sources = source_tree()
    for _, prefixes in LAYERS:
        for prefix in prefixes:
            assert any(m == prefix or m.startswith(prefix + ".") for m in sources), prefix
