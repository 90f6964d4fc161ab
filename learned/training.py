"""The optimisation loop the learned front-ends train with (CPU, one thread, reproducible).

- ``start_run(seed)``: one torch thread and a seeded torch generator, so that a run is the
  same for a given seed and settings.
- ``warmup_cosine(opt, steps, warmup_steps, floor)``: linear warm-up, then a cosine decay of
  the learning rate from its base value to ``floor`` times it.
- ``fit(...)``: ``steps`` clipped optimiser steps on the loss a callable returns, with
  running means of the loss parts and a progress callback every ``log_every`` steps.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import torch


@dataclass(frozen=True)
class Progress:
    """What ``fit`` reports every ``log_every`` steps and after the last one.

    Attributes:
        step: steps done so far (1-based).
        steps: steps of the whole run.
        loss: this step's loss (scalar tensor, before the update).
        parts: this step's loss parts, as the step's loss callable returned them.
        running: exponential running means of the parts (empty without ``running_rate``).
    """

    step: int
    steps: int
    loss: torch.Tensor
    parts: Mapping[str, Any]
    running: dict[str, float]


def start_run(seed: int) -> None:
    """One torch thread and ``torch.manual_seed(seed)``."""
    torch.set_num_threads(1)
    torch.manual_seed(seed)


def warmup_cosine(opt: torch.optim.Optimizer, steps: int, warmup_steps: int,
                  floor: float = 0.0) -> torch.optim.lr_scheduler.LambdaLR:
    """Learning-rate factor ``min(1, (s + 1) / warmup_steps)`` times a cosine from 1 at step
    0 to ``floor`` at step ``steps`` (and after)."""
    return torch.optim.lr_scheduler.LambdaLR(
        opt, lambda s: min(1.0, (s + 1) / warmup_steps)
        * (floor + (1.0 - floor) * 0.5 * (1 + math.cos(math.pi * min(1.0, s / steps)))))


def fit(net: torch.nn.Module, opt: torch.optim.Optimizer,
        sched: torch.optim.lr_scheduler.LRScheduler, steps: int,
        step_loss: Callable[[], tuple[torch.Tensor, Mapping[str, Any]]], log_every: int,
        on_log: Callable[[Progress], None], running_rate: float | None = None,
        clip_norm: float = 1.0) -> dict[str, float]:
    """Train ``net`` in train mode for ``steps`` steps.

    Each step calls ``step_loss()`` (draw a batch, return the loss and its parts), zeroes
    the gradients, back-propagates, clips the gradient norm to ``clip_norm``, and steps the
    optimiser and then the scheduler.

    Args:
        running_rate: weight of a new value in the running means of the parts (which must
            then be floats); None keeps none.
        on_log: called with the ``Progress`` of every ``log_every``-th step and the last.
    Returns:
        The running means after the last step.
    """
    run: dict[str, float] = {}
    net.train()
    for step in range(1, steps + 1):
        loss, parts = step_loss()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), clip_norm)
        opt.step()
        sched.step()
        if running_rate is not None:
            for k, v in parts.items():
                run[k] = (1.0 - running_rate) * run.get(k, v) + running_rate * v
        if step % log_every == 0 or step == steps:
            on_log(Progress(step, steps, loss, parts, dict(run)))
    return run
