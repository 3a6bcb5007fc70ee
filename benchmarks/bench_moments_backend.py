"""How much faster is ``moments_backend="cpp"`` than the torch path on the cart-pole?

At the study's cart-pole config (horizon 60, 50 RBF basis functions, θ augmented with sin/cos,
one torch thread) and ``n`` GP points of random-force episodes (the dense GP below 100 points,
else the sparse GP on 300 inducing points, as the study's config):

* one value and gradient of the predicted return on each backend, the two run in turn
  ``--repeats`` times (medians), and how far the cpp backend's return and policy gradient are
  from the torch path's (relative to the largest entry);
* with ``--episode``: one episode's whole policy optimisation (the config's warm start and
  three screened restarts, one after the other) on each backend from the same data and
  policy: its seconds, evaluations (values and gradients), seconds per evaluation, best
  predicted loss and each start's. The two optimisations part at rounding, so they may use
  different numbers of evaluations and end at different policies (PILCO's optimisation is
  chaotic): compare the seconds per evaluation.

Usage: ``python -m benchmarks.bench_moments_backend [--sizes 160 320] [--repeats 7]
[--episode 320] [--out benchmarks/results/moments_backend.json]``
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import torch

from benchmarks._io import command_line, machine, write_json_atomic
from benchmarks.bench_cartpole_time import _model_at, _restart, _start_state, _value_and_grad
from pi_pilco.moments import gp0_compiled

RESULTS = Path(__file__).resolve().parent / "results" / "moments_backend.json"
#: the study's cart-pole config: the sparse GP on 300 inducing points past 100 points
SPARSE = {"sparse_threshold": 100, "num_inducing": 300}


def value_and_gradient(model: Any, horizon: int | None = None) -> tuple[float, torch.Tensor]:
    """The predicted return over ``horizon`` steps (default: the model's) and its gradient
    with respect to the policy, flattened."""
    model.policy.zero_grad()
    value = model.predict_trajectory(horizon=horizon)[2].sum()
    value.backward()
    grads = torch.cat([p.grad.reshape(-1) for p in model.policy.parameters()])
    return float(value.detach()), grads


def differences(ref: tuple[float, torch.Tensor], new: tuple[float, torch.Tensor]) -> dict:
    """How far ``new`` is from ``ref`` (both :func:`value_and_gradient`): the value's relative
    difference, and the gradient's relative to its largest entry."""
    (v0, g0), (v1, g1) = ref, new
    return {
        "value": abs(v1 - v0) / abs(v0),
        "gradient": float((g1 - g0).abs().max() / g0.abs().max()),
    }


def value_and_grad(n: int, repeats: int) -> dict[str, Any]:
    """Both backends' seconds per value and gradient at ``n`` points, alternating."""
    model, _ = _model_at(n, **SPARSE)
    seconds: dict[str, list[float]] = {"torch": [], "cpp": []}
    found = {}
    for backend in seconds:  # warm-up (and the kernel's build), and the values compared
        model.moments_backend = backend
        found[backend] = value_and_gradient(model)
    for _ in range(repeats):
        for backend, times in seconds.items():
            model.moments_backend = backend
            start = time.perf_counter()
            _value_and_grad(model)
            times.append(time.perf_counter() - start)
    median = {k: sorted(v)[len(v) // 2] for k, v in seconds.items()}
    apart = differences(found["torch"], found["cpp"])
    return {
        "n": n,
        "gp_points": int(model.dynamics.moment_params().X.shape[0]),
        "value_and_grad_s": median,
        "speedup": median["torch"] / median["cpp"],
        "return_relative_difference": apart["value"],
        "gradient_relative_difference": apart["gradient"],
        "repeats": repeats,
    }


def episode(n: int) -> dict[str, Any]:
    """One episode's policy optimisation at ``n`` points on each backend, from the same data,
    policy and random state (restarts one after the other)."""
    from benchmarks.registry import algo_config

    cfg = algo_config("pilco", "cartpole", None)["model"]
    keys = ("policy_iterations", "policy_restarts", "restart_screen_iterations")
    model, _ = _model_at(n, **SPARSE, **{k: cfg[k] for k in keys})
    initial = _start_state(model)
    out: dict[str, Any] = {"n": n, **{k: cfg[k] for k in keys}}
    for backend in ("torch", "cpp"):
        _restart(model, initial)
        model.moments_backend = backend
        calls = [0]
        predict = model._predict_trajectory

        def counted(*args: Any, _predict: Any = predict, _calls: list[int] = calls) -> Any:
            _calls[0] += 1
            return _predict(*args)

        model._predict_trajectory = counted
        start = time.perf_counter()
        result = model._optimise_policy()
        seconds = time.perf_counter() - start
        del model._predict_trajectory
        out[backend] = {
            "seconds": seconds,
            "evaluations": calls[0],
            "seconds_per_evaluation": seconds / calls[0],
            "best_loss": float(result["best_loss"]),
            "restart_losses": [float(x) for x in result.get("restart_losses", [])],
        }
    # the two optimisations part at rounding and may use different numbers of evaluations
    out["speedup_per_evaluation"] = (
        out["torch"]["seconds_per_evaluation"] / out["cpp"]["seconds_per_evaluation"]
    )
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[160, 320])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--episode", type=int, nargs="*", default=[], metavar="N")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    gp0_compiled.kernel()  # build it before anything is timed
    units = []
    for n in args.sizes:
        units.append(value_and_grad(n, args.repeats))
        print(units[-1], flush=True)
    episodes = []
    for n in args.episode:
        episodes.append(episode(n))
        print(episodes[-1], flush=True)
    write_json_atomic(
        args.out,
        {
            "command": command_line(),
            "machine": machine(),
            "vectorised_kernel": bool(gp0_compiled.kernel().vectorised()),
            "value_and_grad": units,
            "episodes": episodes,
        },
    )


if __name__ == "__main__":
    main()
