"""How much would a fused kernel of gp0's pair products save on the cart-pole? A probe.

Half of a cart-pole policy evaluation at the study's config (300 inducing points, horizon 60)
is the products of the dynamics GP's ``(P, n, n)`` pair matrices: ``bmm``, ``exp_`` and
``baddbmm_`` on blocks of rows (:func:`pi_pilco.moments.gp0_forward.pair_block_products`).
``fused_pair_kernel.cpp`` beside this file makes the same products in one pass of
hand-vectorised AVX2 code that never writes ``Q`` to memory. This script builds it
(``torch.utils.cpp_extension``), swaps it in for the torch blocks where the policy
optimisation uses them (with gradients; not for the GP's own parameters), and reports:

* the largest difference of gp0's moments and saved products against the torch blocks, over
  the dynamics GP's 60 calls of one predicted rollout (relative to each output's largest
  entry), and of one policy gradient;
* the seconds of those 60 forward calls and of one whole value and gradient, both ways
  (alternating, median of ``--repeats``);
* the primitives that bound any C++ version: ``exp`` on 900 000 doubles (torch's and the
  kernel's), and one tiny elementwise product called from Python, as an ATen call from C++
  and as a raw C++ loop.

The kernel is a probe: the package does not use it. It needs a C++ compiler, ``ninja``
(``pip install ninja``) and an x86-64 CPU with AVX2 and FMA. Run from the repository root::

    python benchmarks/experiments/fused_pair_kernel.py 320 \\
        --out benchmarks/results/tuning/fused_pair_kernel.json
"""

from __future__ import annotations

import time
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

import torch

from benchmarks._io import write_json_atomic
from benchmarks.bench_cartpole_time import _value_and_grad
from benchmarks.experiments.gp0_float32 import (
    NEED,
    dynamics_case,
    probe_arguments,
    probe_header,
)
from pi_pilco.moments import gp0
from pi_pilco.moments import gp0_forward as gp0_forward_module

SOURCE = Path(__file__).with_suffix(".cpp")
TORCH_BLOCKS = gp0_forward_module.pair_block_products


def load_kernel() -> Any:
    """Build (or load from torch's extension cache) the kernel; exit with the reason if this
    machine cannot."""
    from torch.utils import cpp_extension

    flags = Path("/proc/cpuinfo").read_text() if Path("/proc/cpuinfo").exists() else ""
    if not {"avx2", "fma"} <= set(flags.split()):
        raise SystemExit("fused_pair_kernel needs an x86-64 CPU with AVX2 and FMA (Linux)")
    try:
        cpp_extension.verify_ninja_availability()
    except RuntimeError as why:
        raise SystemExit(f"fused_pair_kernel needs ninja (pip install ninja): {why}") from None
    return cpp_extension.load(
        "fused_pair_kernel", [str(SOURCE)], extra_cflags=["-O3", "-mavx2", "-mfma"]
    )


def fused_blocks(kernel: Any) -> Callable[..., Any]:
    """A drop-in for :func:`~pi_pilco.moments.gp0_forward.pair_block_products` that runs the
    kernel where gradients are made and no ``Q`` is kept, and the torch blocks elsewhere."""

    def blocks(*args: Any) -> Any:
        lhs, rhs, B, _ba, _bb, Xd, Xr, Xl, E, grad, keep_q, keep_qb = args
        if not grad or keep_q or keep_qb:
            return TORCH_BLOCKS(*args)
        P, n, k = lhs.shape
        if Xr is None or Xl is None:  # diagonal pairs only
            Xr, Xl = lhs.new_zeros(0, n, k), lhs.new_zeros(0, n, k)
        W = B if B is not None else lhs.new_zeros(0)
        Yd, Y1, Y2 = kernel.pair_products(
            lhs, rhs.mT.contiguous(), W, Xd.mT.contiguous(), Xr.mT.contiguous(), Xl, E
        )
        return [Yd], [Y1], Y2 if P > E else None, [], []

    return blocks


def _forward(call: tuple[torch.Tensor, ...]) -> Any:
    """gp0's forward on one recorded dynamics call, in the policy optimisation's mode."""
    m, S, X, beta, ell, sf2, iK, B = call
    return gp0.gp0_forward(m, S, X, beta, ell, sf2, iK, B, need=NEED)


def _rel(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a - b).abs().max() / b.abs().max().clamp_min(1e-300))


def moment_errors(calls: list[tuple[torch.Tensor, ...]], blocks: Callable[..., Any]) -> dict:
    """Largest difference, relative to each output's largest entry, of gp0's moments and of
    the products it saves for the backward, with ``blocks`` against the torch blocks."""
    names = ("M", "V", "C", "Gl", "Gr")
    worst = dict.fromkeys(names, 0.0)
    for args in calls:
        outs = []
        for impl in (TORCH_BLOCKS, blocks):
            (M, V, C), saved = with_blocks(impl, partial(_forward, args))()
            assert saved is not None
            outs.append((M, V, C, saved.Gl, saved.Gr))
        for name, ref, new in zip(names, outs[0], outs[1], strict=True):
            worst[name] = max(worst[name], _rel(new, ref))
    return worst


def alternating(cases: dict[str, Callable[[], Any]], repeats: int) -> dict[str, float]:
    """Median seconds of each case, the cases run in turn ``repeats`` times (after one warm-up
    each), so that a change in the machine's speed hits them alike."""
    for run in cases.values():
        run()
    seconds: dict[str, list[float]] = {name: [] for name in cases}
    for _ in range(repeats):
        for name, run in cases.items():
            start = time.perf_counter()
            run()
            seconds[name].append(time.perf_counter() - start)
    return {name: sorted(s)[len(s) // 2] for name, s in seconds.items()}


def with_blocks(impl: Callable[..., Any], run: Callable[[], Any]) -> Callable[[], Any]:
    """``run`` with ``impl`` as gp0's pair blocks."""

    def wrapped() -> Any:
        gp0_forward_module.pair_block_products = impl
        try:
            return run()
        finally:
            gp0_forward_module.pair_block_products = TORCH_BLOCKS

    return wrapped


def primitives(kernel: Any, repeats: int) -> dict[str, float]:
    """Seconds of the primitives: exp of 900 000 doubles (less the copy it works on), and one
    elementwise product of two 6 x 6 tensors from Python, as ATen from C++ and as a raw loop."""
    x = torch.linspace(-30.0, 0.0, 900_000, dtype=torch.float64)
    calls = 20_000
    a, b = torch.rand(6, 6, dtype=torch.float64), torch.rand(6, 6, dtype=torch.float64)

    def python_mul() -> None:
        for _ in range(calls):
            a * b

    s = alternating(
        {
            "copy": lambda: x.clone(),
            "torch_exp": lambda: x.clone().exp_(),
            "kernel_exp": lambda: kernel.exp_inplace(x.clone()),
            "python_mul": python_mul,
            "aten_mul": lambda: kernel.mul_aten(a, b, calls),
            "raw_mul": lambda: kernel.mul_raw(a, b, calls),
        },
        repeats,
    )
    err = _rel(kernel.exp_inplace(x.clone()), x.exp())
    return {
        "exp_900k_torch_s": s["torch_exp"] - s["copy"],
        "exp_900k_kernel_s": s["kernel_exp"] - s["copy"],
        "exp_kernel_max_relative_error": err,
        "mul_6x6_python_us": s["python_mul"] / calls * 1e6,
        "mul_6x6_aten_from_cpp_us": s["aten_mul"] / calls * 1e6,
        "mul_6x6_raw_loop_us": s["raw_mul"] / calls * 1e6,
    }


def main() -> None:
    args = probe_arguments(__doc__.splitlines()[0], repeats=7)
    blocks = fused_blocks(kernel := load_kernel())
    model, calls = dynamics_case(args.n)
    errors = moment_errors(calls, blocks)
    print("largest difference relative to the output's largest entry:", errors, flush=True)

    def gradient() -> torch.Tensor:
        _value_and_grad(model)
        return torch.cat([p.grad.reshape(-1) for p in model.policy.parameters()])

    g_torch = gradient()
    g_fused = with_blocks(blocks, gradient)()
    errors["policy_gradient"] = _rel(g_fused, g_torch)

    def forwards() -> None:
        for c in calls:
            _forward(c)

    fwd = alternating({"torch": forwards, "fused": with_blocks(blocks, forwards)}, args.repeats)
    value_and_grad = partial(_value_and_grad, model)
    vg = alternating(
        {"torch": value_and_grad, "fused": with_blocks(blocks, value_and_grad)}, args.repeats
    )
    prim = primitives(kernel, args.repeats)
    for label, s in (("60 dynamics forwards", fwd), ("value and gradient", vg)):
        print(f"{label}: torch {s['torch']:.3f} s, fused {s['fused']:.3f} s "
              f"({s['torch'] / s['fused']:.2f}x)", flush=True)  # fmt: skip
    print("primitives:", {k: round(v, 6) for k, v in prim.items()}, flush=True)
    if args.out is not None:
        write_json_atomic(
            args.out,
            {
                **probe_header(args, calls),
                "max_relative_difference": errors,
                "dynamics_forwards_s": {**fwd, "speedup": fwd["torch"] / fwd["fused"]},
                "value_and_grad_s": {**vg, "speedup": vg["torch"] / vg["fused"]},
                "primitives": prim,
            },
        )


if __name__ == "__main__":
    main()
