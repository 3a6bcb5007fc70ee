"""Shared test settings: one torch thread (2-core machines; see DESIGN §6 on contention)."""

import os

os.environ.setdefault("MUJOCO_GL", "disable")

import torch

torch.set_num_threads(1)
