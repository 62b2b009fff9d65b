"""Barriers read off safety formulas, and the OSQP CBF-QP."""

from __future__ import annotations

import numpy as np
import pytest

from envs.specs import spec_path
from stlmarl.shield import CbfQp, extract_barriers
from stlmarl.stl import STLError, load_spec


def spec_with(*safety: str, constants=None):
    formulas = [{"name": f"s{i}", "role": "safety", "weight": 1.0, "formula": f} for i, f in enumerate(safety)]
    formulas.append({"name": "task", "role": "task", "weight": 1.0, "formula": "eventually (a >= 0)"})
    return load_spec({"name": "toy", "window": 5, "constants": constants or {}, "formulas": formulas})


def test_barriers_from_formula_text():
    spec = spec_with("always[0, H] (a >= 1 and b - c > 2) and always (d <= 3)", constants={"H": 4})
    barriers = extract_barriers(spec)
    assert [b.name for b in barriers] == ["s0[0]", "s0[1]", "s0[2]"]
    signals = {
        "a": np.array([5.0, 0.0]),
        "b": np.array([4.0, 4.0]),
        "c": np.array([1.0, 3.0]),
        "d": np.array([1.0, 9.0]),
    }
    values = np.stack([b.value(signals) for b in barriers], axis=-1)
    np.testing.assert_allclose(values, [[4.0, 1.0, 2.0], [-1.0, -1.0, -6.0]])  # h - c per agent


def test_the_traffic_jam_spec_gives_one_barrier_per_lane():
    barriers = extract_barriers(load_spec(spec_path("traffic_jam")))
    assert [b.name for b in barriers] == ["safe_distance[0]", "safe_distance[1]", "safe_distance[2]", "turn_room[3]"]
    assert barriers[1].formula.signals == {"dist_left_front", "speed", "speed_left_front"}


@pytest.mark.parametrize(
    "text",
    [
        "eventually (x >= 0)",
        "always (x >= 0 or y >= 0)",
        "always[2, 5] (x >= 0)",
        "always (eventually (x >= 0))",
        "not always (x >= 0)",
        "(x >= 0) until (y >= 0)",
        "always (x >= 0) or always (y >= 0)",
        "always (not (x >= 0))",
        "x >= 0",
    ],
)
def test_shapes_the_shield_cannot_enforce_are_named(text):
    with pytest.raises(STLError, match=r"safety formula 's0'.*cannot enforce"):
        extract_barriers(spec_with(text))


def test_a_spec_without_safety_formulas():
    spec = load_spec(
        {"name": "toy", "window": 3, "formulas": [{"name": "t", "role": "task", "weight": 1, "formula": "x >= 0"}]}
    )
    with pytest.raises(STLError, match="no safety formula"):
        extract_barriers(spec)


def test_qp_finds_the_least_correction():
    qp = CbfQp(low=[-5.0, -1.0], high=[3.0, 1.0], n_barriers=1)
    # barrier after the nominal control is -1, it grows 1 per unit of control 0: need +1
    u = qp.solve(u_q=np.array([1.0, 0.2]), h=np.array([-1.0]), grad=np.array([[1.0, 0.0]]), required=np.array([0.0]))
    np.testing.assert_allclose(u, [2.0, 0.2], atol=1e-5)
    # several barriers, a diagonal gradient: the projection onto both half-planes
    qp2 = CbfQp(low=[-5.0, -5.0], high=[5.0, 5.0], n_barriers=2)
    u = qp2.solve(np.zeros(2), h=np.array([-1.0, -1.0]), grad=np.eye(2), required=np.zeros(2))
    np.testing.assert_allclose(u, [1.0, 1.0], atol=1e-5)
    # the same solver object, set up once, serves the next problem (warm-started)
    u = qp.solve(np.array([0.0, 0.0]), h=np.array([-0.5]), grad=np.array([[0.0, 2.0]]), required=np.array([0.0]))
    np.testing.assert_allclose(u, [0.0, 0.25], atol=1e-5)
    assert qp.solves == 2
    assert qp.failures == 0


def test_qp_infeasible_or_nan_gives_none_never_an_exception():
    qp = CbfQp(low=[-1.0, -1.0], high=[1.0, 1.0], n_barriers=1)
    # needs +10 of control 0, the bounds allow 1: primal infeasible
    assert qp.solve(np.zeros(2), np.array([-10.0]), np.array([[1.0, 0.0]]), np.array([0.0])) is None
    assert qp.solve(np.zeros(2), np.array([np.nan]), np.array([[1.0, 0.0]]), np.array([0.0])) is None
    assert qp.solve(np.zeros(2), np.array([-1.0]), np.array([[np.inf, 0.0]]), np.array([0.0])) is None
    assert qp.failures == 3
    # and it still solves a good problem afterwards
    assert qp.solve(np.zeros(2), np.array([-0.5]), np.array([[1.0, 0.0]]), np.array([0.0])) is not None
