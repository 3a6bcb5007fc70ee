"""Would single precision make the cart-pole's policy evaluations cheaper? A probe of gp0.

Fits the cart-pole GP at the study's config on ``n`` points of random-force episodes
(:func:`benchmarks.bench_cartpole_time._model_at`), records the Gaussian inputs of the dynamics
GP along one predicted rollout (60 steps), and times gp0's forward pass on them in float64 (as
trained) and with every tensor cast to float32, both without gradients and in the mode the
policy optimisation uses (the inputs' mean and covariance need gradients, so the forward also
forms what the analytic backward needs). It reports the seconds per rollout's worth of calls
and, for each of the moments ``M``, ``V`` and ``C``, the float32 error relative to the
output's largest entry (the largest over the rollout's calls). Run from the repository root::

    python benchmarks/experiments/gp0_float32.py 320 \\
        --out benchmarks/results/tuning/gp0_float32.json
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import torch

from benchmarks._io import command_line, machine, write_json_atomic
from benchmarks.bench_cartpole_time import _model_at
from pi_pilco.moments import gp0
from pi_pilco.moments import gp0_forward as gp0_forward_module

#: needs_input_grad of (m, S, X, beta, ell, sf2, iK) during the policy optimisation
NEED = (True, True, False, False, False, False, False)


def record_dynamics_inputs(model: Any) -> list[tuple[torch.Tensor, ...]]:
    """The arguments of gp0's forward for every dynamics-GP call of one predicted rollout."""
    n_dyn = int(model.dynamics.moment_params().X.shape[0])
    calls: list[tuple[torch.Tensor, ...]] = []
    original = gp0.gp0_forward

    def recording(*args: Any, **kwargs: Any) -> Any:
        if args[2].shape[0] == n_dyn and args[6] is not None:  # X of the dynamics GP, with iK
            calls.append(tuple(a.detach().clone() for a in args[:8]))
        return original(*args, **kwargs)

    gp0.gp0_forward = recording
    try:
        with torch.no_grad():
            model.predict_trajectory()
    finally:
        gp0.gp0_forward = original
    return calls


def timed(calls: list[tuple[torch.Tensor, ...]], need: Any, repeats: int) -> tuple[float, list]:
    """Median seconds of one pass over ``calls`` and the last pass's moments. In float32 the
    exponents are floored at -87 instead of -700 (the smallest normal float32 is e^-87.3), as
    the float64 floor keeps ``exp`` off subnormal results."""
    floor = gp0_forward_module.LOG_TINY
    if calls[0][0].dtype == torch.float32:
        gp0_forward_module.LOG_TINY = -87.0
    seconds = []
    outs: list = []
    try:
        for _ in range(repeats):
            start = time.perf_counter()
            outs = []
            for m, S, X, beta, ell, sf2, iK, B in calls:
                outs.append(gp0.gp0_forward(m, S, X, beta, ell, sf2, iK, B, need=need)[0])
            seconds.append(time.perf_counter() - start)
    finally:
        gp0_forward_module.LOG_TINY = floor
    return sorted(seconds)[len(seconds) // 2], outs


def probe_arguments(description: str, repeats: int) -> argparse.Namespace:
    """The gp0 probes' command line: ``n`` (GP points), ``--repeats`` and ``--out``."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("n", type=int, help="GP points (the sparse GP past 100, on 300)")
    parser.add_argument("--repeats", type=int, default=repeats)
    parser.add_argument("--out", type=Path, help="also write the results as JSON")
    return parser.parse_args()


def dynamics_case(n: int) -> tuple[Any, list[tuple[torch.Tensor, ...]]]:
    """On one thread, the cart-pole model fitted on ``n`` points and its dynamics-GP calls
    along one predicted rollout (:func:`record_dynamics_inputs`)."""
    torch.set_num_threads(1)
    model, _ = _model_at(n, sparse_threshold=100, num_inducing=300)
    return model, record_dynamics_inputs(model)


def probe_header(args: argparse.Namespace, calls: list[tuple[torch.Tensor, ...]]) -> dict:
    """The head of a gp0 probe's JSON: its command, the machine, the GP points and calls."""
    return {
        "command": command_line(),
        "machine": machine(),
        "n": args.n,
        "gp_points": int(calls[0][2].shape[0]),
        "calls_per_rollout": len(calls),
        "repeats": args.repeats,
    }


def main() -> None:
    args = probe_arguments(__doc__.splitlines()[0], repeats=5)
    _, calls64 = dynamics_case(args.n)
    calls32 = [tuple(a.float() for a in c) for c in calls64]
    rows: dict[str, Any] = {}
    for mode, need in (("no_grad", None), ("with_backward_products", NEED)):
        s64, out64 = timed(calls64, need, args.repeats)
        s32, out32 = timed(calls32, need, args.repeats)
        errors = {
            name: max(
                float((o32[k].double() - o64[k]).abs().max() / o64[k].abs().max())
                for o64, o32 in zip(out64, out32, strict=True)
            )
            for k, name in enumerate(("M", "V", "C"))
        }
        rows[mode] = {
            "float64_s": s64,
            "float32_s": s32,
            "speedup": s64 / s32,
            "max_relative_error": errors,
        }
        told = ", ".join(f"{k} {v:.1e}" for k, v in errors.items())
        print(f"{mode}: float64 {s64:.3f} s, float32 {s32:.3f} s per rollout's dynamics calls "
              f"({s64 / s32:.2f}x); largest error relative to each output's largest entry: "
              f"{told}", flush=True)  # fmt: skip
    if args.out is not None:
        write_json_atomic(
            args.out,
            {
                **probe_header(args, calls64),
                **rows,
            },
        )


if __name__ == "__main__":
    main()
