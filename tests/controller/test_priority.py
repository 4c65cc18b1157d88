"""The task-priority solver, eqs. (6)–(7), with one truncation for the inverse and the projector."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.support.oracle.priority import IDENTITY, PrioritySolver

seeds = st.integers(0, 2**32 - 1)


def random_stack(rng: np.random.Generator) -> list[tuple[np.ndarray, np.ndarray]]:
    """Levels 1–4 shaped like the controller's: 2 rows, 1 row, 6 rows, identity."""
    return [
        (rng.standard_normal((2, 7)), rng.standard_normal(2)),
        (rng.standard_normal((1, 7)), rng.standard_normal(1)),
        (rng.standard_normal((6, 7)), rng.standard_normal(6)),
        (IDENTITY, rng.standard_normal(7)),
    ]


def null_space_projector(A: np.ndarray) -> np.ndarray:
    """Independent reference: I − V·Vᵀ from a full SVD of the stacked rows (all ranks explicit)."""
    _, s, Vt = np.linalg.svd(A)
    r = int(np.sum(s > 1e-9 * s[0]))
    V = Vt[:r].T
    return np.eye(A.shape[1]) - V @ V.T


@settings(max_examples=60, deadline=None)
@given(seeds)
def test_highest_level_equality_holds_after_lower_levels_are_added(seed: int) -> None:
    rng = np.random.default_rng(seed)
    stack = random_stack(rng)
    solver = PrioritySolver(7, 1e-6)
    A1, b1 = stack[0]
    for depth in range(1, 5):
        qdd = solver.solve(stack[:depth]).qdd
        assert np.allclose(A1 @ qdd, b1, atol=1e-9)


@settings(max_examples=60, deadline=None)
@given(seeds)
def test_second_level_holds_when_feasible_in_the_first_ones_null_space(seed: int) -> None:
    rng = np.random.default_rng(seed)
    stack = random_stack(rng)
    solver = PrioritySolver(7, 1e-6)
    qdd = solver.solve(stack).qdd
    A2, b2 = stack[1]
    assert np.allclose(A2 @ qdd, b2, atol=1e-9)  # 2 + 1 rows < 7 joints: feasible


@settings(max_examples=60, deadline=None)
@given(seeds)
def test_projector_matches_an_independent_null_space_computation(seed: int) -> None:
    rng = np.random.default_rng(seed)
    stack = random_stack(rng)[:2]
    N = PrioritySolver(7, 1e-6).solve(stack).null_space
    reference = null_space_projector(np.vstack([A for A, _ in stack]))
    assert np.abs(N - reference).max() < 1e-10
    assert np.abs(N @ N - N).max() < 1e-10 and np.abs(N - N.T).max() < 1e-12


def test_zero_rows_use_no_degree_of_freedom() -> None:
    rng = np.random.default_rng(3)
    A1, b1 = rng.standard_normal((2, 7)), rng.standard_normal(2)
    rest = random_stack(rng)[1:]
    solver = PrioritySolver(7, 1e-3)
    with_zero_rows = solver.solve([(np.vstack((A1, np.zeros((3, 7)))), np.concatenate((b1, np.zeros(3))))] + rest)
    without = solver.solve([(A1, b1)] + rest)
    empty_level = solver.solve([(np.zeros((0, 7)), np.zeros(0)), (A1, b1)] + rest)
    assert np.allclose(with_zero_rows.qdd, without.qdd, atol=1e-12)
    assert np.allclose(empty_level.qdd, without.qdd, atol=1e-12)
    assert with_zero_rows.ranks[0] == 2 and empty_level.ranks[0] == 0


def test_rows_already_owned_by_a_higher_level_get_rank_zero_not_inverted_round_off() -> None:
    rng = np.random.default_rng(11)
    A1 = rng.standard_normal((3, 7))
    A2 = rng.standard_normal((2, 3)) @ A1  # in the row space of level 1: nothing left for level 2
    b1, b2 = rng.standard_normal(3), rng.standard_normal(2)
    sol = PrioritySolver(7, 1e-3).solve([(A1, b1), (A2, b2)])
    assert sol.ranks == [3, 0]
    assert np.allclose(sol.contributions[1], 0.0)
    # The trap the single tolerance avoids: NumPy's default rcond inverts the round-off of A2·N1.
    N1 = np.eye(7) - np.linalg.pinv(A1) @ A1
    assert np.abs(np.linalg.pinv(A2 @ N1)).max() > 1e6


def test_identity_level_takes_exactly_the_remaining_directions() -> None:
    rng = np.random.default_rng(5)
    A1, b1 = rng.standard_normal((3, 7)), rng.standard_normal(3)
    b4 = rng.standard_normal(7)
    sol = PrioritySolver(7, 1e-6).solve([(A1, b1), (IDENTITY, b4)])
    N1 = null_space_projector(A1)
    assert np.allclose(sol.contributions[1], N1 @ (b4 - sol.contributions[0]), atol=1e-12)
    assert sol.ranks == [3, 4]


def test_tolerance_outside_zero_one_is_refused() -> None:
    with pytest.raises(ValueError, match="tolerance"):
        PrioritySolver(7, 0.0)
