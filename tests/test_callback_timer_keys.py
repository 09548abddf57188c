"""benchmarks/stall_trace.CallbackTimer keeps no callback alive: one entry per ``def``, whatever made the callback.

Session 9's quiet soak grew by 100 MB and ran full collections of up to 133 ms with the timer
started, none without it: its totals were keyed by the callback object, so every closure,
``functools.partial`` or bound builtin made per call stayed referenced for the whole trace.
"""

import asyncio
import functools
import gc
import weakref

from bench_modules import load_benchmark

st = load_benchmark("stall_trace", "timer_keys_test")


class _Payload:
    """Something a callback holds (a datagram, a batch)."""


def _take(payload):
    pass


def test_fresh_closures_partials_and_bound_builtins_share_one_entry_and_are_not_kept():
    refs = []

    async def main():
        loop = asyncio.get_running_loop()
        timer = st.CallbackTimer(keep_over=10.0).start()
        try:
            for _ in range(50):
                p = _Payload()
                refs.append(weakref.ref(p))

                def closure(p=p):  # a fresh function object per call, as a per-datagram lambda is
                    _take(p)

                loop.call_soon(closure)
                loop.call_soon(functools.partial(_take, _Payload()))
                fut = loop.create_future()
                loop.call_soon(fut.set_result, None)  # a bound builtin made per call
                await asyncio.sleep(0)
                del p, closure, fut
        finally:
            timer.stop()
        return timer

    timer = asyncio.run(main())
    gc.collect()
    assert all(r() is None for r in refs)  # the timer holds no callback, nor what it held
    totals = timer.totals
    closure_name = [k for k in totals if k.endswith("<locals>.main.<locals>.closure")]
    assert len(closure_name) == 1 and totals[closure_name[0]]["count"] == 50
    assert totals[f"{__name__}._take"]["count"] == 50  # partials named by the function they wrap
    assert totals["?.Future.set_result"]["count"] == 50  # a builtin has no module: named by its qualname
    assert len(timer._totals) == len(totals)  # one key per name: no per-call keys left to merge
