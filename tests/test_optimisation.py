"""minimise_lbfgs: the policy search's L-BFGS that keeps going past non-finite objectives;
minimise_with_restarts: fresh starts, in full or screened."""

import math

import pytest
import torch

from pi_pilco.optimisation import (
    MAX_NONFINITE_RESTARTS,
    max_evaluations,
    minimise_lbfgs,
    minimise_with_restarts,
)


def test_converges_on_a_quadratic_and_reports_its_evaluations():
    x = torch.tensor([3.0, -2.0], dtype=torch.float64, requires_grad=True)
    out = minimise_lbfgs(lambda: ((x - 1.0) ** 2).sum(), [x], iterations=20)
    torch.testing.assert_close(x.detach(), torch.ones(2, dtype=torch.float64))
    assert out["nonfinite"] == 0 and out["best_loss"] == min(out["losses"]) < 1e-12


def test_a_nan_region_restores_the_best_point_and_goes_on():
    """The minimum of (x - 3)² lies past a wall where the objective is NaN (x > 2): every
    step into it is undone, and the search ends at the best finite point, not at NaN."""
    x = torch.tensor([0.0], dtype=torch.float64, requires_grad=True)
    reasons = []

    def objective():
        loss = ((x - 3.0) ** 2).sum()
        return loss * math.nan if float(x.detach()) > 2.0 else loss

    out = minimise_lbfgs(objective, [x], iterations=50, on_nonfinite=reasons.append)
    assert out["nonfinite"] >= 1 and reasons == ["nan"] * out["nonfinite"]
    assert out["nonfinite"] <= MAX_NONFINITE_RESTARTS
    assert math.isfinite(float(x.detach())) and float(x.detach()) <= 2.0
    assert out["best_loss"] == float(((x.detach() - 3.0) ** 2).sum())
    assert out["best_loss"] < 9.0  # it moved towards the wall from x = 0


def test_on_evaluation_reports_each_finite_evaluation_and_changes_nothing():
    def run(on_evaluation=None):
        x = torch.tensor([0.0], dtype=torch.float64, requires_grad=True)

        def objective():
            loss = ((x - 3.0) ** 2).sum()
            return loss * math.nan if float(x.detach()) > 2.0 else loss

        out = minimise_lbfgs(objective, [x], iterations=30, on_evaluation=on_evaluation)
        return out, x.detach().clone()

    seen = []
    plain, x_plain = run()
    reported, x_reported = run(lambda n, loss, best: seen.append((n, loss, best)))
    assert x_plain.item() == x_reported.item() and plain["losses"] == reported["losses"]
    assert [loss for _, loss, _ in seen] == reported["losses"]
    # the count includes the non-finite evaluations; the best is the running minimum
    counts = [n for n, _, _ in seen]
    assert reported["nonfinite"] >= 1 and counts[0] == 1
    assert counts == sorted(set(counts)) and counts[-1] > len(seen)
    assert counts[-1] <= len(reported["losses"]) + reported["nonfinite"]
    assert all(b == min(reported["losses"][: i + 1]) for i, (_, _, b) in enumerate(seen))


def _double_well(starts):
    """x on f(x) = (x² - 1)² + 0.3 x: minima near -1 (the lower) and +1; fresh starts from
    ``starts`` in turn. Returns the parameter, minimise(iterations), reinitialise, and the
    iterations each minimise call was given."""
    x = torch.tensor([0.0], dtype=torch.float64, requires_grad=True)
    budgets = []
    fresh = iter(starts)

    def minimise(iterations):
        budgets.append(iterations)
        return minimise_lbfgs(lambda: ((x**2 - 1.0) ** 2 + 0.3 * x).sum(), [x], iterations)

    def reinitialise():
        with torch.no_grad():
            x.fill_(next(fresh))

    return x, minimise, reinitialise, budgets


def test_restarts_keep_the_lowest_loss_and_restore_the_warm_start_when_it_wins():
    x, minimise, reinitialise, budgets = _double_well([2.0, -2.0])
    with torch.no_grad():
        x.fill_(0.9)  # the warm start sits in the upper well
    out = minimise_with_restarts(minimise, [x], reinitialise, 2, iterations=30)
    assert budgets == [30, 30, 30]
    assert float(x.detach()) < 0 and out["best_loss"] == min(out["restart_losses"])
    assert out["restart_losses"][2] == out["best_loss"] < out["restart_losses"][0]
    # the warm start in the lower well wins and is restored after the fresh ones
    x, minimise, reinitialise, _ = _double_well([2.0])
    with torch.no_grad():
        x.fill_(-0.9)
    out = minimise_with_restarts(minimise, [x], reinitialise, 1, iterations=30)
    assert out["best_loss"] == out["restart_losses"][0] < out["restart_losses"][1]
    loss = float(((x.detach() ** 2 - 1.0) ** 2 + 0.3 * x.detach()).sum())
    assert loss == out["best_loss"]


def test_screened_restarts_continue_only_the_best_fresh_start():
    x, minimise, reinitialise, budgets = _double_well([1.5, -1.5, 3.0])
    with torch.no_grad():
        x.fill_(0.9)
    out = minimise_with_restarts(minimise, [x], reinitialise, 3, iterations=30, screen_iterations=2)
    # the warm start in full, three screenings, then the rest of the budget for one
    assert budgets == [30, 2, 2, 2, 28]
    screened = out["screened_losses"]
    assert len(screened) == 3 and min(screened) == screened[1]  # the start in the lower well
    # the continued start's final loss replaces its screened one and wins
    assert out["restart_losses"][2] == out["best_loss"] <= screened[1]
    assert out["restart_losses"][1::2] == [screened[0], screened[2]]
    assert float(x.detach()) < 0
    # the winner's trace holds its screening and its continuation
    assert len(out["losses"]) > max_evaluations(2)


def test_forked_restarts_give_exactly_the_sequential_result():
    """The fresh starts in a forked child (screened and in full): the same parameters,
    losses and traces as one after the other, and the wall time split by branch."""
    for screen in (None, 2):
        outs, xs = [], []
        for forked in (False, True):
            x, minimise, reinitialise, _ = _double_well([1.5, -1.5, 3.0])
            with torch.no_grad():
                x.fill_(0.9)
            out = minimise_with_restarts(
                minimise,
                [x],
                reinitialise,
                3,
                iterations=30,
                screen_iterations=screen,
                forked_minimise=minimise if forked else None,
            )
            outs.append(out)
            xs.append(x.detach().clone())
        sequential, parallel = outs
        assert xs[0].item() == xs[1].item() < 0
        for key in ("losses", "best_loss", "restart_losses", "nonfinite"):
            assert sequential[key] == parallel[key], key
        assert sequential.get("screened_losses") == parallel.get("screened_losses")
        assert "branch_seconds" not in sequential and len(parallel["branch_seconds"]) == 2


def test_the_warm_start_wins_in_the_parent_too():
    x, minimise, reinitialise, _ = _double_well([2.0])
    with torch.no_grad():
        x.fill_(-0.9)
    out = minimise_with_restarts(minimise, [x], reinitialise, 1, 30, forked_minimise=minimise)
    assert out["best_loss"] == out["restart_losses"][0] < out["restart_losses"][1]
    assert float(((x.detach() ** 2 - 1.0) ** 2 + 0.3 * x.detach()).sum()) == out["best_loss"]


def test_a_failing_fresh_branch_names_the_childs_error():
    x, minimise, reinitialise, _ = _double_well([2.0])

    def broken(iterations):
        raise ValueError("objective broke at iteration 7")

    with pytest.raises(RuntimeError, match=r"(?s)forked process \d+ raised.*iteration 7"):
        minimise_with_restarts(minimise, [x], reinitialise, 1, 30, forked_minimise=broken)


def test_optimiser_trace_counts_evaluations_to_the_gain() -> None:
    from benchmarks.bench_cartpole_time import optimiser_trace

    # gain 10 - 0 = 10: 90 % (loss <= 1) first at evaluation 4, 99 % (<= 0.1) at 6; the rise
    # at evaluation 5 does not count
    trace = optimiser_trace([10.0, 5.0, 2.0, 1.0, 3.0, 0.05, 0.0])
    assert trace == {
        "evaluations": 7,
        "first_loss": 10.0,
        "best_loss": 0.0,
        "evaluations_to_90pct_gain": 4,
        "evaluations_to_99pct_gain": 6,
    }


@pytest.mark.slow
def test_profile_case_names_the_operators_and_the_moment_matching() -> None:
    from benchmarks.bench_cartpole_time import profile_case

    text = profile_case(40, 10**9, 300, top=40)
    calls = int(text.split(": ", 1)[1].split(" aten", 1)[0])
    assert calls > 10_000  # 60 moment-matched steps with their backward
    assert "aten::bmm" in text and "gp0_forward" in text
