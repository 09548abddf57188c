"""Mutation review (session 9) of the serve session (streaming/session.py): what the suite left open.

A stop requested before :meth:`Session.run` starts (a signal or a caller's ``request_stop`` while the session is
still being built) must end the session as soon as it runs: ``run`` sets its fresh stop event when a stop was
already asked for. Dropping that left the suite green, and such a session ran until its ``duration`` (or for ever).

A session that cannot start (a UDP port in use) still sets :attr:`Session.ready`, so a caller waiting for it
learns at once that it failed; leaving that to the success path left the suite green (the caller waited out
its timeout).

:func:`with_strategy` (``serve --strategy/--filter``) resets a node's filter options only when its filter changes:
options of a filter named again are kept. Resetting them regardless left the suite green.
"""

import asyncio
import dataclasses
import socket

from wsnmocap.streaming import ServeConfig, Session, arm_body
from wsnmocap.streaming.session import with_strategy


def test_a_stop_requested_before_the_session_runs_ends_it_as_it_starts():
    """The session's duration (20 s) bounds a session that missed the stop; its elapsed time counts from its start
    (after the warm-up, which may compile kernels on a cold cache)."""
    session = Session(ServeConfig(body=arm_body(), udp_ports=(0,), status=False, status_interval=0.05, duration=20.0),
                      install_signals=False)
    session.request_stop()
    result = asyncio.run(session.run())
    assert result.started and result.errors == [] and session.finished.is_set()
    # Stopped at its first look at the stop, not by its duration (20 s). Not 10 s: in a loaded full suite the start-up
    # (a worker's big heap collected and frozen) took 11.5 s at load 7.
    assert result.elapsed < 18.0


def test_with_strategy_keeps_the_options_of_a_filter_named_again_and_drops_those_of_one_replaced():
    body = arm_body()
    tuned = dataclasses.replace(body.nodes[0].estimator, filter="madgwick", filter_options={"beta": 0.2})
    body = dataclasses.replace(body, nodes=(dataclasses.replace(body.nodes[0], estimator=tuned), *body.nodes[1:]))
    same = with_strategy(body, strategy="hold", filter="madgwick")
    assert same.nodes[0].estimator.filter_options == {"beta": 0.2} and same.nodes[0].estimator.strategy == "hold"
    other = with_strategy(body, filter="mahony")
    assert other.nodes[0].estimator.filter == "mahony" and other.nodes[0].estimator.filter_options == {}
    assert with_strategy(body) is body


def test_a_session_that_cannot_open_its_port_is_ready_at_once_and_says_why():
    taken = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    taken.bind(("127.0.0.1", 0))
    try:
        session = Session(ServeConfig(body=arm_body(), udp_ports=(taken.getsockname()[1],), status=False),
                          install_signals=False)
        result = asyncio.run(session.run())
    finally:
        taken.close()
    assert session.ready.is_set() and session.finished.is_set()
    assert not result.started and len(result.errors) == 1 and result.errors[0].startswith("session failed: ")
