"""The size and privacy limits of the house rules, checked on every file of src/wsnmocap.

- No function (or method, nested function, coroutine) over 60 lines, counted from
  its ``def`` line to its last line inclusive (decorators not counted).
- No file over 600 lines.
- No ``_private`` name (module or attribute) imported from another package: a
  private helper is shared within its own package, or it becomes public.

The checks read the source with :mod:`ast`; nothing is imported.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "wsnmocap"
FILES = sorted(SRC.rglob("*.py"))

MAX_FUNCTION_LINES = 60
MAX_FILE_LINES = 600

# Functions allowed over the limit for now, each with the reason. An entry whose
# function has come within the limit fails test_allow_list_is_current, so the list
# only shrinks. Keep it empty unless a split is really pending elsewhere.
LONG_FUNCTION_ALLOWED: dict = {}


def _rel(path: Path) -> str:
    return path.relative_to(SRC).as_posix()


def long_functions(path: Path, limit: int = MAX_FUNCTION_LINES) -> list[tuple[str, int, int]]:
    """(name, def line, length) of every function in ``path`` longer than ``limit`` lines."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    out = []
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            length = node.end_lineno - node.lineno + 1
            if length > limit:
                out.append((node.name, node.lineno, length))
    return out


def private_imports_across_packages(path: Path, root: Path = SRC) -> list[str]:
    """``importer <- imported`` for every ``_private`` name ``path`` takes from another package.

    ``root`` is the top package's folder (its name is the top package's name).
    """
    rel = path.relative_to(root.parent).with_suffix("")
    me = list(rel.parts)
    top = root.name
    own_pkg = me[:-1]  # a package's __init__ belongs to the package itself
    found = []

    def check(full: list[str]) -> None:
        private = [i for i, part in enumerate(full) if part.startswith("_") and not part.startswith("__")]
        if not private:
            return
        owner = full[: private[0]]  # the package or module that holds the first private part
        if not root.parent.joinpath(*owner).is_dir():
            owner = owner[:-1]
        if owner != own_pkg:
            found.append(f"{'.'.join(me)} <- {'.'.join(full)}")

    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = own_pkg[: len(own_pkg) - (node.level - 1)]
                target = base + (node.module.split(".") if node.module else [])
            elif node.module and node.module.split(".")[0] == top:
                target = node.module.split(".")
            else:
                continue
            for alias in node.names:
                check(target + [alias.name])
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] == top:
                    check(alias.name.split("."))
    return found


@pytest.mark.parametrize("path", FILES, ids=_rel)
def test_no_function_over_60_lines(path):
    too_long = [
        f"{_rel(path)}:{line} {name} has {n} lines"
        for name, line, n in long_functions(path)
        if (_rel(path), name) not in LONG_FUNCTION_ALLOWED
    ]
    assert not too_long, f"split into named steps (≤ {MAX_FUNCTION_LINES} lines each): {too_long}"


def test_allow_list_is_current():
    present = {(_rel(p), name) for p in FILES for name, _, _ in long_functions(p)}
    stale = sorted(set(LONG_FUNCTION_ALLOWED) - present)
    assert not stale, f"within the limit now (or gone): remove from LONG_FUNCTION_ALLOWED: {stale}"


@pytest.mark.parametrize("path", FILES, ids=_rel)
def test_no_file_over_600_lines(path):
    n = len(path.read_text(encoding="utf-8").splitlines())
    assert n <= MAX_FILE_LINES, f"{_rel(path)} has {n} lines: split it by concept (≤ {MAX_FILE_LINES})"


@pytest.mark.parametrize("path", FILES, ids=_rel)
def test_no_private_name_imported_across_packages(path):
    found = private_imports_across_packages(path)
    assert not found, f"make these public or keep them in their package: {found}"


def test_the_checks_see_what_they_are_for(tmp_path):
    """The scanners themselves, on a small known tree: a long function, a private import across packages."""
    body = "\n".join(f"    x{i} = {i}" for i in range(60))
    f = tmp_path / "m.py"
    f.write_text(f"def short():\n    return 1\n\n\ndef long():\n{body}\n")
    assert long_functions(f) == [("long", 5, 61)]
    assert long_functions(f, limit=61) == []

    pkg = tmp_path / "top"
    for sub in ("a", "b"):
        (pkg / sub).mkdir(parents=True)
        (pkg / sub / "__init__.py").write_text("")
    (pkg / "__init__.py").write_text("")
    (pkg / "a" / "impl.py").write_text("_helper = 1\nPUBLIC = 2\n")
    (pkg / "a" / "peer.py").write_text("from .impl import _helper\nfrom . import _impl2\n")
    (pkg / "b" / "user.py").write_text(
        "from ..a.impl import _helper, PUBLIC\nfrom top.a import _impl2\nimport top.a._impl3\nfrom ..a import impl\n"
    )
    assert private_imports_across_packages(pkg / "a" / "peer.py", pkg) == []
    assert private_imports_across_packages(pkg / "b" / "user.py", pkg) == [
        "top.b.user <- top.a.impl._helper",
        "top.b.user <- top.a._impl2",
        "top.b.user <- top.a._impl3",
    ]
