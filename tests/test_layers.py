"""The package's folders are its layers: a module imports only from its own layer and the layers below
(docs/architecture.md), and the built-in plugins only from the plugin contract, `wvn_plugins` itself."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "wvn_plugins"
# layer -> level; a layer imports only from lower levels (and itself); layers on one level never import each other
LEVELS = {"core": 0, "plugin": 1, "data": 1, "report": 1, "config": 2, "pipeline": 3, "learning": 3, "runtime": 4,
          "cli": 5}
OUTSIDE = {"__init__", "_moved", "__main__"}  # the face, the old-path aliases, `python -m`: above every layer, imported by none


def layer_of(module: str) -> str:
    """'wvn_plugins.runtime.replay' -> 'runtime'; 'wvn_plugins' and 'wvn_plugins._moved' -> themselves."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports(path: Path) -> list[tuple[int, str]]:
    """(line, absolute module) of every import in the file, at any depth (lazy ones too)."""
    name = module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            found.append((node.lineno, target))
            if not node.module:  # from . import x: x may be a module of its own
                found += [(node.lineno, f"{target}.{alias.name}") for alias in node.names]
    return found


def layered_modules() -> list[Path]:
    return sorted(p for p in PACKAGE.rglob("*.py") if layer_of(module_name(p)) not in OUTSIDE)


@pytest.mark.parametrize("path", layered_modules(), ids=lambda p: str(p.relative_to(ROOT)))
def test_a_module_imports_only_its_own_layer_and_those_below(path):
    mine = layer_of(module_name(path))
    assert mine in LEVELS, f"{path}: folder '{mine}' is not a layer of docs/architecture.md"
    upward = []
    for line, target in imports(path):
        if target.split(".")[0] == "wvn_builtins":
            upward.append(f"line {line}: {target} (the core knows no plugin by name)")
        if target.split(".")[0] != "wvn_plugins" or target == "wvn_plugins.__version__":
            continue
        theirs = layer_of(target)
        if theirs == mine or (target == "wvn_plugins" and mine in LEVELS):
            continue  # its own layer; `from .. import __version__` reads the package's version
        if theirs in OUTSIDE or LEVELS.get(theirs, 99) >= LEVELS[mine]:
            upward.append(f"line {line}: {target} ({theirs}, level {LEVELS.get(theirs)}; {mine} is level {LEVELS[mine]})")
    assert not upward, f"{path.relative_to(ROOT)} imports upward or sideways:\n" + "\n".join(upward)


def test_every_folder_of_the_package_is_a_layer():
    folders = {p.name for p in PACKAGE.iterdir() if p.is_dir() and p.name != "__pycache__"}
    modules = {p.stem for p in PACKAGE.glob("*.py")}
    assert folders | (modules - OUTSIDE) == set(LEVELS)


@pytest.mark.parametrize("path", sorted((ROOT / "wvn_builtins").rglob("*.py")), ids=lambda p: str(p.relative_to(ROOT)))
def test_built_in_plugins_import_only_the_plugin_contract(path):
    deep = [(line, target) for line, target in imports(path) if target.startswith("wvn_plugins.")]
    assert not deep, f"{path.relative_to(ROOT)}: {deep}; a plugin imports from `wvn_plugins` only"


def test_the_checker_sees_an_upward_import(tmp_path, monkeypatch):
    bad = PACKAGE / "core" / "errors.py"
    source = bad.read_text() + "\n\ndef _late():\n    from ..runtime import replay  # noqa\n"
    monkeypatch.setattr(Path, "read_text", lambda self, *a, **k: source if self == bad else Path.read_bytes(self).decode())
    with pytest.raises(AssertionError, match=r"wvn_plugins\.runtime \(runtime, level 4; core is level 0\)"):
        test_a_module_imports_only_its_own_layer_and_those_below(bad)
