"""Mutation review (session 9) of the serve session (streaming/session.py): what the suite left open.

A stop requested before :meth:`Session.run` starts (a signal or a caller's ``request_stop`` while the session is
still being built) must end the session as soon as it runs: ``run`` sets its fresh stop event when a stop was
already asked for. Dropping that left the suite green, and such a session ran until its ``duration`` (or for ever).
"""

import asyncio

from wsnmocap.streaming import ServeConfig, Session, arm_body


def test_a_stop_requested_before_the_session_runs_ends_it_as_it_starts():
    """The session's duration (20 s) bounds a session that missed the stop; its elapsed time counts from its start
    (after the warm-up, which may compile kernels on a cold cache)."""
    session = Session(ServeConfig(body=arm_body(), udp_ports=(0,), status=False, status_interval=0.05, duration=20.0),
                      install_signals=False)
    session.request_stop()
    result = asyncio.run(session.run())
    assert result.started and result.errors == [] and session.finished.is_set()
    assert result.elapsed < 10.0  # stopped at its first look at the stop, not by its duration
