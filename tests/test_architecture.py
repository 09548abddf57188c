"""The layering the docs promise: small pure modules at the bottom, I/O and CLI at the top.

Every wsnmocap module may import only from modules of a strictly lower layer
(or from its own subpackage). A new top-level module must be given a layer here,
so the decision is made on purpose.
"""

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "wsnmocap"

# Layer of each top-level module or subpackage (see docs/architecture.md).
LAYERS = {
    "__init__": 0,
    "quaternion": 0,
    "arrays": -1,  # plain-array checks, below everything (quaternion validates with them)
    "extras": -1,  # optional-dependency imports with an "install the extra" message
    "setting": -1,  # a settings field's meaning/unit/provenance (dataclass metadata), read by settings_doc
    "frames": 1,
    "loss": 1,
    "joints": 1,
    "skeleton": 2,
    "estimators": 2,
    "metrics": 2,
    "io": 2,
    "simulation": 3,
    "outputs": 2,
    "filters": 3,
    "calibration": 3,
    "export": 3,
    "resample": 3,
    "hybrid": 4,
    "node": 4,
    "offline": 4.5,  # smooths recordings after the causal pieces (reuses hybrid.hard_iron), below evaluation
    "streaming": 5,
    "evaluation": 5,
    "experiments": 5,
    "view": 5,
    "settings_doc": 5,  # generates docs/settings.md from the filters' and recovery's settings
    "cli": 6,
}


def _top(module_path: Path) -> str:
    rel = module_path.relative_to(SRC)
    return rel.parts[0].removesuffix(".py")


def _imported_tops(path: Path) -> set[str]:
    """Top-level wsnmocap modules a file imports (absolute or relative)."""
    tree = ast.parse(path.read_text())
    rel = path.relative_to(SRC)
    pkg_parts = list(rel.parts[:-1])
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            if node.level == 0:
                if node.module and node.module.split(".")[0] == "wsnmocap":
                    parts = node.module.split(".")[1:]
                    names = parts[:1] or [a.name for a in node.names]
                    found.update(names)
                continue
            base = pkg_parts[: len(pkg_parts) - (node.level - 1)] if node.level > 1 else pkg_parts
            target = base + (node.module.split(".") if node.module else [])
            if target:
                found.add(target[0])
            else:
                # `from .. import x`: x is a top-level module or an attribute of the package root.
                found.update(a.name if (SRC / a.name).exists() or (SRC / f"{a.name}.py").exists() else "__init__" for a in node.names)
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.split(".")[0] == "wsnmocap" and "." in a.name:
                    found.add(a.name.split(".")[1])
    return found


FILES = sorted(SRC.rglob("*.py"))


def test_every_top_level_module_has_a_layer():
    tops = {_top(p) for p in FILES}
    missing = sorted(tops - set(LAYERS))
    assert not missing, f"give these modules a layer in tests/test_architecture.py: {missing}"


@pytest.mark.parametrize("path", FILES, ids=lambda p: str(p.relative_to(SRC)))
def test_no_module_imports_upward(path):
    own = _top(path)
    if own not in LAYERS:
        pytest.skip("reported by test_every_top_level_module_has_a_layer")
    for other in _imported_tops(path) - {own}:
        assert other in LAYERS, f"{path.name} imports unknown wsnmocap module {other!r}"
        assert LAYERS[other] < LAYERS[own] or own == "__init__", (
            f"{path.relative_to(SRC)} (layer {LAYERS[own]}) imports {other} (layer {LAYERS[other]})"
        )
