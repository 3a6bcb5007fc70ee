"""Shared test settings: one torch thread (several contend on a 2-core machine)."""

import os

os.environ.setdefault("MUJOCO_GL", "disable")

import torch

torch.set_num_threads(1)
