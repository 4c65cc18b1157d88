"""One-side SMC pieces: pos(), the ASG law with floor and relaxed commutation, and Theorem 1 in discrete time."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.support.oracle.priority import PrioritySolver
from controller.law.adaptive_gain import adapt_gain
from controller.smc import chattering_bound
from tests.support.oracle.smc import AdaptiveSwitchingGain, modified_constraint, pos


def test_pos_is_one_at_zero_and_above() -> None:
    assert pos(np.array([-1e-12, 0.0, 1e-12])).tolist() == [0.0, 1.0, 1.0]


def test_modified_constraint_adds_the_approach_term() -> None:
    assert modified_constraint(np.array([-0.1]), np.array([2.0]), np.array([0.05])) == pytest.approx([0.0])


def test_chattering_bound_is_ts_times_gain_times_weights() -> None:
    assert chattering_bound(0.02, 0.05, np.array([5.0, 4.0])) == pytest.approx([0.005, 0.004])


def test_asg_steps_up_while_violated_and_down_on_crossing_as_eq_21() -> None:
    asg = AdaptiveSwitchingGain(np.array([1.0]), np.array([10.0]), np.array([0.1]), ts=0.01)
    step = 0.1  # Ts·μ
    seq = [(-1.0, 1.0), (0.5, 1.0), (0.4, 1.0 + step), (0.3, 1.0 + 2 * step), (-0.2, 1.0 + step), (-0.1, 1.0 + step)]
    for phi, expected in seq:
        assert asg.update(np.array([phi]))[0] == pytest.approx(expected)


def _law_gains(phis: list[float], initial: float, mu: float, floor: float, ts: float, window: int = 1) -> list[float]:
    """The gains the law's compiled eq. (21) gives one row over ``phis``."""
    gain, run, gains = max(initial, floor), 0, []
    for phi in phis:
        gain, run = adapt_gain(phi, gain, run, window, floor, ts * mu)
        gains.append(gain)
    return gains


def test_the_laws_compiled_gain_steps_up_while_violated_and_down_on_crossing_as_eq_21() -> None:
    phis = [-1.0, 0.5, 0.4, 0.3, -0.2, -0.1, 0.0, 0.0]
    assert _law_gains(phis, 1.0, 10.0, 0.1, 0.01) == pytest.approx([1.0, 1.0, 1.1, 1.2, 1.1, 1.1, 1.1, 1.2])
    assert _law_gains([1.0, -1.0] * 5, 0.3, 100.0, 0.25, 0.01)[-1] == pytest.approx(0.25)  # never below the floor
    assert _law_gains([1.0] * 5 + [-1.0], 1.0, 10.0, 0.1, 0.01, window=3) == pytest.approx([1.0, 1.0, 1.0, 1.1, 1.2, 1.1])


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-1.0, 1.0), min_size=1, max_size=60), st.integers(1, 4), st.floats(0.0, 500.0))
def test_the_laws_compiled_gain_and_the_numpy_statement_of_eq_21_agree_bit_for_bit(
        phis: list[float], window: int, mu: float) -> None:
    asg = AdaptiveSwitchingGain(np.array([2.0]), np.array([mu]), np.array([0.5]), ts=0.001, window=window)
    numpy_gains = [float(asg.update(np.array([phi]))[0]) for phi in phis]
    assert _law_gains(phis, 2.0, mu, 0.5, 0.001, window) == numpy_gains


def test_asg_treats_phi_zero_as_violated_like_pos() -> None:
    asg = AdaptiveSwitchingGain(np.array([1.0]), np.array([10.0]), np.array([0.1]), ts=0.01)
    asg.update(np.array([0.0]))
    assert asg.update(np.array([0.0]))[0] == pytest.approx(1.1)


def test_asg_never_goes_below_its_floor() -> None:
    asg = AdaptiveSwitchingGain(np.array([0.3]), np.array([100.0]), np.array([0.25]), ts=0.01)
    for phi in [1.0, -1.0] * 5:
        g = asg.update(np.array([phi]))[0]
    assert g == pytest.approx(0.25)


def test_relaxed_commutation_waits_n_ticks_before_growing() -> None:
    asg = AdaptiveSwitchingGain(np.array([1.0]), np.array([10.0]), np.array([0.1]), ts=0.01, window=3)
    gains = [asg.update(np.array([phi]))[0] for phi in (1.0, 1.0, 1.0, 1.0, 1.0, -1.0)]
    assert gains == pytest.approx([1.0, 1.0, 1.0, 1.1, 1.2, 1.1])


def test_asg_without_adaptation_keeps_its_gain() -> None:
    asg = AdaptiveSwitchingGain(np.array([2.0, 3.0]), np.array([0.0, 0.0]), np.array([0.1, 0.1]), ts=0.01)
    for phi in ([1.0, 1.0], [-1.0, 1.0]):
        assert asg.update(np.array(phi)).tolist() == [2.0, 3.0]


def test_asg_refuses_a_non_positive_floor_or_window() -> None:
    with pytest.raises(ValueError, match="floor"):
        AdaptiveSwitchingGain(np.array([1.0]), np.array([1.0]), np.array([0.0]), ts=0.01)
    with pytest.raises(ValueError, match="window"):
        AdaptiveSwitchingGain(np.array([1.0]), np.array([1.0]), np.array([0.1]), ts=0.01, window=0)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_theorem_1_discrete_time_finite_entry_and_staying_inside(seed: int) -> None:
    """ẋ = d(t) + B·u with constraints φ = C·x − h ≤ 0 and u from (10) with u⁺ above the bound (11).

    Lfφ = C·d, so Σmax(Lfφᵢ, 0) ≤ Σ‖cᵢ‖·d_max. The proof's Lyapunov rate gives the entry time
    T ≤ V(0)/(min(W)·u⁺ − Σ‖cᵢ‖·d_max). In discrete time "inside" means within the chattering band,
    one tick's growth from the boundary, bounded a priori by Tₛ·(‖cᵢ‖·d_max + u⁺·max(W)·κ), κ the
    largest absolute row sum of L·(L_a)⁺ over active sets a; once inside, φ never leaves it.
    """
    rng = np.random.default_rng(seed)
    n, m = 4, 3
    B = rng.standard_normal((n, n)) + 3.0 * np.eye(n)
    C = rng.standard_normal((m, n))
    h = rng.uniform(0.5, 1.0, m)
    W = rng.uniform(0.5, 2.0, m)
    d_max = 1.0
    lf_bound = float(np.sum(np.linalg.norm(C, axis=1)) * d_max)
    u_plus = 2.0 * lf_bound / W.min()
    ts = 1e-3
    L = C @ B
    kappa = max(
        np.abs(L @ np.linalg.pinv(L[list(sub)])).sum(axis=1).max()
        for r in range(1, m + 1)
        for sub in itertools.combinations(range(m), r)
    )
    band = ts * (np.linalg.norm(C, axis=1) * d_max + u_plus * W.max() * kappa)

    x = rng.standard_normal(n)
    x += C.T @ np.linalg.solve(C @ C.T, (h + rng.uniform(0.5, 2.0, m)) - C @ x)  # start outside every constraint
    phi0 = C @ x - h
    assert (phi0 > 0).all()
    t_entry_bound = float(np.sum(phi0)) / (W.min() * u_plus - lf_bound)
    solver = PrioritySolver(n, 1e-9)
    freq = rng.uniform(0.5, 3.0, n)
    entered_at = None
    steps = int((t_entry_bound + 2.0) / ts)
    for k in range(steps):
        t = k * ts
        phi = C @ x - h
        active = phi >= 0.0
        if entered_at is None and (phi <= band).all():  # inside, up to the discrete chattering band
            entered_at = t
        if entered_at is not None:
            assert (phi <= band + 1e-12).all(), f"left the allowed region at t={t:.3f}: {phi} > {band}"
        u = solver.solve([(L[active], -(W[active] * u_plus))]).qdd if active.any() else np.zeros(n)
        d = d_max / np.sqrt(n) * np.sin(freq * t + seed % 7)
        x = x + ts * (d + B @ u)
    assert entered_at is not None and entered_at <= t_entry_bound + ts
