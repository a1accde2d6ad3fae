"""The paper's strategy: surrogate fit, inverse design with projection, epsilon branch, warm start."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

import optimizer.surrogate as surrogate_module
from optimizer import DesignError, DesignSpace, make_optimizer
from optimizer.strategies.paperbot import PaperBot, inverse_design
from optimizer.surrogate import FitSettings, MLPSurrogate, fast_cpu_math, load_weights

# Cheap settings for tests that exercise the strategy's logic, not the paper's numbers.
CHEAP = {"fit_iterations": 30, "hidden_width": 16, "n_starts": 4, "design_steps": 5}


class SumAtMost:
    """Linear constraint ``z[0] + z[1] <= total`` inside the box [0, 1] x [0, 1] (exact projection)."""

    def __init__(self, total: float) -> None:
        self.total = total

    def violation(self, z: np.ndarray) -> np.ndarray:
        return np.maximum(z[:, 0] + z[:, 1] - self.total, 0.0)

    def project(self, z: np.ndarray) -> np.ndarray:
        out = z.copy()
        excess = out[:, 0] + out[:, 1] - self.total
        bad = excess > 0
        out[bad, 0] -= excess[bad] / 2
        out[bad, 1] -= excess[bad] / 2
        low0 = bad & (out[:, 0] < 0)
        out[low0, 0], out[low0, 1] = 0.0, self.total
        low1 = bad & (out[:, 1] < 0)
        out[low1, 1], out[low1, 0] = 0.0, self.total
        return out


def box3() -> DesignSpace:
    return DesignSpace.box(["a_mm", "b_deg", "c"], [10.0, -30.0, 0.0], [110.0, 30.0, 1.0])


def quadratic(space: DesignSpace, z: np.ndarray) -> np.ndarray:
    u = space.to_unit(np.atleast_2d(z))
    return -np.sum((u - 0.6) ** 2, axis=1)


def told(opt: PaperBot, n: int, seed: int = 1) -> PaperBot:
    rng = np.random.default_rng(seed)
    for z in opt.space.sample(rng, n):
        opt.tell(z, float(quadratic(opt.space, z)[0]))
    return opt


# -- the surrogate ------------------------------------------------------------------------------


def test_surrogate_is_the_papers_mlp():
    s = MLPSurrogate(5)
    module = s.to_module()
    linears = [m for m in module if isinstance(m, nn.Linear)]
    assert [(m.in_features, m.out_features) for m in linears] == [(5, 512), (512, 512), (512, 512), (512, 1)]
    assert sum(isinstance(m, nn.ReLU) for m in module) == 3
    assert FitSettings() == FitSettings(iterations=1000, batch_size=8, learning_rate=0.01, weight_decay=0.1)


def test_fit_reduces_the_loss():
    rng = np.random.default_rng(0)
    x = torch.tensor(rng.uniform(size=(40, 3)), dtype=torch.float32)
    y = torch.sin(3 * x[:, 0]) - x[:, 1] ** 2
    s = MLPSurrogate(3, hidden_width=64)
    gen = torch.Generator().manual_seed(0)
    s.reset(gen)
    with fast_cpu_math():
        result = s.fit(x, (y - y.mean()) / y.std(), gen, FitSettings(iterations=300))
    assert len(result.losses) == 300
    assert result.final_loss < 0.3 * result.initial_loss


def test_fit_matches_autograd_and_torch_adamw(monkeypatch):
    """Same init and minibatches: the public-AdamW path is bit for bit the plain loop; fused is close."""
    rng = np.random.default_rng(1)
    x = torch.tensor(rng.uniform(size=(30, 4)), dtype=torch.float32)
    y = torch.tensor(rng.standard_normal(30), dtype=torch.float32)
    s = MLPSurrogate(4, hidden_width=32)
    s.reset(torch.Generator().manual_seed(2))
    init = s.state_dict()
    steps = 40
    index = torch.randint(0, 30, (steps, 8), generator=torch.Generator().manual_seed(3))
    net = s.to_module()
    opt = torch.optim.AdamW(net.parameters(), lr=0.01, weight_decay=0.1)
    for t in range(steps):
        loss = nn.functional.smooth_l1_loss(net(x[index[t]]).squeeze(-1), y[index[t]])
        opt.zero_grad()
        loss.backward()
        opt.step()
    reference = net.state_dict()

    s.fit(x, y, torch.Generator().manual_seed(3), FitSettings(iterations=steps))  # fused kernel
    for key, value in s.state_dict().items():
        assert torch.allclose(value, reference[key], atol=1e-4), key
    monkeypatch.setattr(surrogate_module, "_FUSED_ADAMW", None)
    s.load_state_dict(init)
    s.fit(x, y, torch.Generator().manual_seed(3), FitSettings(iterations=steps))
    for key, value in s.state_dict().items():
        assert torch.equal(value, reference[key]), key


def test_input_gradient_matches_autograd():
    s = MLPSurrogate(3, hidden_width=16)
    s.reset(torch.Generator().manual_seed(0))
    x = torch.rand(6, 3, requires_grad=True)
    s.to_module()(x).sum().backward()
    pred, grad = s.value_and_input_gradient(x.detach())
    assert torch.allclose(grad, x.grad, atol=1e-6)
    assert torch.allclose(pred, s.predict(x.detach()))


def test_fast_cpu_math_restores_thread_count():
    outer = torch.get_num_threads()
    torch.set_num_threads(2)  # a count other than fast_cpu_math's (tests/conftest.py runs torch on one)
    try:
        with fast_cpu_math(1):
            assert torch.get_num_threads() == 1
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(outer)


def test_bad_weights_are_refused(tmp_path):
    s = MLPSurrogate(3, hidden_width=16)
    state = s.state_dict()
    state["2.weight"] = torch.zeros(3, 3)
    with pytest.raises(ValueError, match="2.weight"):
        s.load_state_dict(state)
    with pytest.raises(FileNotFoundError):
        load_weights(tmp_path / "missing.pt")


# -- inverse design and projection ---------------------------------------------------------------


def test_every_inverse_design_step_is_feasible():
    space = DesignSpace(("x", "y", "w"), np.zeros(3), np.ones(3), constraint=SumAtMost(1.0))
    rng = np.random.default_rng(0)
    z = space.sample(rng, 60)
    reward = z[:, 0] + 2 * z[:, 1] + 0.1 * z[:, 2]  # pushes the ascent into the constraint
    s = MLPSurrogate(3, hidden_width=32)
    gen = torch.Generator().manual_seed(0)
    s.reset(gen)
    y = torch.tensor((reward - reward.mean()) / reward.std(), dtype=torch.float32)
    s.fit(torch.tensor(space.to_unit(z), dtype=torch.float32), y, gen, FitSettings(iterations=200))
    result = inverse_design(s, space, space.sample(rng, 16), steps=40, step_size=0.1, record_path=True)
    assert result.path is not None and result.path.shape == (41, 16, 3)
    assert np.all(space.is_feasible(result.path.reshape(-1, 3)))
    assert space.is_feasible(result.design)
    assert result.design[0] + result.design[1] == pytest.approx(1.0, abs=1e-6)  # climbed to the boundary
    assert result.predicted == pytest.approx(float(result.final_predictions.max()))


def test_paperbot_asks_are_feasible_in_a_constrained_space():
    space = DesignSpace(("x", "y"), np.zeros(2), np.ones(2), constraint=SumAtMost(0.8))
    opt = PaperBot(space, seed=3, epsilon=0.0, **CHEAP)
    for _ in range(12):
        z = opt.ask()
        assert space.is_feasible(z)
        opt.tell(z, float(z[0] + z[1]))


# -- the epsilon-greedy branch -------------------------------------------------------------------


def test_uniform_before_two_observations():
    opt = PaperBot(box3(), seed=0, epsilon=0.0, **CHEAP)
    opt.ask()
    assert opt.last_ask_info["branch"] == "random"
    told(opt, 1)
    opt.ask()
    assert opt.last_ask_info["branch"] == "random"
    told(opt, 1, seed=2)
    opt.ask()
    assert opt.last_ask_info["branch"] == "greedy"


@pytest.mark.parametrize("epsilon", [0.0, 0.3, 1.0])
def test_epsilon_branch_rate(epsilon):
    opt = told(
        PaperBot(
            box3(), seed=5, epsilon=epsilon, fit_iterations=1, hidden_width=4, n_starts=1, design_steps=0
        ),
        3,
    )
    asks = 400
    random = 0
    for _ in range(asks):  # asks without tells draw fresh streams, so branches are independent draws
        opt.ask()
        random += opt.last_ask_info["branch"] == "random"
    rate = random / asks
    assert abs(rate - epsilon) <= 4 * np.sqrt(epsilon * (1 - epsilon) / asks) + 1e-9


def test_greedy_info_and_default_epsilon():
    assert PaperBot(box3()).epsilon == 0.1
    opt = told(PaperBot(box3(), seed=0, epsilon=0.0, **CHEAP), 10)
    opt.ask()
    info = opt.last_ask_info
    assert info["branch"] == "greedy"
    for key in ("predicted_reward", "fit_loss", "fit_seconds", "design_seconds", "think_seconds"):
        assert np.isfinite(info[key]), key


def test_paper_settings_think_once():
    """One greedy ask at the paper's settings (1000 iterations, width 512) fits and is deterministic.

    How long it takes is measured by tests/benchmarks/ (think times), not asserted here.
    """
    space = DesignSpace.box(["a", "b", "c", "d", "e"], [0.0] * 5, [1.0] * 5)
    first, second = (told(make_optimizer("paperbot", space, seed=11, epsilon=0.0), 20) for _ in range(2))
    z1, z2 = first.ask(), second.ask()
    np.testing.assert_array_equal(z1, z2)
    info = first.last_ask_info
    assert info["branch"] == "greedy"
    assert info["fit_loss"] < info["fit_initial_loss"]
    assert info["think_seconds"] > 0.0  # reported for the run's log


# -- warm start ----------------------------------------------------------------------------------


def test_warm_start_first_fit_starts_from_saved_weights(tmp_path, monkeypatch):
    source = told(PaperBot(box3(), seed=0, **CHEAP), 8)
    path = tmp_path / "surrogate.pt"
    source.save_weights(path)
    saved = torch.load(path, weights_only=True)

    seen: list[dict[str, torch.Tensor]] = []
    real_fit = MLPSurrogate.fit

    def spy(self, *args, **kwargs):
        seen.append(self.state_dict())
        return real_fit(self, *args, **kwargs)

    monkeypatch.setattr(MLPSurrogate, "fit", spy)
    for warm in (path, saved):
        opt = told(PaperBot(box3(), seed=1, epsilon=0.0, warm_start=warm, **CHEAP), 3)
        opt.ask()
        assert opt.last_ask_info["warm_start"] is True
        for key, value in saved.items():
            assert torch.equal(seen[-1][key], value), key
        opt.tell(opt.ask(), 0.0)
        opt.ask()  # every fit starts from the warm weights, not the previous fit's
        for key, value in saved.items():
            assert torch.equal(seen[-1][key], value), key

    cold = told(PaperBot(box3(), seed=1, epsilon=0.0, **CHEAP), 3)
    cold.ask()
    assert not torch.equal(seen[-1]["2.weight"], saved["2.weight"])


def test_warm_start_of_another_shape_is_refused(tmp_path):
    path = tmp_path / "w.pt"
    told(PaperBot(box3(), seed=0, **CHEAP), 4).save_weights(path)
    with pytest.raises(ValueError, match="surrogate weights"):
        PaperBot(box3(), warm_start=path, hidden_width=32)
    with pytest.raises(RuntimeError):
        PaperBot(box3(), **CHEAP).save_weights(tmp_path / "none.pt")


# -- determinism and bad input -------------------------------------------------------------------


def test_same_seed_and_observations_give_the_same_asks():
    def run(seed: int) -> list[np.ndarray]:
        opt = told(PaperBot(box3(), seed=seed, epsilon=0.3, **CHEAP), 3)
        out = []
        for i in range(6):
            out.append(opt.ask())
            out.append(opt.ask())  # a second ask before the tell
            opt.tell(out[-1], float(quadratic(opt.space, out[-1])[0]) + i)
        return out

    a, b, c = run(4), run(4), run(5)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    assert any(not np.array_equal(x, y) for x, y in zip(a, c, strict=True))


def test_bad_tells_are_refused_and_change_nothing():
    opt = told(PaperBot(box3(), seed=2, epsilon=0.0, **CHEAP), 4)
    before = (opt.designs.copy(), opt.rewards.copy())
    z = opt.ask()
    for design, reward, error in [
        (z, float("nan"), ValueError),
        (z, float("inf"), ValueError),
        (np.array([500.0, 0.0, 0.5]), 1.0, DesignError),
        (np.array([50.0, 0.0]), 1.0, DesignError),
    ]:
        with pytest.raises(error):
            opt.tell(design, reward)
    np.testing.assert_array_equal(opt.designs, before[0])
    np.testing.assert_array_equal(opt.rewards, before[1])
    fresh = told(PaperBot(box3(), seed=2, epsilon=0.0, **CHEAP), 4)
    fresh.ask()
    np.testing.assert_array_equal(opt.ask(), fresh.ask())  # the stream is where it was


def test_bad_options_are_refused():
    with pytest.raises(ValueError, match="epsilon"):
        PaperBot(box3(), epsilon=1.5)
    with pytest.raises(ValueError):
        PaperBot(box3(), n_starts=0)
