"""Metrics and the batched evaluation against hand-computed values and the single env."""

import json

import gymnasium as gym
import numpy as np
import pytest

import pi_mdp
from benchmarks.evaluation import evaluate
from benchmarks.metrics import (
    bootstrap_ci,
    controllable_area,
    controllable_area_curve,
    generalisation_gap,
)


def test_generalisation_gap():
    np.testing.assert_allclose(generalisation_gap([10.0, 7.5, 12.0], 10.0), [0.0, 2.5, -2.0])


def test_controllable_area_by_hand():
    returns = np.array([[100.0, 95.0, 50.0], [89.0, 90.0, 0.0]])
    assert controllable_area(returns, 100.0, 0.9) == pytest.approx(3 / 6)
    assert controllable_area(returns, 100.0, 0.5) == pytest.approx(5 / 6)
    assert controllable_area(returns, 100.0, 0.0) == 1.0
    curve = controllable_area_curve(returns, 100.0, [0.0, 0.5, 0.9, 1.0])
    np.testing.assert_allclose(curve, [1.0, 5 / 6, 3 / 6, 1 / 6])
    with pytest.raises(ValueError, match="tau"):
        controllable_area(returns, 100.0, 1.5)


def test_bootstrap_ci():
    mean, low, high = bootstrap_ci([1.0, 1.0, 1.0])
    assert mean == low == high == 1.0
    assert bootstrap_ci([3.0]) == (3.0, 3.0, 3.0)
    # two seeds: a resample mean is 0, 1/2 or 1 with probabilities 1/4, 1/2, 1/4, so both
    # tails (2.5 % each) lie on the extremes: the interval is [min, max]
    assert bootstrap_ci([0.0, 1.0]) == (0.5, 0.0, 1.0)
    # three seeds {0, 0, 3}: the mean is 0 with probability (2/3)^3 = 8/27 > 2.5 % and 3
    # with probability 1/27 = 3.7 % > 2.5 %: the interval is [0, 3] again
    assert bootstrap_ci([0.0, 0.0, 3.0]) == (1.0, 0.0, 3.0)


def test_bootstrap_ci_is_scipys_percentile_bootstrap():
    stats = pytest.importorskip("scipy.stats")
    x = np.array([0.1, 0.7, 0.4, 0.95, 0.3])
    for seed in (0, 1):
        _, low, high = bootstrap_ci(x, seed=seed)
        ref = stats.bootstrap(
            (x,),
            np.mean,
            confidence_level=0.95,
            n_resamples=10_000,
            method="percentile",
            rng=np.random.default_rng(seed),
        ).confidence_interval
        np.testing.assert_allclose([low, high], [ref.low, ref.high], rtol=1e-12)


def test_batched_evaluation_matches_the_env_step_by_step():
    """The pendulum batch simulator reproduces gym.make episodes with the same policy."""

    def policy(obs):  # a fixed nonlinear feedback in natural units
        return np.clip(-2.0 * obs[:, 1:2] - 0.5 * obs[:, 2:3], -2, 2)

    ctx = [{"m": 1.0, "l": 1.0}, {"m": 1.4, "l": 0.7}]
    res = evaluate(policy, "pi_mdp/Pendulum-v0", ctx, n_episodes=3, seed=0, steps=50)
    sim_returns = res.returns
    for ci, c in enumerate(ctx):
        for ep in range(3):
            env = gym.make("pi_mdp/Pendulum-v0", context=c)
            env.reset(seed=0)
            start = (
                np.array([np.pi, 0.0]) + 0.1 * np.random.default_rng(0).standard_normal((3, 2))[ep]
            )
            env.unwrapped.state = start
            obs = env.unwrapped._obs().astype(np.float64)
            total = 0.0
            for _ in range(50):
                obs, r, *_ = env.step(policy(obs[None].astype(np.float64))[0].astype(np.float32))
                total += r
            assert sim_returns[ci, ep] == pytest.approx(total, rel=1e-4)


def test_pi_policy_evaluation_is_equivariant_under_mass():
    """A Π policy gives identical Π trajectories, hence returns, at any pole mass."""
    env = pi_mdp.PiMDPWrapper(gym.make("pi_mdp/Pendulum-v0"))

    def pi_policy(obs_pi):
        return np.clip(-0.05 * obs_pi[:, 1:2] - 0.02 * obs_pi[:, 2:3], -0.04, 0.04)

    res = evaluate(
        pi_policy,
        "pi_mdp/Pendulum-v0",
        [{"m": 1.0}, {"m": 1.5}],
        n_episodes=4,
        steps=80,
        transform=env.transform,
    )
    np.testing.assert_allclose(res.returns[0], res.returns[1], rtol=1e-9)


def test_success_definitions():
    """Hanging at rest counts as a paper success but not as a strict one."""

    def zero(obs):
        return np.zeros((len(obs), 1))

    res = evaluate(zero, "pi_mdp/Pendulum-v0", [{}], n_episodes=5, steps=200, init_std=0.0)
    assert res.success_paper.all() and not res.success_strict.any()


def test_bad_inputs():
    with pytest.raises(ValueError, match="no batched simulator"):
        evaluate(lambda o: o, "Pendulum-v1", [{}])
    with pytest.raises(ValueError, match=r"unknown context name\(s\) \['mass'\]"):
        evaluate(lambda o: o, "pi_mdp/Pendulum-v0", [{"mass": 2.0}])


def _grid_record(returns: np.ndarray, strict: np.ndarray) -> dict:
    """A 3 × 3 mass × length evaluation record with the nominal context at the centre."""
    mults = [0.5, 1.0, 1.5]
    rows = [
        {"mean_return": float(r), "success_strict": float(s), "success_paper": float(s)}
        for r, s in zip(returns.ravel(), strict.ravel(), strict=True)
    ]
    mass, length = np.meshgrid(mults, mults, indexing="ij")
    return {
        "rows": rows,
        "shape": [3, 3],
        "mass_multipliers": mass.ravel().tolist(),
        "length_multipliers": length.ravel().tolist(),
    }


def test_headline_rows_by_hand():
    from benchmarks.report import aggregate, headline_rows

    solved = _grid_record(
        np.array([[100, 95, 0], [92, 100, 80], [0, 0, 90]]),
        np.array([[1, 1, 0], [0, 1, 0], [0, 0, 1]]),
    )
    # fails at its own training context: S(0.9) = 1 by doing equally badly everywhere
    failed = _grid_record(np.full((3, 3), 0.5), np.zeros((3, 3)))
    groups = {("pendulum", "pilco", "pi"): {0: {"mass_length": solved}, 1: {"mass_length": failed}}}
    (row,) = headline_rows(aggregate(groups))
    assert row["seeds"] == 2
    assert row["solved at c_train"] == "1/2"
    # S(0.9) per seed: 5/9 (>= 90) and 1; strict >= 0.9 fraction: 4/9 and 0
    mean_s = float(row["S(0.9)"].split()[0])
    assert mean_s == pytest.approx((5 / 9 + 1) / 2, abs=5e-3)
    assert float(row["strict>=0.9"].split()[0]) == pytest.approx(2 / 9, abs=5e-3)
    assert row["R(c_train)"].startswith("50.2 ")
    # two seeds: no bootstrap "interval" (it would be [min, max]), the range is named as such
    assert row["S(0.9)"] == "0.78 (2 seeds: 0.56–1.00)"


def test_headline_over_solved_seeds_leaves_the_failing_seed_out():
    """The second headline table: the seed that fails its training context is left out and
    the count of those kept is named; a group with no solved seed has no row."""
    from benchmarks.report import aggregate, headline_rows

    solved = _grid_record(
        np.array([[100, 95, 0], [92, 100, 80], [0, 0, 90]]),
        np.array([[1, 1, 0], [0, 1, 0], [0, 0, 1]]),
    )
    failed = _grid_record(np.full((3, 3), 0.5), np.zeros((3, 3)))
    groups = {
        ("pendulum", "pilco", "pi"): {0: {"mass_length": solved}, 1: {"mass_length": failed}},
        ("pendulum", "pilco", "natural"): {0: {"mass_length": failed}},
    }
    (row,) = headline_rows(aggregate(groups), solved_only=True)
    assert (row["variant"], row["solved seeds"]) == ("pi", "1 of 2")
    assert row["S(0.9)"] == "0.56 (1 seed)"  # the solved seed's 5/9 alone, not (5/9 + 1)/2
    assert row["strict>=0.9"] == "0.44 (1 seed)"
    assert row["R(c_train)"] == "100.0 (1 seed)"


def test_headline_intervals_need_three_seeds():
    from benchmarks.report import aggregate, headline_rows

    rec = _grid_record(np.array([[100, 95, 0], [92, 100, 80], [0, 0, 90]]), np.eye(3))
    one = {("pendulum", "pilco", "pi"): {0: {"mass_length": rec}}}
    assert headline_rows(aggregate(one))[0]["S(0.9)"] == "0.56 (1 seed)"
    three = {("pendulum", "pilco", "pi"): {s: {"mass_length": rec} for s in range(3)}}
    assert headline_rows(aggregate(three))[0]["S(0.9)"] == "0.56 [0.56, 0.56]"


def test_a_cell_still_being_evaluated_is_left_out_of_the_report(tmp_path):
    from benchmarks.report import load_cells

    (tmp_path / "study.json").write_text(json.dumps({"eval": {"grids": ["length", "mass"]}}))
    for key, grids in (("done", ["length", "mass"]), ("half", ["length"])):
        folder = tmp_path / "cells" / key
        folder.mkdir(parents=True)
        (folder / "train.json").write_text("{}")
        seed = 0 if key == "done" else 1
        cell = {"system": "pendulum", "algo": "pilco", "variant": "pi", "seed": seed}
        for grid in grids:
            (folder / f"eval_{grid}.json").write_text(json.dumps({"cell": cell}))
    groups = load_cells(tmp_path)
    assert list(groups[("pendulum", "pilco", "pi")]) == [0]


def test_reliability_counts_solved_seeds_and_takes_medians_over_them(tmp_path):
    """benchmarks.reliability on a folder of unevaluated cells: solved k of n per system and
    variant, the unsolved seeds named, medians of episodes and wall over the solved only,
    the median and total wall over all seeds, and where the wall time went (the stopping
    tests' share only where they were timed)."""
    from benchmarks.reliability import main, reliability_rows

    def record(variant, seed, solved, episodes, wall, tests_timed=True):
        # 10 % GP fits, 60 % policy optimisation, 20 % stopping tests, 10 % the rest
        row = {"gp_seconds": 0.1 * wall, "policy_seconds": 0.6 * wall}
        r = {
            "algo": "pilco", "env_id": "pi_mdp/Pendulum-v0", "variant": variant, "seed": seed,
            "solved": solved, "episodes": episodes, "train_wall_seconds": 0.8 * wall,
            "interaction_seconds": 4.0 * episodes, "final_success_strict": 1.0 if solved else 0.0,
            "config": {"train": {"max_episodes": 16}}, "history": [row],
        }  # fmt: skip
        if tests_timed:
            row["test_seconds"] = 0.2 * wall
            r.update(test_wall_seconds=0.2 * wall, wall_seconds=wall)
        return r

    cells = [
        record("pi", 100, True, 3, 100.0),
        record("pi", 101, True, 7, 300.0),
        record("pi", 102, False, 16, 900.0),
        record("natural", 100, True, 5, 250.0, tests_timed=False),
    ]
    # evaluation files: Π seeds 100 and 101 timed (30 + 10 s, 50 s), seed 102 has an older
    # file without its time, the natural seed none at all
    evaluations = {100: [30.0, 10.0], 101: [50.0], 102: [None]}
    for r in cells:
        folder = tmp_path / "cells" / f"pendulum-pilco-{r['variant']}-seed{r['seed']}"
        folder.mkdir(parents=True)
        (folder / "train.json").write_text(json.dumps(r))
        if r["variant"] == "pi":
            for i, seconds in enumerate(evaluations[r["seed"]]):
                timed = {} if seconds is None else {"wall_seconds": seconds}
                (folder / f"eval_grid{i}.json").write_text(json.dumps(timed))
    main([str(tmp_path)])
    summary = json.loads((tmp_path / "reliability.json").read_text())["groups"]
    pi = summary["pendulum/pi"]
    assert (pi["seeds"], pi["solved_seeds"]) == ([100, 101, 102], [100, 101])
    assert pi["median_episodes_to_solve"] == 5.0  # of 3 and 7: the failure's 16 is left out
    assert pi["median_wall_seconds_to_solve"] == 200.0 and pi["wall_includes_tests"]
    assert pi["time_split"] == pytest.approx({"gp": 0.1, "policy": 0.6, "test": 0.2, "other": 0.1})
    natural = summary["pendulum/natural"]
    # an older record timed the training alone: its wall is that, the tests' share unknown
    assert natural["median_wall_seconds_to_solve"] == 200.0 and not natural["wall_includes_tests"]
    assert natural["time_split"]["test"] is None
    assert natural["time_split"]["policy"] == pytest.approx(0.75)
    rows = {r["variant"]: r for r in reliability_rows(summary)}
    assert rows["pi"]["time: GP / policy / test / other (%)"] == "10 / 60 / 20 / 10"
    # over all seeds, the unsolved one included: median 300 s, 1 300 s = 0.36 h in all
    assert pi["total_wall_seconds"] == 1300.0
    assert rows["pi"]["wall, all seeds: median (s) / total (h)"] == "300 / 0.4"
    assert rows["pi"]["solved"] == "2 of 3" and rows["pi"]["unsolved seeds"] == "102"
    assert rows["natural"]["unsolved seeds"] == "—"
    # the median evaluation over the cells that timed theirs: of 40 and 50 s
    assert (pi["median_evaluation_seconds"], pi["evaluations_timed"]) == (45.0, 2)
    assert rows["pi"]["evaluation, median (s)"] == "45 (2 cells)"
    assert natural["median_evaluation_seconds"] is None
    assert rows["natural"]["evaluation, median (s)"] == "—"
    with pytest.raises(SystemExit, match="no PILCO cell"):
        main([str(tmp_path / "empty")])


def test_the_training_table_says_where_the_restarts_ran():
    from benchmarks.reliability import parallel_restarts_of

    def record(*flags):
        # a random episode (no optimisation) and then the learned ones
        return {
            "history": [{}] + [{"predicted_return": 1.0, "parallel_restarts": f} for f in flags]
        }

    assert parallel_restarts_of(record(True, True)) == "yes"
    assert parallel_restarts_of(record(False, False)) == "no"
    assert parallel_restarts_of(record(False, True, True)) == "2 of 3"  # resumed with it
    # records made before the option have no flag: sequential
    assert parallel_restarts_of({"history": [{}, {"predicted_return": 1.0}]}) == "no"
