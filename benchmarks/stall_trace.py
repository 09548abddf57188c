"""Tracing event-loop stalls: which code (or which scheduler decision) kept the loop from running.

Not a test; used by ``benchmarks/soak.py`` (issue 9). A :class:`StallTracer` is
a watchdog thread beside an asyncio loop:

* the loop calls :meth:`StallTracer.beat` at every wake of a probe task
  (every few milliseconds);
* the watchdog looks every ``poll`` s; once the loop has not beaten for
  ``threshold`` s beyond the probe's own sleep, it samples the loop thread's
  Python stack (``sys._current_frames``) every ``poll`` s until the next beat;
* each stall keeps what the kernel says the loop thread did meanwhile
  (:class:`ThreadStat`, read by the loop thread itself at each beat:
  on-CPU and run-queue-wait nanoseconds, page faults, involuntary
  switches), what the process's other threads ran, and the collections
  (``gc.callbacks``) that overlapped it.

The watchdog sees only the stalls in which it gets a core and the GIL: when
the whole process waits for a core it waits too, and may look only after the
loop has beaten again. The beat's own :class:`ThreadStat` reading does not
need it: :func:`split_stall` of two consecutive readings splits any probe
interval into on a CPU / waiting for one / neither (``benchmarks/soak.py``
does so for every stall).

A stall is then classed by :func:`classify`: ``running <frame>`` (the thread
itself ran 10 ms or more of Python or compiled code in it, or most of it: the
innermost frame sampled most often), ``gc`` (a collection ran in it),
``preempted`` (the thread was runnable but waited for a core: the machine,
not the code), ``other-thread <name>`` (the
thread was not runnable while another thread of the process ran: the GIL),
``blocked <frame>`` (a system call or a lock). :func:`summarize` gives the
top causes (count, max and total milliseconds, one example stack).

The samples are only trustworthy inside a stall: the watchdog needs the GIL to
look, and outside a stall the loop thread gives it up mostly by entering
``select``, so samples taken then would mostly show ``select``. In a stall the
loop thread holds the GIL for longer than the switch interval (5 ms) and has
to hand it over, so the samples land inside the code that runs.

Linux only for the scheduler figures (elsewhere they are NaN and the classes
fall back to the stacks).

The samples are biased towards code that gives up the GIL (a socket read, a
system call): that is where the watchdog gets to look. :class:`CallbackTimer`
is the unbiased count beside it: the wall and on-CPU time of every callback
the loop runs (asyncio's ``Handle._run`` timed), by callback, and each one
longer than a threshold with its start; :func:`overlap_by_callback` then says
which callbacks ran while the late packets waited (arrival → published).
"""

from __future__ import annotations

import asyncio
import asyncio.events
import collections
import functools
import gc
import math
import os
import sys

try:
    import resource
except ImportError:  # not on Windows: the kernel's figures are then NaN
    resource = None
import threading
import time

import numpy as np

__all__ = ["CallbackTimer", "MachineSteal", "StallTracer", "ThreadStat", "callback_key_name", "callback_of", "classify", "cpu_lines",
           "overlap_by_callback", "proc_stat_fields", "process_cpu_s", "split_stall", "summarize"]


def _schedstat(tid: int) -> tuple[float, float]:
    """(on-CPU s, run-queue wait s) of thread ``tid`` so far (NaN where /proc has no schedstat)."""
    try:
        with open(f"/proc/self/task/{tid}/schedstat", "rb") as f:
            run, wait, _ = f.read().split()
        return int(run) * 1e-9, int(wait) * 1e-9
    except (OSError, ValueError):
        return math.nan, math.nan


def proc_stat_fields(path: str) -> list[bytes]:
    """The fields of a process's or thread's ``stat`` file (``/proc/PID/stat``, ``/proc/self/task/TID/stat``)
    after its command name: item ``i`` is field ``i + 3`` of proc(5). The name is cut at the last ``)``, since it
    may hold spaces and parentheses. Raises OSError where the file is missing."""
    with open(path, "rb") as f:
        return f.read().rsplit(b")", 1)[1].split()


def process_cpu_s(pid: int) -> float:
    """User + system CPU seconds of process ``pid`` so far (utime + stime, fields 14 and 15 of proc(5)); NaN if it
    is gone or has no readable stat (a zombie not yet joined still counts)."""
    try:
        fields = proc_stat_fields(f"/proc/{pid}/stat")
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return math.nan


def cpu_lines(text: bytes) -> dict[bytes, list[int]]:
    """``/proc/stat``'s ``cpu`` lines by name (``b"cpu"`` all cores, ``b"cpu0"``, ...): the kernel's time
    columns (user, nice, system, idle, iowait, irq, softirq, steal, ...) in ``SC_CLK_TCK`` units."""
    return {f[0]: [int(x) for x in f[1:]] for f in (ln.split() for ln in text.split(b"\n")) if f and f[0][:3] == b"cpu"}


def _faults(tid: int) -> tuple[int, int]:
    """(minor, major) page faults of thread ``tid`` so far (-1 where /proc has no stat): a thread blocked on memory
    (a fault served from disk, or reclaim) is neither on a CPU nor runnable, as one waiting in ``select``."""
    try:
        fields = proc_stat_fields(f"/proc/self/task/{tid}/stat")
        return int(fields[7]), int(fields[9])  # minflt, majflt (fields 10 and 12 of proc(5))
    except (OSError, ValueError, IndexError):
        return -1, -1


class ThreadStat:
    """The kernel's account of the thread that made it, read by that thread in one ``pread`` and one ``getrusage``.

    :meth:`read` gives (on-CPU s, run-queue wait s, minor faults, major faults, involuntary context switches) so
    far, NaN (faults and switches -1) where Linux's ``/proc/thread-self/schedstat`` or ``RUSAGE_THREAD`` is
    missing. The file stays open, so a read costs a few microseconds: the loop thread can read its own account
    at every probe wake, and every stall gets the split of its wall time into on a CPU, runnable waiting for
    one, and neither (sleeping: ``select``, the GIL, a page served from disk), without a thread that needs the
    GIL (or a core) to look, as the watchdog does.
    """

    def __init__(self):
        try:
            self._fd = os.open("/proc/thread-self/schedstat", os.O_RDONLY)
        except OSError:
            self._fd = -1
        self._who = getattr(resource, "RUSAGE_THREAD", None) if resource is not None else None

    def read(self) -> tuple[float, float, int, int, int]:
        # On-CPU time from the thread's CPU clock: schedstat's own figure for a running thread is only brought up
        # to date at the scheduler's tick (4 ms at HZ=250). Its run-queue wait is up to date whenever the thread
        # runs (it is added as the thread gets a core), which it does when it reads.
        run, wait = time.thread_time(), math.nan
        if self._fd >= 0:
            try:
                wait = int(os.pread(self._fd, 128, 0).split()[1]) * 1e-9
            except (OSError, ValueError, IndexError):
                pass
        if self._who is None:
            return run, wait, -1, -1, -1
        ru = resource.getrusage(self._who)
        return run, wait, ru.ru_minflt, ru.ru_majflt, ru.ru_nivcsw

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1


class MachineSteal:
    """Seconds each CPU of this (virtual) machine has been stolen so far: its host ran something else instead.

    ``/proc/stat``'s ``steal`` column per CPU, read with one ``pread`` of a file kept open (a few microseconds), in
    the kernel's 10 ms units. A stolen vCPU runs nothing: a thread on it is neither on a CPU by its own clock nor
    waiting in a run queue the guest can see, so only this says it. Empty where there is no such file.
    """

    def __init__(self):
        try:
            self._fd = os.open("/proc/stat", os.O_RDONLY)
        except OSError:
            self._fd = -1
        self._tick = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100

    def read(self) -> np.ndarray:
        if self._fd < 0:
            return np.zeros(0)
        try:
            text = os.pread(self._fd, 1 << 16, 0)
        except OSError:
            return np.zeros(0)
        steal = [v[7] for name, v in cpu_lines(text).items() if name[3:4].isdigit() and len(v) > 7]
        return np.array(steal, dtype=np.float64) / self._tick

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1


def split_stall(wall: float, before: tuple, after: tuple) -> dict:
    """The wall time between two :meth:`ThreadStat.read` of one thread, split by the kernel's account.

    ``on_cpu_s``: it ran; ``runqueue_s``: it was runnable and waited for a core (preempted, or woken and not yet
    on one); ``off_cpu_s``: the rest, neither (asleep or blocked: ``select``, a lock such as the GIL, I/O);
    plus its page faults and involuntary context switches meanwhile (-1: unknown). NaN where there is no account.
    """
    on, rq = after[0] - before[0], after[1] - before[1]
    count = [(b - a) if a >= 0 <= b else -1 for a, b in zip(before[2:], after[2:])]
    return {"on_cpu_s": on, "runqueue_s": rq, "off_cpu_s": wall - on - rq, "minor_faults": count[0],
            "major_faults": count[1], "involuntary_switches": count[2]}


def _thread_cpu() -> dict[int, float]:
    """On-CPU seconds of every thread of this process, by native thread id."""
    out = {}
    try:
        tids = os.listdir("/proc/self/task")
    except OSError:
        return out
    for t in tids:
        out[int(t)] = _schedstat(int(t))[0]
    return out


def _stack(frame, depth: int = 30) -> tuple[str, ...]:
    """Innermost first: ``file:line func`` of each frame (file shortened to its last two parts)."""
    out = []
    while frame is not None and len(out) < depth:
        code = frame.f_code
        parts = code.co_filename.replace("\\", "/").rsplit("/", 2)
        out.append(f"{'/'.join(parts[-2:])}:{frame.f_lineno} {code.co_name}")
        frame = frame.f_back
    return tuple(out)


class StallTracer:
    """Watchdog of one event loop (see the module docstring). Start it from the loop's thread."""

    def __init__(self, tick: float, threshold: float = 0.015, poll: float = 0.004, max_stalls: int = 10_000):
        self.tick, self.threshold, self.poll = float(tick), float(threshold), float(poll)
        self.max_stalls = int(max_stalls)
        self.stalls: list[dict] = []
        self._ident = threading.get_ident()
        self._tid = threading.get_native_id()
        self._stat: ThreadStat | None = None
        # (perf_counter, the loop thread's ThreadStat reading) at the last beat: one tuple, swapped whole, so the
        # watchdog never pairs one beat's time with another's reading.
        self._mark: tuple = (time.perf_counter(), None)
        self._stop = threading.Event()
        self._gc: collections.deque = collections.deque(maxlen=256)  # (start, end) of recent collections
        self._gc_start = 0.0
        self._thread = threading.Thread(target=self._watch, name="stall-tracer", daemon=True)

    def beat(self) -> tuple | None:
        """The loop ran: called from the loop's thread at every probe wake; returns its :class:`ThreadStat` reading.

        The loop thread reads its own account (a few microseconds): the watchdog reads nothing while there is
        no stall, so it wants the GIL once a poll, not once per file it would read (session 11: its two /proc
        reads every 4 ms handed the GIL back and forth ~3,300 times a second and cost the receiver ~10 % of a
        core).
        """
        rec = self._stat.read() if self._stat is not None else None
        self._mark = (time.perf_counter(), rec)
        return rec

    def _on_gc(self, phase: str, info: dict) -> None:
        if phase == "start":
            self._gc_start = time.perf_counter()
        else:
            self._gc.append((self._gc_start, time.perf_counter(), info.get("generation")))

    def start(self) -> "StallTracer":
        self._stat = ThreadStat()
        self.beat()
        gc.callbacks.append(self._on_gc)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        if self._on_gc in gc.callbacks:
            gc.callbacks.remove(self._on_gc)
        if self._stat is not None:
            self._stat.close()

    def _watch(self) -> None:
        limit = self.tick + self.threshold
        own = threading.get_native_id()
        while not self._stop.wait(self.poll):
            mark = self._mark
            if time.perf_counter() - mark[0] > limit:
                self._trace(mark, own)

    def _trace(self, mark: tuple, own: int) -> None:
        """Sample the loop thread until it beats again; keep the stall."""
        beat, before = mark
        others0 = _thread_cpu()
        samples, elsewhere = [], collections.Counter()
        names = {t.ident: t.name for t in threading.enumerate()}
        me = threading.get_ident()
        while self._mark is mark and not self._stop.is_set():
            frames = sys._current_frames()
            frame = frames.pop(self._ident, None)
            if frame is not None:
                samples.append(_stack(frame))
            # What the other threads stand at (one of them may hold the GIL the loop thread waits for).
            elsewhere.update(f"{names.get(i, i)}: {_stack(f, 1)[0]}" for i, f in frames.items() if i != me)
            del frame, frames
            time.sleep(self.poll)
        end, after = self._mark
        others1 = _thread_cpu()
        names = {t.native_id: t.name for t in threading.enumerate()}
        other = {names.get(t, f"tid{t}"): others1[t] - others0.get(t, others1[t])
                 for t in others1 if t not in (self._tid, own)}
        gc_s = sum(max(0.0, min(e, end) - max(s, beat)) for s, e, _ in list(self._gc))
        known = before is not None and after is not None and after is not before
        split = split_stall(end - beat, before, after) if known else {}
        if len(self.stalls) < self.max_stalls:
            self.stalls.append({
                "t": time.monotonic() - (time.perf_counter() - beat), "wall_s": end - beat - self.tick,
                # The loop thread's own account from beat to beat (the probe's sleep included).
                "on_cpu_s": split.get("on_cpu_s", math.nan), "runqueue_s": split.get("runqueue_s", math.nan),
                "gc_s": gc_s, "other_threads_s": {k: v for k, v in other.items() if v > 0},
                "samples": samples, "other_frames": dict(elsewhere.most_common(3)),
                # The loop thread's page faults meanwhile (-1: unknown), minor and major (served from disk).
                "faults": (split.get("minor_faults", -1), split.get("major_faults", -1)),
                "involuntary_switches": split.get("involuntary_switches", -1),
            })


def _innermost(samples: list[tuple[str, ...]]) -> tuple[str, tuple[str, ...]]:
    """The innermost frame seen most often, and one stack showing it."""
    if not samples:
        return "no sample", ()
    count = collections.Counter(s[0] for s in samples if s)
    if not count:
        return "no sample", ()
    top = count.most_common(1)[0][0]
    return top, next(s for s in samples if s and s[0] == top)


def callback_of(stack: tuple[str, ...]) -> str:
    """The event-loop callback a stack is in (the frame the loop's ``Handle._run`` called).

    Outside any callback: ``loop (select, timers)``, else the outermost frame.
    """
    for k, f in enumerate(stack):
        if f.startswith("asyncio/events.py") and f.endswith(" _run") and k > 0:
            file_line, func = stack[k - 1].split(" ", 1)
            return f"{file_line.rsplit(':', 1)[0]} {func}"
    if any(f.endswith(" _run_once") for f in stack):
        return "loop (select, timers)"
    return stack[-1] if stack else "no sample"


def classify(stall: dict, code_over: float = 0.010) -> tuple[str, tuple[str, ...]]:
    """(cause, example stack) of one stall (classes: module docstring).

    A stall in which the loop thread itself ran ``code_over`` s or more is
    ``running <frame>`` whatever else happened: that code holds the loop that
    long even on an idle machine (preemption only stretches it).
    """
    wall = max(stall["wall_s"], 1e-9)
    frame, stack = _innermost(stall["samples"])
    if stall["on_cpu_s"] >= code_over and stall["gc_s"] < 0.5 * stall["on_cpu_s"]:
        return f"running {frame}", stack
    if stall["gc_s"] >= 0.5 * wall:
        return "gc", stack
    if stall["runqueue_s"] >= 0.5 * wall:
        return "preempted (runnable, waiting for a core)", stack
    if stall["on_cpu_s"] >= 0.5 * wall:
        return f"running {frame}", stack
    others = stall["other_threads_s"]
    busiest = max(others, key=others.get) if others else None
    if busiest is not None and others[busiest] >= 0.3 * wall:
        return f"other-thread {busiest} (GIL) while at {frame}", stack
    return f"blocked {frame}", stack


def summarize(stalls: list[dict], since: float = -math.inf, over: float = 0.0, top: int = 8) -> dict:
    """Top causes of the stalls after ``since`` (monotonic) longer than ``over`` s: count, max/total ms, example."""
    by: dict[str, dict] = {}
    kept = [s for s in stalls if s["t"] >= since and s["wall_s"] > over]
    for s in kept:
        cause, stack = classify(s)
        e = by.setdefault(cause, {"count": 0, "max_ms": 0.0, "total_ms": 0.0, "on_cpu_ms": 0.0, "runqueue_ms": 0.0,
                                  "example_stack": stack[:12]})
        e["count"] += 1
        e["total_ms"] += 1e3 * s["wall_s"]
        e["on_cpu_ms"] += 1e3 * s["on_cpu_s"]
        e["runqueue_ms"] += 1e3 * s["runqueue_s"]
        if 1e3 * s["wall_s"] > e["max_ms"]:
            e["max_ms"], e["example_stack"] = 1e3 * s["wall_s"], stack[:12]
    causes = sorted(by.items(), key=lambda kv: -kv[1]["max_ms"])[:top]
    callbacks: dict[str, dict] = {}
    for s in kept:
        e = callbacks.setdefault(callback_of(_innermost(s["samples"])[1]), {"count": 0, "max_ms": 0.0, "max_on_cpu_ms": 0.0})
        e["count"] += 1
        e["max_ms"] = round(max(e["max_ms"], 1e3 * s["wall_s"]), 2)
        e["max_on_cpu_ms"] = round(max(e["max_on_cpu_ms"], 1e3 * s["on_cpu_s"]), 2)
    longest = sorted(kept, key=lambda s: -s["wall_s"])[:5]
    kinds = collections.Counter(classify(s)[0].split(" ")[0] for s in kept)
    return {"traced": len(kept), "over_ms": 1e3 * over, "kinds": dict(kinds),
            "max_on_cpu_ms": round(1e3 * max((s["on_cpu_s"] for s in kept), default=0.0), 2),
            "by_callback": dict(sorted(callbacks.items(), key=lambda kv: -kv[1]["max_ms"])[:top]),
            "causes": [{"cause": k, **{kk: (round(vv, 2) if isinstance(vv, float) else vv) for kk, vv in v.items()}}
                       for k, v in causes],
            "longest": [{"wall_ms": round(1e3 * s["wall_s"], 2), "on_cpu_ms": round(1e3 * s["on_cpu_s"], 2),
                         "runqueue_ms": round(1e3 * s["runqueue_s"], 2), "gc_ms": round(1e3 * s["gc_s"], 2),
                         "other_threads_ms": {k: round(1e3 * v, 2) for k, v in s["other_threads_s"].items()},
                         "page_faults_minor_major": list(s.get("faults", (-1, -1))),
                         "cause": classify(s)[0], "stack": list(_innermost(s["samples"])[1][:8]),
                         "other_frames": s.get("other_frames", {})} for s in longest]}


def _callback_key(cb):
    """What a loop callback runs, as a key that keeps no callback alive: a code object, a type or a name.

    The coroutine's code for a task's step or wake-up, else the function's ``module.qualname`` as a
    string (a closure, a ``functools.partial``, a bound method or builtin made per call all name
    their ``def``). Keying by the callback object itself kept every fresh closure, partial or bound
    builtin (and what it holds) in the totals for the whole trace: in session 9's quiet soak, RSS
    +100 MB and full collections of up to 133 ms, none with the timer not started.
    """
    owner = getattr(cb, "__self__", None)
    if isinstance(owner, asyncio.Task):
        coro = owner.get_coro()
        return getattr(coro, "cr_code", None) or type(coro)
    while isinstance(cb, functools.partial):
        cb = cb.func
    f = getattr(cb, "__func__", cb)
    return f"{getattr(f, '__module__', None) or '?'}.{getattr(f, '__qualname__', None) or type(f).__qualname__}"


def callback_key_name(key) -> str:
    """``module.qualname`` of a :func:`_callback_key` (a code object, a type or already a name)."""
    if isinstance(key, str):
        return key
    if hasattr(key, "co_qualname"):
        parts = key.co_filename.replace("\\", "/").rsplit("/", 2)
        return f"{'/'.join(parts[-2:])} {key.co_qualname}"
    return f"{getattr(key, '__module__', '?')}.{getattr(key, '__qualname__', repr(key))}"


class CallbackTimer:
    """Wall and thread-CPU time of every event-loop callback of this process, by callback (module docstring).

    :meth:`start` replaces ``asyncio.events.Handle._run`` (timer handles too)
    for the whole process until :meth:`stop`: one loop per process here.
    ``totals``: name → count, wall s, CPU s, max wall s. ``slow``: every
    callback of ``keep_over`` s or more as (start on ``time.monotonic``, wall s,
    CPU s, name), at most ``max_slow`` of them. About 1 µs per callback.
    """

    def __init__(self, keep_over: float = 0.002, max_slow: int = 200_000):
        self.keep_over, self.max_slow = float(keep_over), int(max_slow)
        self._totals: dict = {}
        self._slow: list = []
        self._orig = None

    def start(self) -> "CallbackTimer":
        if self._orig is not None:
            raise RuntimeError("CallbackTimer already started")
        orig = self._orig = asyncio.events.Handle._run
        totals, slow, keep_over, max_slow = self._totals, self._slow, self.keep_over, self.max_slow
        wall_clock, cpu_clock = time.monotonic, time.thread_time

        def timed_run(handle):
            w0, c0 = wall_clock(), cpu_clock()
            try:
                return orig(handle)
            finally:
                wall, cpu = wall_clock() - w0, cpu_clock() - c0
                key = _callback_key(handle._callback)
                e = totals.get(key)
                if e is None:
                    e = totals[key] = [0, 0.0, 0.0, 0.0]
                e[0] += 1
                e[1] += wall
                e[2] += cpu
                if wall > e[3]:
                    e[3] = wall
                if wall >= keep_over and len(slow) < max_slow:
                    slow.append((w0, wall, cpu, key))

        asyncio.events.Handle._run = timed_run
        return self

    def stop(self) -> None:
        if self._orig is not None:
            asyncio.events.Handle._run = self._orig
            self._orig = None

    @property
    def totals(self) -> dict:
        out: dict = {}
        for key, (n, wall, cpu, top) in self._totals.items():
            e = out.setdefault(callback_key_name(key), [0, 0.0, 0.0, 0.0])
            e[0] += n
            e[1] += wall
            e[2] += cpu
            e[3] = max(e[3], top)
        return {k: {"count": n, "wall_s": w, "cpu_s": c, "max_ms": 1e3 * m} for k, (n, w, c, m) in out.items()}

    @property
    def slow(self) -> list[tuple[float, float, float, str]]:
        names = {k: callback_key_name(k) for k in {k for *_, k in self._slow}}
        return [(t, w, c, names[k]) for t, w, c, k in self._slow]


def overlap_by_callback(waits: np.ndarray, callbacks: list[tuple[float, float, float, str]]) -> dict[str, float]:
    """Seconds each callback name ran inside the waits, summed over the waits.

    ``waits``: (n, 2) [start, end] (e.g. a late packet's arrival and
    publication); ``callbacks``: (start, wall, CPU, name) rows as
    :attr:`CallbackTimer.slow` keeps them. A callback running while three
    packets waited counts three times (per name, runs of one callback do
    not overlap: the loop runs one at a time).
    """
    waits = np.asarray(waits, dtype=np.float64).reshape(-1, 2)
    by_name: dict[str, list] = {}
    for t, w, _, name in callbacks:
        by_name.setdefault(name, []).append((t, t + w))
    out = {}
    for name, iv in by_name.items():
        iv = np.array(sorted(iv))
        starts, lengths = iv[:, 0], iv[:, 1] - iv[:, 0]
        before = np.concatenate([[0.0], np.cumsum(lengths)])  # time of the intervals wholly before each one

        def covered(x):
            """Time of the intervals before each x (disjoint, sorted): those before the one x is in, and its part."""
            j = np.maximum(np.searchsorted(starts, x, side="right") - 1, 0)
            return before[j] + np.clip(x - starts[j], 0.0, lengths[j])

        out[name] = float(np.sum(covered(waits[:, 1]) - covered(waits[:, 0])))
    return dict(sorted(out.items(), key=lambda kv: -kv[1]))


class LoopTrace:
    """What ``--trace`` keeps of one event loop: a probe's lateness, the stall tracer, the callback timer, timed calls.

    ``timed``: (owner, attribute, size) triples: each call of
    ``owner.attribute`` is kept as (start, wall s, size(args)) in
    ``calls[attribute]`` (e.g. ``ReceiverGroup.feed`` with the number of
    datagrams it was given). Start and stop it in the loop's thread, inside
    the loop (:meth:`start` starts the probe task).
    """

    def __init__(self, tick: float = 0.005, threshold: float = 0.010, keep_over: float = 0.002, timed=()):
        self.tick = float(tick)
        self.stalls = StallTracer(tick, threshold=threshold)
        self.callbacks = CallbackTimer(keep_over=keep_over)
        self.calls: dict[str, list] = {}
        self.lateness: list[tuple[float, float]] = []
        self.collections: list[tuple[float, float, int]] = []  # (start, pause s, generation) of every collection
        self._gc_start = 0.0
        self._timed = list(timed)
        self._saved: list = []
        self._stop = asyncio.Event()
        self._probe = None

    def _wrap(self, owner, attr, size) -> None:
        fn = getattr(owner, attr)
        rows = self.calls.setdefault(attr, [])
        clock = time.monotonic

        def timed(*args, **kwargs):
            t = clock()
            try:
                return fn(*args, **kwargs)
            finally:
                rows.append((t, clock() - t, size(args)))

        self._saved.append((owner, attr, fn))
        setattr(owner, attr, timed)

    def _on_gc(self, phase: str, info: dict) -> None:
        if phase == "start":
            self._gc_start = time.monotonic()
        else:
            self.collections.append((self._gc_start, time.monotonic() - self._gc_start, info.get("generation", -1)))

    async def _run_probe(self) -> None:
        loop = asyncio.get_running_loop()
        while not self._stop.is_set():
            t = loop.time()
            await asyncio.sleep(self.tick)
            self.stalls.beat()
            self.lateness.append((time.monotonic(), loop.time() - t - self.tick))

    def start(self) -> "LoopTrace":
        for owner, attr, size in self._timed:
            self._wrap(owner, attr, size)
        self.stalls.start()
        self.callbacks.start()
        gc.callbacks.append(self._on_gc)
        self._probe = asyncio.ensure_future(self._run_probe())
        return self

    async def stop(self) -> None:
        self._stop.set()
        if self._probe is not None:
            await self._probe
        self.callbacks.stop()
        self.stalls.stop()
        if self._on_gc in gc.callbacks:
            gc.callbacks.remove(self._on_gc)
        for owner, attr, fn in reversed(self._saved):
            setattr(owner, attr, fn)
        self._saved.clear()

    def result(self, top: int = 12) -> dict:
        """Picklable: the summaries and the raw rows (slow callbacks, timed calls) for attributing latency."""
        late = np.array([x for _, x in self.lateness]) if self.lateness else np.zeros(1)
        totals = sorted(self.callbacks.totals.items(), key=lambda kv: -kv[1]["wall_s"])[:top]
        gcs = np.array(self.collections, dtype=np.float64).reshape(-1, 3)
        by_gen = {f"gen{g}": {"count": int((gcs[:, 2] == g).sum()), "total_ms": 1e3 * float(gcs[gcs[:, 2] == g, 1].sum()),
                              "max_ms": 1e3 * float(gcs[gcs[:, 2] == g, 1].max(initial=0.0))} for g in range(3)}
        return {
            "collections": by_gen,
            "probe_lateness_ms": {"p99": 1e3 * float(np.percentile(late, 99)), "max": 1e3 * float(late.max()),
                                  "over_10ms": int((late > 0.010).sum()), "n": len(self.lateness)},
            "stalls_over_10ms": summarize(self.stalls.stalls, over=0.010, top=6),
            "callbacks": dict(totals),
            # Collections of 1 ms or more ride along as callbacks named by generation: they ran inside some callback,
            # so their share of the late packets' waits is part of that callback's, shown apart.
            "slow_callbacks": self.callbacks.slow + [(t, w, w, f"gc gen{int(g)}") for t, w, g in gcs if w >= 0.001],
            "calls": {k: np.array(v, dtype=np.float64).reshape(-1, 3) for k, v in self.calls.items()},
        }
