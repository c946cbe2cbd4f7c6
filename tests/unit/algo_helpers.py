"""What the algorithm tests share."""

import io

import torch


def through_file(state: dict) -> dict:
    """``state`` saved with ``torch.save`` and read back with ``weights_only=True``, as a
    checkpoint is: only tensors, numbers and containers survive."""
    buf = io.BytesIO()
    torch.save(state, buf)
    buf.seek(0)
    return torch.load(buf, weights_only=True)
