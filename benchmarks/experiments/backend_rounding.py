"""Is the cpp backend's difference from the torch path rounding, or an error? A check.

On the cart-pole model at the study's config (``n`` GP points of random-force episodes, the
sparse GP on 300 inducing points past 100), the predicted return over ``H`` steps and its
policy gradient are computed three ways: the torch path, the torch path with smaller row
blocks of the pair matrices (``gp0_plan.BLOCK`` = 2^15, the same maths summed in another
order), and ``moments_backend="cpp"``. If the cpp backend's difference from the torch path
is of the size of the torch path's own difference under re-blocking, at every horizon, it is
rounding that the rollout amplifies, not an error of the kernel. Run from the repository
root::

    python benchmarks/experiments/backend_rounding.py 320 \\
        --out benchmarks/results/tuning/backend_rounding.json
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import torch

from benchmarks._io import command_line, machine, write_json_atomic
from benchmarks.bench_cartpole_time import _model_at
from benchmarks.bench_moments_backend import SPARSE
from pi_pilco.moments import gp0_plan

HORIZONS = (1, 5, 10, 20, 40, 60)


def _value_and_gradient(model: Any, horizon: int) -> tuple[float, torch.Tensor]:
    model.policy.zero_grad()
    value = model.predict_trajectory(horizon=horizon)[2].sum()
    value.backward()
    grads = torch.cat([p.grad.reshape(-1) for p in model.policy.parameters()])
    return float(value.detach()), grads


def _differences(ref: tuple[float, torch.Tensor], new: tuple[float, torch.Tensor]) -> dict:
    """Relative differences: of the value, and of the gradient to its largest entry."""
    (v0, g0), (v1, g1) = ref, new
    return {
        "value": abs(v1 - v0) / abs(v0),
        "gradient": float((g1 - g0).abs().max() / g0.abs().max()),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("n", type=int, help="GP points (the sparse GP past 100, on 300)")
    parser.add_argument("--out", type=Path, help="also write the results as JSON")
    args = parser.parse_args()
    torch.set_num_threads(1)
    model, _ = _model_at(args.n, **SPARSE)
    rows = []
    for horizon in HORIZONS:
        model.moments_backend = "torch"
        ref = _value_and_gradient(model, horizon)
        block = gp0_plan.BLOCK
        gp0_plan.BLOCK = 1 << 15
        try:
            reblocked = _value_and_gradient(model, horizon)
        finally:
            gp0_plan.BLOCK = block
        model.moments_backend = "cpp"
        compiled = _value_and_gradient(model, horizon)
        row = {
            "horizon": horizon,
            "cpp_vs_torch": _differences(ref, compiled),
            "torch_reblocked_vs_torch": _differences(ref, reblocked),
        }
        rows.append(row)
        print(row, flush=True)
    if args.out is not None:
        write_json_atomic(
            args.out,
            {"command": command_line(), "machine": machine(), "n": args.n, "rows": rows},
        )


if __name__ == "__main__":
    main()
