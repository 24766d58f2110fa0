"""Success rates, Wilson intervals and Pass@k against hand counts on a fixed table of trials."""

from __future__ import annotations

import itertools
from fractions import Fraction

import pytest

from evaluation.metrics import Outcome, pass_at_curve, pass_at_k, per_task_table, wilson_interval

# task -> seed -> the trials' outcomes (1 = success), in trial order
TRIALS = {
    "click-button": {1: [1, 0, 0], 2: [0, 0, 0]},
    "enter-text": {1: [1, 1, 1], 2: [0, 1, 0]},
}


def outcomes(table: dict[str, dict[int, list[int]]]) -> list[Outcome]:
    return [
        Outcome(task, seed, trial, bool(ok), steps=2)
        for task, seeds in table.items()
        for seed, trials in seeds.items()
        for trial, ok in enumerate(trials)
    ]


def fraction_of_k_subsets_with_a_success(trials: list[int], k: int) -> Fraction:
    """Pass@k by its definition: draw k of the n trials without replacement, did any pass?"""
    subsets = list(itertools.combinations(trials, k))
    return Fraction(sum(any(s) for s in subsets), len(subsets))


def test_pass_at_k_equals_the_hand_count_on_a_fixed_table() -> None:
    rows = {r.task_id: r for r in per_task_table(outcomes(TRIALS), ks=(1, 2, 3))}
    # click-button: seed 1 passed 1 of 3, seed 2 none; enter-text: 3 of 3 and 1 of 3.
    assert rows["click-button"].pass_at[1] == pytest.approx((1 / 3 + 0) / 2)
    assert rows["click-button"].pass_at[2] == pytest.approx((2 / 3 + 0) / 2)
    assert rows["click-button"].pass_at[3] == pytest.approx((1 + 0) / 2)
    assert rows["enter-text"].pass_at[1] == pytest.approx((1 + 1 / 3) / 2)
    assert rows["enter-text"].pass_at[3] == pytest.approx(1.0)
    overall = rows["Overall"]
    assert overall.pass_at[1] == pytest.approx(5 / 12)
    assert overall.pass_at[2] == pytest.approx(7 / 12)
    assert overall.pass_at[3] == pytest.approx(3 / 4)
    assert (overall.problems, overall.episodes, overall.successes) == (4, 12, 5)
    assert overall.success_rate == pytest.approx(5 / 12)
    assert list(rows) == ["click-button", "enter-text", "Overall"]  # the overall row last


@pytest.mark.parametrize(
    "trials", [[1, 0, 0, 1, 0], [0, 0, 0, 0, 1], [1, 1, 1, 1, 1], [0] * 6, [0, 1, 0, 0, 0, 0, 1]]
)
def test_unbiased_estimator_equals_the_definition(trials: list[int]) -> None:
    for k in range(1, len(trials) + 1):
        expected = fraction_of_k_subsets_with_a_success(trials, k)
        assert pass_at_k(len(trials), sum(trials), k) == pytest.approx(float(expected))


def test_pass_at_k_needs_k_trials_and_the_curve_stops_there() -> None:
    with pytest.raises(ValueError, match="at least 3 trials"):
        pass_at_k(2, 1, 3)
    uneven = outcomes({"a": {1: [1, 0, 1], 2: [0, 1]}})
    row = per_task_table(uneven, ks=(1, 3))[0]
    assert row.pass_at[3] is None  # seed 2 has only two trials
    assert row.pass_at[1] == pytest.approx((2 / 3 + 1 / 2) / 2)
    assert [k for k, _ in pass_at_curve(uneven, 3)] == [1, 2]
    assert pass_at_curve(outcomes(TRIALS), 3) == [
        (1, pytest.approx(5 / 12)),
        (2, pytest.approx(7 / 12)),
        (3, pytest.approx(3 / 4)),
    ]


def test_wilson_interval_matches_published_values() -> None:
    low, high = wilson_interval(8, 10)
    assert (round(low, 4), round(high, 4)) == (0.4902, 0.9433)
    low, high = wilson_interval(0, 10)
    assert low == 0.0 and round(high, 4) == 0.2775
    low, high = wilson_interval(10, 10)
    assert round(low, 4) == 0.7225 and high == pytest.approx(1.0)
    assert wilson_interval(0, 0) == (0.0, 1.0)
    with pytest.raises(ValueError):
        wilson_interval(3, 2)


def test_errored_episodes_count_as_failures_and_are_reported() -> None:
    items = [
        Outcome("a", 1, 0, True, steps=1),
        Outcome("a", 2, 0, False, errored=True, steps=0),
        Outcome("a", 3, 0, False, steps=4),
    ]
    row = per_task_table(items, ks=(1,))[0]
    assert (row.episodes, row.successes, row.errors) == (3, 1, 1)
    assert row.success_rate == pytest.approx(1 / 3)
    assert row.mean_steps == pytest.approx(5 / 3)
