"""Benchmarks and the experiment CLI of the Π-MDP toolkit.

Importing the package (``pi-bench`` does, before torch) pins torch's CPU kernels to their AVX2
set on x86-64 CPUs with AVX2 and FMA, unless ``ATEN_CPU_CAPABILITY`` is set already or torch
is imported: a PILCO run is bit-identical only where the kernels round alike, and with the pin
an AMD EPYC whose native set is AVX-512 repeated a run of an AVX2-only EPYC bit for bit.
Set ``ATEN_CPU_CAPABILITY`` (e.g. to ``avx512``) to choose another set.
"""

import os
import sys

from benchmarks._io import cpu_flags  # no torch: it must not be imported before the pin


def _pin_torch_kernels() -> None:
    if "ATEN_CPU_CAPABILITY" in os.environ or "torch" in sys.modules:
        return
    if {"avx2", "fma"} <= cpu_flags():  # no flags (not Linux): leave torch's choice
        os.environ["ATEN_CPU_CAPABILITY"] = "avx2"


_pin_torch_kernels()
