"""Test-wide settings: one torch thread (see README "Threads") and a fixed hypothesis profile."""

import torch
from hypothesis import settings

torch.set_num_threads(1)
settings.register_profile("deepnoma", max_examples=60, deadline=None, derandomize=True)
settings.load_profile("deepnoma")
