"""Process-wide settings every polish-dist process makes the same way."""

from __future__ import annotations


def one_torch_thread() -> None:
    """One torch thread per process: on 2 cores SB3's PPO measured 2.6x faster than with
    torch's default, and every worker process is one of many on its machine."""
    import torch

    torch.set_num_threads(1)
