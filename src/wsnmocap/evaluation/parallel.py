"""Running cells: serially, on local processes, or on a Dask cluster; storing them as they finish.

:class:`CellStore` keeps finished cells in a JSON-lines file (one record per
line, written and flushed as each result arrives). :func:`execute` skips
every cell whose key is already in the store, so an interrupted evaluation
or sweep resumes where it stopped; the records themselves do not depend on
where they were computed, so serial, local-process and Dask runs give the
same numbers.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path

from ..arrays import check_int, json_safe
from .runner import Cell, make_tasks, run_task

__all__ = ["CellStore", "ExecutionReport", "execute"]


class CellStore:
    """Finished cells in a JSON-lines file, keyed by cell key.

    Reading tolerates what an interruption can leave: a last line cut short
    is removed from the file, and any line that is not a JSON object with a
    ``key`` is ignored (counted in :attr:`skipped_lines`). ``path=None`` keeps
    the records in memory only.
    """

    def __init__(self, path=None, lock: bool = True):
        self.path = Path(path) if path is not None else None
        self.records: dict[str, dict] = {}
        self.skipped_lines = 0
        self._lock = None
        if self.path is not None and lock:
            self._acquire()
        if self.path is not None and self.path.is_file():
            self._load()

    def _acquire(self) -> None:
        # Two runs appending to one store would each miss the other's cells; refuse the second.
        try:
            import fcntl
        except ImportError:  # pragma: no cover - not POSIX: no lock
            return
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fh = open(self.path.with_name(self.path.name + ".lock"), "w")
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            fh.close()
            raise ValueError(f"another evaluation is writing to {self.path}; wait for it or choose another output "
                             "folder") from None
        self._lock = fh

    def close(self) -> None:
        """Release the store's lock (the records stay readable)."""
        if self._lock is not None:
            self._lock.close()
            self._lock = None

    def __del__(self):
        self.close()

    def _load(self) -> None:
        raw = self.path.read_bytes()
        if raw and not raw.endswith(b"\n"):
            # A write cut off mid-line: drop the fragment so the next append starts clean.
            cut = raw.rfind(b"\n") + 1
            with open(self.path, "r+b") as fh:
                fh.truncate(cut)
            raw = raw[:cut]
            self.skipped_lines += 1
        for line in raw.decode("utf-8", errors="replace").splitlines():
            if not line.strip():
                continue
            try:
                rec = json.loads(line)
            except ValueError:
                self.skipped_lines += 1
                continue
            if isinstance(rec, dict) and isinstance(rec.get("key"), str):
                self.records[rec["key"]] = rec
            else:
                self.skipped_lines += 1

    def __contains__(self, key: str) -> bool:
        return key in self.records

    def __len__(self) -> int:
        return len(self.records)

    def add(self, records: Iterable[dict]) -> None:
        """Store records (and append them to the file, flushed to disk)."""
        records = [json_safe(r) for r in records]
        for r in records:
            self.records[r["key"]] = r
        if self.path is None or not records:
            return
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.path, "a", encoding="utf-8") as fh:
            for r in records:
                fh.write(json.dumps(r, allow_nan=False, separators=(",", ":")) + "\n")
            fh.flush()
            os.fsync(fh.fileno())


@dataclass
class ExecutionReport:
    """What :func:`execute` did: ``records`` in the order of the cells given, counts of computed and reused cells."""

    records: list[dict] = field(repr=False)
    computed: int
    reused: int
    backend: str
    workers: int = 1
    skipped_lines: int = 0
    elapsed_s: float = 0.0
    notes: list[str] = field(default_factory=list)


def _backend(jobs: int, scheduler) -> str:
    if scheduler is not None:
        return "dask"
    return "processes" if jobs > 1 else "serial"


def _records(cells, keys, store) -> list[dict]:
    """The stored record of every cell, in cell order; presentation fields follow the current plan."""
    records = []
    for c, k in zip(cells, keys):
        r = dict(store.records[k])
        r.update({kk: v for kk, v in c.describe().items() if kk in ("label", "groups", "point")})
        records.append(r)
    return records


def _dispatch(tasks, backend: str, jobs: int, scheduler, finished) -> int:
    """Run ``tasks`` on ``backend`` ("serial", "processes", "dask"), handing each batch's records to ``finished``.

    Returns the number of workers used.
    """
    if backend == "serial":
        for t in tasks:
            finished(run_task(t))
        return 1
    if backend == "processes":
        import multiprocessing

        workers = min(jobs, len(tasks))
        # spawn: workers start clean (no forked locks or threads of the parent, e.g. rich's refresher).
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
            futures = [pool.submit(run_task, t) for t in tasks]
            try:
                for f in as_completed(futures):
                    finished(f.result())
            except BaseException:
                for f in futures:
                    f.cancel()
                raise
        return workers
    return _run_dask(tasks, scheduler, finished)


def execute(
    cells: list[Cell],
    *,
    store: CellStore | None = None,
    jobs: int = 1,
    scheduler=None,
    progress: Callable[[int, int], None] | None = None,
) -> ExecutionReport:
    """Compute every cell not yet in ``store`` and return all records in cell order.

    jobs : int
        Local worker processes (``concurrent.futures.ProcessPoolExecutor``,
        spawned); 1 computes in this process.
    scheduler : str, ``dask.distributed.Client`` or None
        A Dask scheduler address (``tcp://host:port``) or client; when given,
        cells run on that cluster and ``jobs`` is ignored. Workers need
        wsnmocap (the same version: checked) and the trial files at the same paths.
    progress : callable(done, total) or None
        Called after each finished batch with the number of cells done
        (reused ones included) and the total.

    Finished cells are added to ``store`` as they arrive, so an interruption
    (KeyboardInterrupt, a crash) loses only the batches in flight.
    """
    import time

    t0 = time.perf_counter()
    jobs = check_int(jobs, "jobs", lo=1)
    store = store if store is not None else CellStore(None)
    keys = [c.key for c in cells]
    todo = [c for c, k in zip(cells, keys) if k not in store]
    # The same cell listed twice is computed once.
    first: dict = {}
    for c in todo:
        first.setdefault(c.key, c)
    unique = list(first.values())
    total = len(cells)
    reused = total - len(todo)
    done = reused
    if progress:
        progress(done, total)
    tasks = make_tasks(unique)
    backend = _backend(jobs, scheduler) if tasks else "stored"
    workers = 1 if tasks else 0

    def finished(records):
        nonlocal done
        store.add(records)
        done += len(records)
        if progress:
            progress(min(done, total), total)

    if tasks:
        workers = _dispatch(tasks, backend, jobs, scheduler, finished)
    return ExecutionReport(
        records=_records(cells, keys, store), computed=len(unique), reused=reused, backend=backend, workers=workers,
        skipped_lines=store.skipped_lines, elapsed_s=time.perf_counter() - t0,
    )


def _run_dask(tasks, scheduler, finished) -> int:
    try:
        from dask.distributed import Client, as_completed as dask_as_completed
    except ImportError as exc:  # pragma: no cover - dask is a declared extra
        raise ValueError(f"--scheduler needs dask.distributed ({exc}); install wsnmocap[cluster]") from None
    own = not isinstance(scheduler, Client)
    client = Client(scheduler, timeout="30s") if own else scheduler
    try:
        nworkers = max(1, len(client.scheduler_info().get("workers", {})))
        futures = client.map(run_task, tasks, pure=False)
        try:
            for fut in dask_as_completed(futures):
                finished(fut.result())
        except BaseException:
            client.cancel(futures)
            raise
        return nworkers
    finally:
        if own:
            client.close()
