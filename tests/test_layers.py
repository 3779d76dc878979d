"""The import layers of docs/ARCHITECTURE.md, read from the source (ast), so the rule cannot rot.

A module may import its own unit and any unit of a lower layer, never a unit of its own layer
or above. The controllers and the vehicle never import each other: they meet in the offline
study, the companion and the CLI."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# Lowest first. Units in one row are siblings: neither may import the other.
LAYERS = [
    ("controllers",),
    ("quadlink.base",),
    ("quadlink.mavlink", "quadlink.ident", "quadlink.truth"),
    ("sim_bridge",),
    ("quadlink.offline", "quadlink.companion"),
    ("quadlink.sweep",),
    ("quadlink.cli",),
    ("quadlink.__main__",),
]
RANK = {unit: i for i, row in enumerate(LAYERS) for unit in row}
NEVER = {("sim_bridge", "controllers")}
PROJECT = ("controllers", "sim_bridge", "quadlink")


def unit_of(module: str) -> str | None:
    """The layer unit a dotted module name belongs to (None: not the project's)."""
    if module.split(".")[0] not in PROJECT:
        return None
    parts = module.split(".")
    for n in (2, 1):
        if ".".join(parts[:n]) in RANK:
            return ".".join(parts[:n])
    if module == "quadlink":
        return "quadlink"  # the package itself (its __version__): importable from anywhere
    raise AssertionError(f"{module} belongs to no layer: add its unit to LAYERS in "
                         f"tests/test_layers.py and docs/ARCHITECTURE.md")


def module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imports_of(path: Path) -> list[tuple[int, str]]:
    """(line, absolute module) for every import in the file, relative ones resolved."""
    name = module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if node.module is None:
                # `from . import x` names submodules: check each as a module of its own
                out += [(node.lineno, f"{mod}.{a.name}") for a in node.names]
            else:
                out.append((node.lineno, mod))
    return out


def violations(paths) -> list[str]:
    bad = []
    for path in paths:
        src = unit_of(module_name(path))
        for line, mod in imports_of(path):
            try:
                dst = unit_of(mod)
            except AssertionError:
                dst = unit_of(mod.rpartition(".")[0])  # `from pkg import name`, name not a module
            if dst is None or dst == src or dst == "quadlink":
                continue
            if (src, dst) in NEVER or RANK[dst] >= RANK[src]:
                bad.append(f"{path.relative_to(ROOT)}:{line}: {src} imports {mod} "
                           f"({dst} is not below {src} in docs/ARCHITECTURE.md)")
    return bad


def project_files():
    return sorted(p for pkg in PROJECT for p in (ROOT / pkg).rglob("*.py"))


def test_every_module_imports_only_lower_layers():
    assert violations(project_files()) == []


def test_every_module_belongs_to_a_layer():
    for path in project_files():
        name = module_name(path)
        if name != "quadlink":
            assert unit_of(name) is not None, name


@pytest.mark.parametrize("src,line", [
    ("sim_bridge/fake.py", "from quadlink.companion.mission import Mission"),
    ("quadlink/base/fake.py", "from quadlink.offline import simulate"),
    ("quadlink/companion/fake.py", "from ..offline.scenarios import Scenario"),
    ("sim_bridge/fake.py", "import controllers.bsc"),
    ("controllers/fake.py", "from sim_bridge.params import VehicleParams"),
    ("quadlink/mavlink/fake.py", "from quadlink.cli import fly"),
])
def test_an_upward_import_is_caught(tmp_path, src, line):
    global ROOT
    path = tmp_path / src
    path.parent.mkdir(parents=True)
    path.write_text(line + "\n")
    saved, ROOT = ROOT, tmp_path
    try:
        found = violations([path])
    finally:
        ROOT = saved
    assert len(found) == 1 and "is not below" in found[0], found


def test_a_downward_import_is_allowed(tmp_path):
    global ROOT
    path = tmp_path / "quadlink" / "cli" / "fake.py"
    path.parent.mkdir(parents=True)
    path.write_text("from quadlink.offline.simulate import simulate\nfrom ..base import frames\n"
                    "import sim_bridge.physics\nfrom controllers import BSC\n")
    saved, ROOT = ROOT, tmp_path
    try:
        assert violations([path]) == []
    finally:
        ROOT = saved
