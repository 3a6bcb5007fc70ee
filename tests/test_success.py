"""The success criteria, the compact final states of evaluation files, and the report's
recomputation of success from them."""

import numpy as np
import pytest

from benchmarks._io import decode_array, encode_array
from benchmarks.evaluation import evaluate, success_of
from benchmarks.report import success_rates

CARTPOLE = "pi_mdp/CartpoleSwingup-v0"
PENDULUM = "pi_mdp/Pendulum-v0"


def cartpole_obs(x: float, theta: float = 0.0, x_dot: float = 0.0, theta_dot: float = 0.0):
    return np.array([x, np.cos(theta), np.sin(theta), x_dot, theta_dot])


def test_cartpole_strict_asks_the_cart_near_the_centre():
    """Resting upright at 1.69 m on the 1.8 m rail passes the paper's test, not the strict."""
    obs = np.stack(
        [
            cartpole_obs(0.0),
            cartpole_obs(0.49),
            cartpole_obs(-0.51),
            cartpole_obs(1.69),
            cartpole_obs(0.0, theta=0.11),
            cartpole_obs(0.0, x_dot=0.06),
        ]
    )
    success = success_of(obs, CARTPOLE)
    assert success["paper"].tolist() == [True, True, True, True, True, False]
    assert success["strict"].tolist() == [True, True, False, False, False, False]


def test_pendulum_strict_is_upright_and_calm():
    hanging = [np.cos(np.pi), np.sin(np.pi), 0.0]
    upright = [1.0, 0.0, 0.01]
    spinning = [1.0, 0.0, 0.2]
    success = success_of(np.array([hanging, upright, spinning]), PENDULUM)
    assert success["paper"].tolist() == [True, True, False]
    assert success["strict"].tolist() == [False, True, False]


def test_final_states_round_trip_exactly_as_float32():
    values = np.random.default_rng(0).normal(size=(3, 4, 5))
    record = encode_array(values)
    assert record["shape"] == [3, 4, 5] and record["dtype"] == "float32"
    np.testing.assert_array_equal(decode_array(record), values.astype(np.float32))
    with pytest.raises(ValueError, match="cannot hold"):
        decode_array({**record, "shape": [3, 4, 6]})


def test_the_report_recomputes_success_from_final_states():
    """Rows evaluated under an older criterion are overruled by the stored final states."""
    final = np.stack([[cartpole_obs(1.69), cartpole_obs(0.0)], [cartpole_obs(0.1)] * 2])
    record = {
        "meta": {"env_id": CARTPOLE},
        "rows": [
            {"success_strict": 1.0, "success_paper": 1.0},
            {"success_strict": 1.0, "success_paper": 1.0},
        ],
        "final_observations": encode_array(final),
    }
    strict, paper = success_rates(record)
    assert strict.tolist() == [0.5, 1.0]
    assert paper.tolist() == [1.0, 1.0]
    del record["final_observations"]  # an old evaluation file: its rows as stored
    assert success_rates(record)[0].tolist() == [1.0, 1.0]


def test_evaluation_success_equals_the_criteria_on_its_final_states():
    res = evaluate(lambda obs: np.zeros((len(obs), 1)), CARTPOLE, [{}], n_episodes=3, steps=5)
    success = success_of(res.final_obs, CARTPOLE)
    np.testing.assert_array_equal(res.success_strict, success["strict"])
    np.testing.assert_array_equal(res.success_paper, success["paper"])
