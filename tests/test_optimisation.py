"""minimise_lbfgs: the policy search's L-BFGS that keeps going past non-finite objectives."""

import math

import torch

from pi_pilco.optimisation import MAX_NONFINITE_RESTARTS, minimise_lbfgs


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
