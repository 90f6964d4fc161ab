"""The shared optimisation loop (learned.training)."""

from __future__ import annotations

import math

import pytest

torch = pytest.importorskip("torch")

from learned.training import Progress, fit, start_run, warmup_cosine


def _problem(seed: int):
    start_run(seed)
    net = torch.nn.Linear(3, 2)
    opt = torch.optim.AdamW(net.parameters(), lr=1e-2, weight_decay=1e-4)
    return net, opt, warmup_cosine(opt, 7, 2, floor=0.1), torch.Generator().manual_seed(seed)


def test_fit_is_the_plain_clipped_loop_and_reports_every_log_every_steps():
    def batch_loss(net, g):
        x = torch.randn(8, 3, generator=g)
        loss = ((net(x) - x[:, :2]) ** 2).mean()
        return loss, {"mse": float(loss.detach())}

    net, opt, sched, g = _problem(0)
    seen: list[Progress] = []
    run = fit(net, opt, sched, 7, lambda: batch_loss(net, g), 3, seen.append,
              running_rate=0.1)
    ref, opt2, sched2, g2 = _problem(0)
    mean: dict[str, float] = {}
    for _ in range(7):
        loss, parts = batch_loss(ref, g2)
        opt2.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(ref.parameters(), 1.0)
        opt2.step()
        sched2.step()
        mean["mse"] = 0.9 * mean.get("mse", parts["mse"]) + 0.1 * parts["mse"]
    for a, b in zip(net.parameters(), ref.parameters()):
        assert torch.equal(a, b)
    assert run == mean and [p.step for p in seen] == [3, 6, 7]
    assert seen[-1].running == mean and seen[-1].steps == 7


def test_warmup_cosine_rises_then_decays_to_the_floor():
    opt = torch.optim.SGD([torch.zeros(1, requires_grad=True)], lr=1.0)
    f = warmup_cosine(opt, 10, 4, floor=0.2).lr_lambdas[0]
    assert f(0) == pytest.approx(0.25 * (0.2 + 0.8 * 0.5 * (1 + math.cos(0.0))))
    assert f(10) == pytest.approx(0.2) and f(20) == pytest.approx(0.2)
