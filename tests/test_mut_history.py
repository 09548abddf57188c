"""Mutation review (session 6) of the 76-bit v2 history word (wsnmocap.node.history): cases the suite left open.

Each test fails on a mutation of ``history.py`` that left the rest of the suite green (named in its docstring).
The expected values follow from the word's definition (module docstring of :mod:`wsnmocap.node.history`):
entry ``j`` reads ``mantissa · 2**(e − 14)`` rad, plus, with the prediction bit, the decoded entry ``j − 1`` times
``spans[j] / spans[j − 1]``; a mantissa has ``m`` bits, so it reaches ``±(2**(m−1) − 1)`` steps.
"""

import numpy as np
import pytest

from wsnmocap.node.history import HISTORY_BITS, PREDICT_BIT, decode_history, encode_history, mantissa_bits

K, EXP_BITS = 5, 2
TOP = (1 << (mantissa_bits(K, EXP_BITS) - 1)) - 1  # largest mantissa magnitude: 7 with 4-bit mantissas


def test_default_layout_has_four_bit_mantissas_and_a_free_prediction_bit():
    assert mantissa_bits(K, EXP_BITS) == 4 and TOP == 7
    assert PREDICT_BIT == HISTORY_BITS - 1 == 75


def test_a_predicted_residual_over_seven_rad_takes_the_largest_exponent():
    """Spans 1 then 3: entry 1 is predicted as 3 × entry 0 (9 rad about x) and is −3 rad, a residual of −12 rad.
    Seven steps must reach 12 rad, so the step is 2 rad: exponent 15, the largest the 4-bit base allows
    (2**(15 − 14)). Every entry then reads back within half its step. Mutation: the exponent search stops at 14
    (step 1 rad: the residual clips at 7 rad and entry 1 reads 5 rad off)."""
    spans = (1, 3, 1, 4, 4)
    h = np.array([[3.0, 0.5, -1.0], [-3.0, -1.2, 2.9], [0.1, 0.2, 0.3], [2.0, 2.0, -1.0], [-1.0, -2.0, 0.5]])
    word = encode_history(h, K, EXP_BITS, spans, predict=True)
    assert (word >> PREDICT_BIT) & 1
    out, known, steps = decode_history(word, K, EXP_BITS, spans)
    assert known.all()
    assert steps[1] == 2.0
    assert 12.0 / steps[1] <= TOP + 0.5 < 12.0 / (steps[1] / 2)  # the smallest step that reaches the residual
    assert np.all(np.abs(out - h) <= steps[:, None] / 2 + 1e-12)


@pytest.mark.parametrize("predict", [True, None])
def test_an_entry_after_an_unknown_one_is_read_without_prediction(predict):
    """Entry 1 unknown, entries 2.. known (a word the encoder accepts): entry 2 has no decoded predecessor, so the
    encoder sends it as its own value and the decoder must read it so, not as NaN plus a mantissa. Mutation: the
    decoder adds the prediction whenever the entry is known (``known[j − 1]`` dropped), making entry 2 NaN."""
    spans = (1, 1, 3, 4, 4)
    # Entries 3 and 4 are near 4/3 × and 1 × their predecessors: the predicted word reads back closer.
    h = np.array([[0.05, -0.02, 0.01], [np.nan] * 3, [0.03, 0.02, -0.03], [0.04, 0.027, -0.04], [0.04, 0.025, -0.042]])
    word = encode_history(h, K, EXP_BITS, spans, predict=predict)
    assert (word >> PREDICT_BIT) & 1
    out, known, steps = decode_history(word, K, EXP_BITS, spans)
    np.testing.assert_array_equal(known, [True, False, True, True, True])
    assert np.isnan(out[1]).all()
    assert np.all(np.abs(out[known] - h[known]) <= steps[known, None] / 2 + 1e-12)


def test_a_forced_prediction_does_not_clip_an_entry_after_an_unknown_one():
    """encode_history promises each exponent is the smallest that represents its entry (clipping only past 8 rad).
    Entry 2 (0.15 rad) follows the unknown entry 1, so it is sent as its own value (prediction 0), and its exponent
    range must come from its own value, not from a NaN residual (review 1's defect, fixed in session 6: it read back
    0.1 rad, 12 steps, off with ``predict=True``)."""
    spans = (1, 1, 3, 4, 4)
    h = np.array([[0.05, -0.02, 0.01], [np.nan] * 3, [0.12, 0.09, -0.15], [0.16, 0.12, -0.2], [0.18, 0.1, -0.22]])
    out, known, steps = decode_history(encode_history(h, K, EXP_BITS, spans, predict=True), K, EXP_BITS, spans)
    assert np.all(np.abs(out[known] - h[known]) <= steps[known, None] / 2 + 1e-12)
