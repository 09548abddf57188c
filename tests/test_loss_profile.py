"""Profile strings (parse / to_string round trip) and parameter validation."""

import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wsnmocap.loss import (
    BernoulliLoss,
    BurstLoss,
    GilbertElliottLoss,
    LognormalLoss,
    NoLoss,
    TraceLoss,
    inject,
    loss_events,
    loss_statistics,
    lost_run_lengths,
    n_packets,
    packetize,
    parse_profile,
    read_trace,
    received_mask,
    write_trace,
)

# --- parsing known strings -------------------------------------------------------------------


@pytest.mark.parametrize(
    "text, model",
    [
        ("none", NoLoss()),
        ("  NONE ", NoLoss()),
        ("none:", NoLoss()),
        ("bernoulli:0.1", BernoulliLoss(0.1)),
        ("bernoulli:p=0.1", BernoulliLoss(0.1)),
        ("Bernoulli : P = 1e-1", BernoulliLoss(0.1)),
        ("ge:p=0.028,r=0.25", GilbertElliottLoss(0.028, 0.25)),
        ("ge:r=0.25,p=0.028", GilbertElliottLoss(0.028, 0.25)),
        ("gilbert-elliott:p=0.028,r=0.25", GilbertElliottLoss(0.028, 0.25)),
        ("ge:p=0.1,r=0.5,loss_good=0.01,loss_bad=0.8", GilbertElliottLoss(0.1, 0.5, 0.01, 0.8)),
        ("burst:at=80,packets=4", BurstLoss(80, 4)),
        ("burst:at=80;400,packets=4", BurstLoss((80, 400), (4, 4))),
        ("burst:at=80;400,packets=4;2", BurstLoss((80, 400), (4, 2))),
        (
            "lognormal:mu_on=3,sigma_on=1,mu_off=1.5,sigma_off=0.5",
            LognormalLoss(3.0, 1.0, 1.5, 0.5),
        ),
        (
            "lognormal:sigma_off=0.5,mu_off=1.5,sigma_on=1,mu_on=3",
            LognormalLoss(3.0, 1.0, 1.5, 0.5),
        ),
    ],
)
def test_parse_known_profiles(text, model):
    got = parse_profile(text)
    assert got == model and type(got) is type(model)


@pytest.mark.parametrize(
    "model, text",
    [
        (NoLoss(), "none"),
        (BernoulliLoss(0.1), "bernoulli:0.1"),
        (GilbertElliottLoss(0.028, 0.25), "ge:p=0.028,r=0.25"),
        (GilbertElliottLoss(0.028, 0.25, loss_bad=0.9), "ge:p=0.028,r=0.25,loss_bad=0.9"),
        (BurstLoss(80, 4), "burst:at=80,packets=4"),
        (BurstLoss((80, 400), (4, 2)), "burst:at=80;400,packets=4;2"),
        (LognormalLoss(3, 1, 1.5, 0.5), "lognormal:mu_on=3.0,sigma_on=1.0,mu_off=1.5,sigma_off=0.5"),
    ],
)
def test_canonical_strings(model, text):
    assert model.to_string() == text == str(model)


def test_trace_profile_round_trip(tmp_path):
    f = tmp_path / "t.txt"
    f.write_text("0 2 3\n")
    for text in (
        f"trace:{f}",
        f"trace:{f},kind=seq",
        f"trace:{f},wrap=true",
        f"trace:{f},kind=seq,wrap=true,length=9,modulus=16",
    ):
        m = parse_profile(text)
        assert isinstance(m, TraceLoss)
        assert m.to_string() == text
        assert parse_profile(m.to_string()) == m
    m = parse_profile(f"trace: {f} , wrap = yes , kind = SEQ")
    assert m == TraceLoss(str(f), kind="seq", wrap=True)
    np.testing.assert_array_equal(m.sample(6, 0), [1, 0, 1, 1, 1, 0])


# --- hypothesis round trips ------------------------------------------------------------------

prob = st.floats(0.0, 1.0, allow_nan=False)
prob_pos = st.floats(0.0, 1.0, exclude_min=True, allow_nan=False)
real = st.floats(-50.0, 50.0, allow_nan=False, allow_infinity=False)
nonneg = st.floats(0.0, 10.0, allow_nan=False, allow_infinity=False)

models = st.one_of(
    st.just(NoLoss()),
    st.builds(BernoulliLoss, prob),
    st.builds(GilbertElliottLoss, prob, prob_pos, prob, prob),
    st.lists(st.integers(0, 10**6), min_size=1, max_size=4).flatmap(
        lambda at: st.builds(
            BurstLoss,
            st.just(tuple(at)),
            st.one_of(
                st.integers(1, 1000),
                st.lists(st.integers(1, 1000), min_size=len(at), max_size=len(at)).map(tuple),
            ),
        )
    ),
    st.builds(LognormalLoss, real, nonneg, real, nonneg),
)


@given(models)
@settings(max_examples=200, deadline=None)
def test_round_trip(model):
    text = model.to_string()
    back = parse_profile(text)
    assert back == model
    assert back.to_string() == text


@given(models, st.integers(0, 300))
@settings(max_examples=50, deadline=None)
def test_round_trip_draws_identically(model, n):
    np.testing.assert_array_equal(
        parse_profile(model.to_string()).sample(n, 5), model.sample(n, 5)
    )


# --- malformed strings and bad parameters ----------------------------------------------------


@pytest.mark.parametrize(
    "text, fragment",
    [
        ("", "names no loss model"),
        (":0.1", "names no loss model"),
        ("gauss:0.1", "unknown loss model 'gauss'"),
        ("none:0.1", "none: takes no parameters, got '0.1'"),
        ("bernoulli", "missing parameter 'p'"),
        ("bernoulli:", "missing parameter 'p'"),
        ("bernoulli:abc", "parameter p='abc' is not a number"),
        ("bernoulli:1.5", "p must be in [0, 1], got 1.5"),
        ("bernoulli:-0.1", "p must be in [0, 1], got -0.1"),
        ("bernoulli:nan", "p must be finite"),
        ("bernoulli:0.1,0.2", "expected key=value, got '0.2'"),
        ("bernoulli:q=0.1", "unknown parameter 'q'"),
        ("ge:p=0.1", "missing parameter 'r'"),
        ("ge:r=0.1", "missing parameter 'p'"),
        ("ge:p=0.1,r=0", "r must be in (0, 1], got 0.0"),
        ("ge:p=0.1,r=1.01", "r must be in (0, 1], got 1.01"),
        ("ge:p=1.2,r=0.5", "p must be in [0, 1], got 1.2"),
        ("ge:p=0.1,r=0.5,loss_good=2", "loss_good must be in [0, 1], got 2.0"),
        ("ge:p=0.1,r=0.5,loss_bad=-1", "loss_bad must be in [0, 1], got -1.0"),
        ("ge:p=0.1,r=0.5,x=1", "unknown parameter 'x'"),
        ("ge:p=0.1,p=0.2,r=0.5", "parameter 'p' given twice"),
        ("ge:p0.1,r=0.5", "expected key=value, got 'p0.1'"),
        ("ge:p=,r=0.5", "parameter 'p' has no value"),
        ("ge:p=0.1,,r=0.5", "empty parameter"),
        ("ge:p=0.1,r=0.5,", "empty parameter"),
        ("burst:at=80", "missing parameter 'packets'"),
        ("burst:packets=4", "missing parameter 'at'"),
        ("burst:at=80,packets=0", "packets must be >= 1, got 0"),
        ("burst:at=80,packets=4.5", "parameter packets='4.5' is not an integer"),
        ("burst:at=-1,packets=4", "at must be >= 0, got -1"),
        ("burst:at=80;,packets=4", "parameter at='80;' has an empty list item"),
        ("burst:at=80;400,packets=4;2;1", "packets must be one value or one per burst"),
        ("lognormal:mu_on=1,sigma_on=1,mu_off=1", "missing parameter 'sigma_off'"),
        ("lognormal:mu_on=1,sigma_on=-1,mu_off=1,sigma_off=1", "sigma_on must be >= 0"),
        ("lognormal:mu_on=1,sigma_on=1,mu_off=inf,sigma_off=1", "mu_off must be finite"),
        ("lognormal:mu_on=1,sigma_on=1,mu_off=1,sigma_off=1,mu=2", "unknown parameter 'mu'"),
        ("trace:", "missing file name (path)"),
        ("trace:/nonexistent/trace.txt", "path: cannot read trace file '/nonexistent/trace.txt'"),
    ],
)
def test_bad_profiles_raise_naming_the_problem(text, fragment):
    with pytest.raises(ValueError, match=re.escape(fragment)):
        parse_profile(text)


def test_bad_trace_profiles_name_the_problem(tmp_path):
    f = tmp_path / "t.txt"
    f.write_text("1\n0\n")
    g = tmp_path / "s.txt"
    g.write_text("0 3\n")
    cases = [
        (f"trace:{f},kind=csv", "kind must be one of auto, flags, seq, got 'csv'"),
        (f"trace:{f},wrap=maybe", "parameter wrap='maybe' is not true/false"),
        (f"trace:{f},loop=true", "unknown parameter 'loop'"),
        (f"trace:{f},kind=seq,length=0", "length must be >= 1, got 0"),
        (f"trace:{f},kind=seq,modulus=1", "modulus must be >= 2, got 1"),
        (f"trace:{g},kind=seq,length=3", "length=3 is shorter than trace"),
        (f"trace:{f},kind=flags,length=5", "length and modulus apply to kind='seq'"),
    ]
    for text, fragment in cases:
        with pytest.raises(ValueError, match=re.escape(fragment)):
            parse_profile(text)


def test_bad_trace_files(tmp_path):
    cases = [
        ("1\n0\n2x\n", "flags", "line 3: flags must be 0 or 1, got '2'"),
        ("3 5 4\n", "seq", "line 1: sequence numbers must increase, 4 follows 5"),
        ("3 5 -4\n", "seq", "sequence numbers must be non-negative integers, got '-4'"),
        ("1 2 300\n", "seq", "sequence number 300 >= modulus=256"),
        ("# nothing\n\n", "auto", "holds no packets"),
    ]
    for i, (text, kind, fragment) in enumerate(cases):
        f = tmp_path / f"bad{i}.txt"
        f.write_text(text)
        modulus = 256 if "modulus" in fragment else None
        with pytest.raises(ValueError, match=re.escape(fragment)):
            read_trace(f, kind, modulus=modulus)


@pytest.mark.parametrize(
    "call, fragment",
    [
        (lambda: packetize(-1), "n_samples must be >= 0, got -1"),
        (lambda: packetize(10, 0), "samples_per_packet must be >= 1, got 0"),
        (lambda: packetize(10, 2.5), "samples_per_packet must be an integer"),
        (lambda: packetize(10.0), "n_samples must be an integer"),
        (lambda: n_packets(10, True), "samples_per_packet must be an integer"),
        (lambda: received_mask([1, 1], 13, 6), "packet_received must have ceil(n_samples/samples_per_packet) = 3"),
        (lambda: received_mask([1, 2, 1], 13, 6), "packet_received must hold booleans or 0/1 values"),
        (lambda: received_mask([1], -1, 6), "n_samples must be >= 0"),
        (lambda: received_mask([1], 6, 0), "samples_per_packet must be >= 1"),
        (lambda: lost_run_lengths(np.ones((2, 2), bool)), "received_mask must be one-dimensional"),
        (lambda: lost_run_lengths(["a"]), "received_mask must hold booleans or 0/1 values"),
        (lambda: loss_events([0.5]), "received_mask must hold booleans or 0/1 values, got"),
        (lambda: loss_statistics([[1]]), "received must be one-dimensional"),
        (lambda: BernoulliLoss(0.1).sample(-1, 0), "n_packets must be >= 0, got -1"),
        (lambda: BernoulliLoss(0.1).sample(10, None), "seed must be a non-negative int"),
        (lambda: BernoulliLoss(0.1).sample(10, -3), "seed must be a non-negative int"),
        (lambda: BernoulliLoss(0.1).sample(10, "x"), "seed must be a non-negative int"),
        (lambda: NoLoss().sample(10, 1.5), "seed must be a non-negative int"),
        (lambda: BurstLoss(80, 4).sample(10, 0, samples_per_packet=0), "samples_per_packet must be >= 1"),
        (lambda: BernoulliLoss("0.1"), "p must be a real number"),
        (lambda: GilbertElliottLoss(0.1, 0.0), "r must be in (0, 1], got 0.0"),
        (lambda: GilbertElliottLoss(0.1, 0.2, loss_good=float("nan")), "loss_good must be finite"),
        (lambda: BurstLoss((), 4), "at must list at least one burst position"),
        (lambda: BurstLoss(8.5, 4), "at must be an integer"),
        (lambda: BurstLoss(80, True), "packets must be an integer"),
        (lambda: BurstLoss(80, 4).first_lost_packets(0), "samples_per_packet must be >= 1"),
        (lambda: LognormalLoss(1, 1, 1, -0.1), "sigma_off must be >= 0"),
        (lambda: LognormalLoss.from_seconds(1, 1, 1, 1, packet_period=0), "packet_period must be > 0"),
        (lambda: TraceLoss(""), "path must name a trace file"),
        (lambda: write_trace("/tmp/never-written.txt", [1, 0], kind="auto"), "kind must be 'flags' or 'seq'"),
        (lambda: inject(-5, "none", 0), "n_samples must be >= 0, got -5"),
        (lambda: inject(10, "none", 0, samples_per_packet=0), "samples_per_packet must be >= 1"),
        (lambda: inject(10, 3.0, 0), "model must be a LossModel or a profile string"),
        (lambda: inject(10, "bernoulli:2", 0), "p must be in [0, 1], got 2.0"),
        (lambda: inject(10, "ge:p=0.1,r=0.2", None), "seed must be a non-negative int"),
    ],
)
def test_bad_arguments_raise_naming_the_parameter(call, fragment):
    with pytest.raises(ValueError, match=re.escape(fragment)):
        call()


def test_trace_path_with_comma_cannot_become_a_profile(tmp_path):
    f = tmp_path / "a,b.txt"
    f.write_text("1\n")
    with pytest.raises(ValueError, match=re.escape("contains ','")):
        TraceLoss(str(f)).to_string()
