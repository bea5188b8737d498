"""The loop's contract: one rounding for every gap count, one authority value, one repeat rule."""

from __future__ import annotations

import itertools

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from furuta_core.analysis import stamp_gaps
from furuta_core.contract import (
    AUTHORITY_VALUES,
    DRIVE,
    FIELDS,
    LOOP_TOPICS,
    RepeatRule,
    authorises,
    sample_steps,
    sample_steps_array,
)
from furuta_core.supervisor import SupervisorState

PERIOD = 1_000_000


def test_only_the_balancing_state_authorises_the_actuator() -> None:
    assert set(AUTHORITY_VALUES) == {s.value for s in SupervisorState}
    assert [v for v in AUTHORITY_VALUES if authorises(v)] == [DRIVE] == ['balancing']
    for frame in ('', 'BALANCING', 'balancing ', ' balancing', 'waiting', 'fault'):
        assert not authorises(frame), frame


def test_every_loop_topic_has_its_fields_stated() -> None:
    assert set(FIELDS) == set(LOOP_TOPICS) and len(LOOP_TOPICS) == len(set(LOOP_TOPICS))


def test_sample_steps_rounds_half_up_in_integers() -> None:
    assert sample_steps(PERIOD, PERIOD) == 1
    assert sample_steps(2 * PERIOD + PERIOD // 2, PERIOD) == 3      # round() would say 2
    assert sample_steps(2 * PERIOD + PERIOD // 2 - 1, PERIOD) == 2
    assert sample_steps(0, PERIOD) == 0
    assert sample_steps(-PERIOD, PERIOD) == -1


@given(st.lists(st.integers(-10**12, 10**12), max_size=50), st.integers(1, 10**7))
def test_the_array_form_equals_the_scalar_form(deltas: list[int], period: int) -> None:
    array = sample_steps_array(np.array(deltas, dtype=np.int64), period)
    assert array.tolist() == [sample_steps(d, period) for d in deltas]


def test_the_bag_statistics_count_a_half_period_gap_as_the_nodes_do() -> None:
    stamps = np.array([0, 2 * PERIOD + PERIOD // 2, 3 * PERIOD + PERIOD // 2], dtype=np.int64)
    gaps = stamp_gaps(stamps, PERIOD)
    lost_by_steps = sum(sample_steps(b - a, PERIOD) - 1 for a, b in itertools.pairwise(stamps))
    assert gaps.dropped == lost_by_steps == 2


def test_the_repeat_rule_repeats_only_the_stamp_answered_last() -> None:
    rule = RepeatRule()
    assert not rule.is_repeat(0)                 # nothing answered yet
    rule.answer(5)
    assert rule.is_repeat(5) and rule.is_repeat(5)
    assert not rule.is_repeat(4) and not rule.is_repeat(6)
    rule.answer(6)
    assert not rule.is_repeat(5) and rule.is_repeat(6)
    assert rule.repeats == 3
