import math

import pytest

from prior.schedule import cosine_decay


def test_constant_then_half_cosine_to_the_final_rate():
    rates = [cosine_decay(s, 10, 4, 1.0, 0.2) for s in range(11)]
    assert rates[:7] == [1.0] * 7
    assert rates[8] == pytest.approx(0.6) and rates[10] == pytest.approx(0.2)
    assert all(a >= b for a, b in zip(rates, rates[1:]))
    assert rates[7] == pytest.approx(0.2 + 0.8 * 0.5 * (1 + math.cos(math.pi / 4)))


def test_no_decay_and_a_decay_longer_than_the_run():
    assert {cosine_decay(s, 5, 0, 0.03, 0.0) for s in range(5)} == {0.03}
    # The cosine started before step 0: step 0 is already part way down.
    assert cosine_decay(0, 10, 20, 1.0, 0.0) == pytest.approx(0.5 * (1 + math.cos(math.pi / 2)))
