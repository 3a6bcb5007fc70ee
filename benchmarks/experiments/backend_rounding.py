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

import torch

from benchmarks._io import command_line, machine, write_json_atomic
from benchmarks.bench_cartpole_time import _model_at
from benchmarks.bench_moments_backend import SPARSE, differences, value_and_gradient
from pi_pilco.moments import gp0_plan

HORIZONS = (1, 5, 10, 20, 40, 60)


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
        ref = value_and_gradient(model, horizon)
        block = gp0_plan.BLOCK
        gp0_plan.BLOCK = 1 << 15
        try:
            reblocked = value_and_gradient(model, horizon)
        finally:
            gp0_plan.BLOCK = block
        model.moments_backend = "cpp"
        compiled = value_and_gradient(model, horizon)
        row = {
            "horizon": horizon,
            "cpp_vs_torch": differences(ref, compiled),
            "torch_reblocked_vs_torch": differences(ref, reblocked),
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
