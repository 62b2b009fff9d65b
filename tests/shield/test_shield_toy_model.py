"""The shield is generic over a ScenarioModel: a one-dimensional car, no RLlib, no highway-env.

The car drives towards a wall at x = 10 and has two actions, coast (a = 0) and speed up (a = +2):
no discrete action brakes, so only a CBF-QP correction of the low-level acceleration (bounded
to [-5, 2] m/s^2) can keep the barrier ``gap - speed**2 / 10 >= 0.5``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from stlmarl.shield import Shield, kernels
from stlmarl.stl import load_spec

DT = 0.2
SPEC = load_spec(
    {
        "name": "wall",
        "window": 5,
        "shield": {"gamma": 0.5},
        "formulas": [
            {"name": "keep_off", "role": "safety", "weight": 1.0, "formula": "always (gap - speed ** 2 / 10 >= 0.5)"},
            {"name": "go", "role": "task", "weight": 1.0, "formula": "eventually (speed >= 1)"},
        ],
    }
)


@dataclass
class Car:
    x: np.ndarray  # [...] position [m]
    v: np.ndarray  # [...] speed [m/s]


class WallModel:
    n_agents = 1
    n_actions = 2
    control_low = np.array([-5.0])
    control_high = np.array([2.0])
    interacting_actions = np.array([False, False])
    reference_action = 0
    accelerations = np.array([0.0, 2.0])

    def signals(self, state: Car, names=None):
        return {"gap": (10.0 - state.x)[..., None], "speed": state.v[..., None]}

    def active_agents(self, state: Car):
        return np.array([True])

    def candidate_actions(self, state: Car):
        return np.array([[[0], [1]]])

    def nominal_controls(self, state: Car, actions):
        return self.accelerations[np.asarray(actions)][..., None]

    def predict(self, state: Car, actions, controls=None, include_current=False):
        a = self.accelerations[np.asarray(actions)[:, 0]]
        if controls is not None:
            a = np.where(np.isnan(controls[:, 0, 0]), a, controls[:, 0, 0])
        x = state.x + state.v * DT + 0.5 * a * DT**2
        v = state.v + a * DT
        if include_current:
            x, v = np.r_[state.x, x], np.r_[state.v, v]
        return Car(x, v)


def test_without_correction_nothing_is_certified_and_the_safest_action_is_allowed():
    shield = Shield(SPEC, WallModel())
    mask = shield.mask(Car(np.array(0.0), np.array(8.0)))  # barrier 10 - 6.4 - 0.5 = 3.1
    assert mask.tolist() == [[True, False]]  # coasting loses less
    assert shield.last.fallbacks == 1


def test_with_correction_the_qp_finds_a_gentle_braking_and_it_is_exact():
    shield = Shield(SPEC, WallModel(), correction=True, band=5.0)
    state = Car(np.array(0.0), np.array(8.0))
    mask = shield.mask(state)
    assert mask[0, 0]
    assert shield.last.fallbacks == 0
    assert shield.last.corrected >= 1
    a = shield.corrections[0, 0, 0]
    assert -5.0 <= a < 0.0  # brakes, within the control bounds
    after = WallModel().predict(state, np.array([[0]]), np.array([[[a]]]))
    h_after = 10.0 - after.x[0] - after.v[0] ** 2 / 10 - 0.5
    assert h_after >= 0.5 * 3.1 - 1e-9  # the CBF condition holds exactly, not only linearized
    # the least correction: no stronger braking than the condition needs (plus the aim margin)
    assert h_after <= 0.5 * 3.1 + 0.1


def test_far_from_the_wall_everything_is_allowed_and_stats_add_up():
    shield = Shield(SPEC, WallModel(), correction=True)
    assert shield.mask(Car(np.array(-100.0), np.array(5.0))).all()
    shield.mask(Car(np.array(0.0), np.array(8.0)))
    assert shield.total.steps == 2
    assert shield.total.min_barrier == shield.last.min_barrier


@pytest.mark.parametrize(
    ("h_now", "cut_in", "expected"),
    [
        (np.inf, 5.0, 5.0),  # no leader: the margin
        (87.7, 5.0, 5.0),  # a far leader: the margin, not (1 - gamma) h = 43.85
        (3.0, 5.0, 1.5),  # a near leader: the CBF bound, below the margin
        (87.7, 0.0, 43.85),  # no margin: the plain CBF
        (-0.3, 5.0, -0.3),  # outside the safe set: no worse
        (-np.inf, 5.0, np.inf),  # a state that cannot be judged: nothing certified, cut-in or not
    ],
)
def test_the_cut_in_bound(h_now, cut_in, expected):
    required = kernels.required_bound(h_now, 0.5)
    assert kernels.cut_in_bound(h_now, required, cut_in) == pytest.approx(expected)
