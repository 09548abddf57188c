"""Benchmark scripts (``benchmarks/*.py``) loaded as modules for tests.

They are scripts, not a package: each is executed from its path under a name
of the test's own (``tag``), so two tests loading the same script get
separate module objects and patch nothing of each other's. The benchmarks
folder goes on ``sys.path`` (once) because the scripts import one another
(``soak`` imports ``realtime`` and ``bench_common``).
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

BENCHMARKS = Path(__file__).resolve().parent.parent / "benchmarks"


def load_benchmark(name: str, tag: str):
    """``benchmarks/{name}.py`` executed as the module ``{name}_{tag}``."""
    if str(BENCHMARKS) not in sys.path:
        sys.path.insert(0, str(BENCHMARKS))
    spec = importlib.util.spec_from_file_location(f"{name}_{tag}", BENCHMARKS / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod
