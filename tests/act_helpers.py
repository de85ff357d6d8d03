"""Shared pieces of the ACT tests: a tiny model size and one torch thread."""

from __future__ import annotations

import pytest
import torch

#: A model small enough that a training step takes milliseconds.
TINY = dict(
    hidden_dim=32,
    n_heads=2,
    dim_feedforward=64,
    n_encoder_layers=1,
    n_vae_encoder_layers=1,
    chunk_size=8,
    latent_dim=8,
    batch_size=16,
    dropout=0.0,
)


@pytest.fixture(autouse=True, scope="module")
def _one_torch_thread():
    """Tiny models gain nothing from intra-op threads, and on a shared 2-core machine two
    OpenMP threads per process oversubscribe the CPU (10x slower steps measured)."""
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)
