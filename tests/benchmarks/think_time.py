"""Time to think for the ``paperbot`` strategy (plain PyTorch loop against ours) and for ``ensemble``, ``gp`` and ``portfolio``.

What it measures, at the paper's settings (4 Linear layers of width 512, 1000 AdamW steps on
minibatches of 8, lr 0.01, weight decay 0.1, smooth-L1 loss) with 100 observations of 5
parameters:

- plain: ``nn.Sequential``, ``torch.optim.AdamW`` with its defaults, autograd, one
  ``torch.randint`` per step, PyTorch's default threads; then the same inverse design (same
  starts, steps and step size) with autograd for the input gradient;
- ours: ``PaperBot.ask()`` (``optimizer.surrogate`` and ``inverse_design``), from the main
  thread and from a ``ThreadPoolExecutor`` worker (where the cell's ``ProposeDesign`` runs it),
  with the default one thread and, for comparison, two.

The same 100 observations are then given to the ``ensemble`` strategy (fitted on all of them,
``trust_region=False``, its slowest case; and with its trust region as those observations leave
it) and, when BoTorch is installed, to ``gp`` and to ``portfolio`` (once with each member leading:
one proposes, the other only fits; and once for a stall's exploring ask: both fit, the GP draws
a Thompson sample), each asked from a worker thread, so that the
strategies' think times are compared in one process on one machine.

Each figure is the median of ``--repeats`` runs. It then checks the mathematics: (1) both fits
reach a similar training loss on all 100 observations, and (2) from the same initial weights
and the same minibatches, our fit lands on the same parameters as the plain loop: with the
public ``torch.optim.AdamW`` update our fallback uses, bit for bit; with the fused AdamW kernel
(same formula, arithmetic in another order) the float32 rounding differences grow over 1000
chaotic steps, so there the check is that the training loss matches. It exits non-zero if a
check fails.

Run: ``python tests/benchmarks/think_time.py [--repeats 3]``
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import torch
from torch import nn

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import optimizer.surrogate as surrogate_module  # noqa: E402
from optimizer.spaces.design_space import DesignSpace  # noqa: E402
from optimizer.strategies.paperbot import DESIGN_STEP_SIZE, DESIGN_STEPS, N_STARTS, PaperBot  # noqa: E402
from optimizer.surrogate import MLPSurrogate, fast_cpu_math  # noqa: E402

N_OBSERVATIONS = 100
SPACE = DesignSpace.box(
    ["fold_a_mm", "fold_a_deg", "fold_b_mm", "fold_b_deg", "release_deg"],
    [60.0, 20.0, 60.0, 20.0, 10.0],
    [140.0, 70.0, 140.0, 70.0, 60.0],
)


def make_data(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """100 uniform designs and a smooth, noisy reward with an interior optimum (metres, say)."""
    rng = np.random.default_rng(seed)
    z = SPACE.sample(rng, N_OBSERVATIONS)
    u = SPACE.to_unit(z)
    reward = 4.0 - 6.0 * np.sum((u - [0.6, 0.4, 0.6, 0.4, 0.3]) ** 2 * [1.0, 2.0, 1.0, 2.0, 3.0], axis=1)
    reward += 0.5 * np.sin(5 * u[:, 0]) * np.cos(4 * u[:, 4]) + 0.1 * rng.standard_normal(N_OBSERVATIONS)
    return z, reward


def standardised(z: np.ndarray, reward: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
    """The network's inputs and targets, as the strategy makes them."""
    x = torch.tensor(SPACE.to_unit(z), dtype=torch.float32)
    y = torch.tensor((reward - reward.mean()) / reward.std(), dtype=torch.float32)
    return x, y


def plain_network(dim: int) -> nn.Sequential:
    """The paper's MLP as ``nn.Sequential``."""
    return nn.Sequential(
        nn.Linear(dim, 512),
        nn.ReLU(),
        nn.Linear(512, 512),
        nn.ReLU(),
        nn.Linear(512, 512),
        nn.ReLU(),
        nn.Linear(512, 1),
    )


def plain_fit(
    net: nn.Sequential, x: torch.Tensor, y: torch.Tensor, index: torch.Tensor | None = None
) -> None:
    """The obvious training loop; ``index`` (steps, 8) fixes the minibatches, else one draw per step."""
    opt = torch.optim.AdamW(net.parameters(), lr=0.01, weight_decay=0.1)
    for step in range(1000):
        batch = index[step] if index is not None else torch.randint(0, len(x), (8,))
        loss = nn.functional.smooth_l1_loss(net(x[batch]).squeeze(-1), y[batch])
        opt.zero_grad()
        loss.backward()
        opt.step()


def plain_inverse_design(net: nn.Sequential, starts: np.ndarray) -> np.ndarray:
    """Projected gradient ascent with autograd, the same starts, steps and step size as ours."""
    u = SPACE.to_unit(starts)
    for _ in range(DESIGN_STEPS):
        ut = torch.tensor(u, dtype=torch.float32, requires_grad=True)
        net(ut).sum().backward()
        u = SPACE.to_unit(SPACE.project(SPACE.from_unit(u + DESIGN_STEP_SIZE * ut.grad.numpy())))
    with torch.no_grad():
        pred = net(torch.tensor(u, dtype=torch.float32)).squeeze(-1).numpy()
    return SPACE.from_unit(u[int(np.argmax(pred))])


def full_data_loss(predict: torch.Tensor, y: torch.Tensor) -> float:
    """Mean smooth-L1 loss over every observation."""
    return float(nn.functional.smooth_l1_loss(predict, y))


def time_plain(x: torch.Tensor, y: torch.Tensor, repeats: int) -> tuple[float, list[float]]:
    """Median plain think time, and each run's full-data training loss."""
    times, losses = [], []
    for r in range(repeats):
        torch.manual_seed(100 + r)
        starts = SPACE.sample(np.random.default_rng(r), N_STARTS)
        start = time.perf_counter()
        net = plain_network(SPACE.dim)
        plain_fit(net, x, y)
        plain_inverse_design(net, starts)
        times.append(time.perf_counter() - start)
        with torch.no_grad():
            losses.append(full_data_loss(net(x).squeeze(-1), y))
    return statistics.median(times), losses


def time_ours(
    z: np.ndarray, reward: np.ndarray, repeats: int, threads: int, in_worker: bool
) -> tuple[float, list[float]]:
    """Median think time of ``PaperBot.ask`` (greedy branch), and each fit's full-data loss."""
    opt = PaperBot(SPACE, seed=0, epsilon=0.0, num_threads=threads)
    for design, r in zip(z, reward, strict=True):
        opt.tell(design, float(r))
    x, y = standardised(z, reward)
    times, losses = [], []
    executor = ThreadPoolExecutor(max_workers=1) if in_worker else None
    try:
        for _ in range(repeats):
            if executor is not None:
                executor.submit(opt.ask).result()
            else:
                opt.ask()
            times.append(opt.last_ask_info["think_seconds"])
            losses.append(full_data_loss(opt.surrogate.predict(x), y))
    finally:
        if executor is not None:
            executor.shutdown()
    return statistics.median(times), losses


def time_strategy(
    name: str, z: np.ndarray, reward: np.ndarray, repeats: int, leader: str | None = None, **options: object
) -> tuple[float, dict]:
    """Median think time of ``name``'s ask from a worker thread after all observations, and the last ask's info.

    ``leader``, for the portfolio: the member made to lead (by giving the other one larger recent
    prediction errors, and switching off the stall rule, which would otherwise hand some asks to
    the GP), since the observations are told at once and score neither member; ``"thompson"``:
    every ask is a stall's exploring one (both members fit, the GP draws).
    """
    from optimizer import make_optimizer

    opt = make_optimizer(name, SPACE, seed=0, **options)
    for design, r in zip(z, reward, strict=True):
        opt.tell(design, float(r))
    if leader == "thompson":
        opt.leader = lambda: "thompson"
    elif leader is not None:
        opt.errors = {member: [0.0 if member == leader else 1.0] * opt.window for member in opt.errors}
        opt.patience = None
    times = []
    with ThreadPoolExecutor(max_workers=1) as executor:
        for _ in range(repeats):
            start = time.perf_counter()
            executor.submit(opt.ask).result()
            times.append(time.perf_counter() - start)
    return statistics.median(times), dict(opt.last_ask_info)


def same_minibatch_check(x: torch.Tensor, y: torch.Tensor) -> tuple[float, float, float, float]:
    """From one init and one minibatch sequence: max |param diff| (fused, fallback), losses (plain, fused)."""
    ours = MLPSurrogate(SPACE.dim)
    ours.reset(torch.Generator().manual_seed(7))
    init = ours.state_dict()
    index = torch.randint(0, len(x), (1000, 8), generator=torch.Generator().manual_seed(8))
    net = ours.to_module()
    plain_fit(net, x, y, index)
    reference = net.state_dict()
    diffs, fused_loss = [], float("nan")
    for fused in (True, False):
        kernel = surrogate_module._FUSED_ADAMW
        if not fused:
            surrogate_module._FUSED_ADAMW = None
        try:
            ours.load_state_dict(init)
            with fast_cpu_math():
                ours.fit(x, y, torch.Generator().manual_seed(8))
        finally:
            surrogate_module._FUSED_ADAMW = kernel
        diffs.append(max(float((ours.state_dict()[k] - reference[k]).abs().max()) for k in reference))
        if fused:
            fused_loss = full_data_loss(ours.predict(x), y)
    with torch.no_grad():
        plain_loss = full_data_loss(net(x).squeeze(-1), y)
    return diffs[0], diffs[1], plain_loss, fused_loss


def main() -> int:
    """Measure, print, check."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    z, reward = make_data()
    x, y = standardised(z, reward)
    print(
        f"torch {torch.__version__}, {torch.get_num_threads()} threads by default; "
        f"{N_OBSERVATIONS} observations of {SPACE.dim} parameters; median of {args.repeats}"
    )

    plain_s, plain_losses = time_plain(x, y, args.repeats)
    print(f"plain  fit + inverse design: {plain_s:6.3f} s   (full-data loss {np.median(plain_losses):.4f})")
    rows = {}
    for label, threads, worker in [
        ("ours, main thread, 1 thread  ", 1, False),
        ("ours, worker thread, 1 thread", 1, True),
        ("ours, main thread, 2 threads ", 2, False),
        ("ours, worker thread, 2 threads", 2, True),
    ]:
        seconds, losses = time_ours(z, reward, args.repeats, threads, worker)
        rows[label] = (seconds, losses)
        print(
            f"{label}: {seconds:6.3f} s   (full-data loss {np.median(losses):.4f})   ratio {plain_s / seconds:5.1f}x"
        )

    ours_s, our_losses = rows["ours, worker thread, 1 thread"]
    fused_diff, fallback_diff, same_plain, same_fused = same_minibatch_check(x, y)
    print(
        f"same init and minibatches: max |param diff| fallback {fallback_diff:.2e}, fused {fused_diff:.2e}; "
        f"full-data loss plain {same_plain:.4f}, fused {same_fused:.4f}"
    )

    ensemble_s, info = time_strategy("ensemble", z, reward, args.repeats, trust_region=False)
    print(
        f"ensemble, all {info['fit_observations']} observations fitted: {ensemble_s:6.3f} s "
        f"(fit {info['fit_seconds']:.3f} s, candidate search {info['think_seconds'] - info['fit_seconds']:.3f} s)"
        f"   ratio to paperbot (ours) {ours_s / ensemble_s:5.1f}x"
    )
    region_s, info = time_strategy("ensemble", z, reward, args.repeats)
    print(
        f"ensemble, trust region {info['region_length']:.3g} wide, {info['fit_observations']} observations fitted: "
        f"{region_s:6.3f} s   ratio to paperbot (ours) {ours_s / region_s:5.1f}x"
    )
    try:
        gp_s, _ = time_strategy("gp", z, reward, args.repeats)
        print(
            f"gp (BoTorch SingleTaskGP + LogEI): {gp_s:6.3f} s   ratio ensemble / gp {ensemble_s / gp_s:5.2f}"
        )
        print(f"gp's ask + ensemble's ask (a portfolio whose members both propose): {gp_s + region_s:6.3f} s")
        for leader in ("gp", "ensemble", "thompson"):
            portfolio_s, info = time_strategy("portfolio", z, reward, args.repeats, leader=leader)
            what = {
                "gp": "gp proposes, ensemble fits",
                "ensemble": "ensemble proposes, gp fits",
                "thompson": "a stall's exploring ask: both fit, the GP's Thompson draw",
            }[leader]
            assert info["member"] == leader, info["member"]
            print(
                f"portfolio ({what}): "
                f"{portfolio_s:6.3f} s   ratio portfolio / gp {portfolio_s / gp_s:5.2f}   (budget 1 s)"
            )
    except ImportError as error:
        print(f"gp and portfolio not timed: {error}")

    ok = True
    for what, a, b in [
        ("independent runs", float(np.median(plain_losses)), float(np.median(our_losses))),
        ("same init and minibatches", same_plain, same_fused),
    ]:
        if not abs(a - b) <= 0.5 * max(a, b) + 0.01:
            print(f"FAIL: training losses differ ({what}): plain {a:.4f} vs ours {b:.4f}")
            ok = False
    if fallback_diff != 0.0:
        print("FAIL: our fit with the public AdamW update does not reproduce the plain loop bit for bit")
        ok = False
    print(
        f"think time (default configuration, worker thread): plain {plain_s:.3f} s, ours {ours_s:.3f} s, "
        f"ratio {plain_s / ours_s:.1f}x; ensemble {ensemble_s:.3f} s (budget 1 s); "
        f"checks {'passed' if ok else 'FAILED'}"
    )
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
