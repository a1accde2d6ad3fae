"""The ``ensemble`` strategy: its networks, its spread, its acquisition, its asks, and resuming it.

The rules every strategy keeps (determinism, bad tells refused, feasible asks) are checked for it
in tests/test_optimizer_baselines.py with the other strategies.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from cell.runtime.optimizer_catch_up import rebuild_optimizer
from cell.runtime.session import execute, plan_run
from optimizer import DesignSpace, make_optimizer
from optimizer.acquisition import log_expected_improvement, log_h, upper_confidence_bound
from optimizer.ensemble_surrogate import EnsembleFitSettings, StackedEnsemble
from optimizer.stores.sqlite import TrialStore
from optimizer.strategies.ensemble import EnsembleBO, _unwarp, warp_rewards
from optimizer.trust_region import TrustRegion

SMALL = {"fit_steps": 150, "raw_samples": 64, "restarts": 4, "local_starts": 4, "design_steps": 10}


def square(dim: int = 2) -> DesignSpace:
    return DesignSpace.box([f"p{i}" for i in range(dim)], [0.0] * dim, [10.0] * dim)


# -- the networks -------------------------------------------------------------------------------


def test_batched_fit_is_each_members_mse_under_autograd_and_adamw():
    """One step of the hand-written batched fit equals autograd + torch.optim.AdamW on the same loss."""
    settings = EnsembleFitSettings(members=3, width=8, steps=1, learning_rate=0.01, final_learning_rate=0.01)
    ensemble = StackedEnsemble(4, settings, torch.Generator().manual_seed(0))
    x = torch.rand(20, 4, generator=torch.Generator().manual_seed(1)) * 2 - 1
    y = torch.randn(20, generator=torch.Generator().manual_seed(2))
    flat = ensemble.flat.clone().requires_grad_(True)
    weights, biases = ensemble._views(flat)
    stacked = x.unsqueeze(0).expand(3, -1, -1)
    members = ensemble._forward(weights, biases, stacked) + ensemble._forward(
        ensemble.prior_weights, ensemble.prior_biases, stacked
    )
    ((members - y) ** 2).mean(dim=1).sum().backward()
    reference = torch.optim.AdamW([flat], lr=0.01, weight_decay=settings.weight_decay)
    reference.step()
    ensemble.fit(x, y)
    assert torch.allclose(ensemble.flat, flat.detach(), atol=1e-6)


def test_members_fit_the_data_and_disagree_away_from_it():
    """The spread shrinks near observed points: small where there are data, large where there are none."""
    rng = np.random.default_rng(0)
    x = rng.uniform(-1.0, 0.0, size=(30, 2))  # observations only in the left half
    y = np.sin(3 * x[:, 0]) + x[:, 1]
    ensemble = StackedEnsemble(2, EnsembleFitSettings(steps=400), torch.Generator().manual_seed(3))
    loss = ensemble.fit(torch.as_tensor(x, dtype=torch.float32), torch.as_tensor(y, dtype=torch.float32))
    with torch.no_grad():
        at_data = ensemble(torch.as_tensor(x, dtype=torch.float32))
        far = ensemble(torch.as_tensor(rng.uniform(0.5, 1.0, size=(30, 2)), dtype=torch.float32))
    assert loss < 1e-3
    assert float((at_data.mean(0) - torch.as_tensor(y, dtype=torch.float32)).abs().max()) < 0.1
    assert float(at_data.std(0).median()) * 5 < float(far.std(0).median())


def test_bad_fit_settings_and_inputs_are_refused():
    with pytest.raises(ValueError, match="members >= 2"):
        EnsembleFitSettings(members=1)
    with pytest.raises(ValueError, match="final_learning_rate"):
        EnsembleFitSettings(learning_rate=0.01, final_learning_rate=0.1)
    ensemble = StackedEnsemble(2, EnsembleFitSettings(steps=2), torch.Generator().manual_seed(0))
    with pytest.raises(ValueError, match="expected"):
        ensemble(torch.zeros(3, 5))
    with pytest.raises(ValueError, match="finite"):
        ensemble.fit(torch.zeros(3, 2), torch.tensor([0.0, float("nan"), 1.0]))


# -- the acquisition ----------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["ucb", "ei"])
def test_at_equal_means_the_acquisition_prefers_the_larger_spread(name):
    mean = torch.zeros(3, dtype=torch.float64)
    spread = torch.tensor([0.01, 0.3, 1.0], dtype=torch.float64)
    value = (
        upper_confidence_bound(mean, spread, 1.0)
        if name == "ucb"
        else log_expected_improvement(mean, spread, 0.5)
    )
    assert value[0] < value[1] < value[2]


def test_log_ei_is_exact_far_below_the_best_where_plain_ei_underflows():
    import mpmath

    mpmath.mp.dps = 40
    for z in (-1000.0, -40.0, -8.0, -1.0, 0.0, 2.0, 30.0):
        exact = float(mpmath.log(mpmath.npdf(z) + z * mpmath.ncdf(z)))
        assert float(log_h(torch.tensor([z]))[0]) == pytest.approx(exact, rel=1e-9, abs=1e-9)
    z = torch.linspace(-60.0, 10.0, 701, dtype=torch.float64, requires_grad=True)
    log_h(z).sum().backward()
    assert torch.isfinite(z.grad).all() and (z.grad > 0).all()  # informative gradient everywhere


def test_reward_warping_keeps_the_order_and_compresses_the_bad_tail():
    rewards = np.array([-1000.0, -10.0, -2.0, -1.0, -0.5])
    warped = warp_rewards(rewards)
    assert np.all(np.diff(warped) > 0) and np.argmax(warped) == 4
    assert warped.mean() == pytest.approx(0.0, abs=1e-12) and warped.std() == pytest.approx(1.0)
    # the near-best differences get a larger share of the scale than under plain standardisation
    plain = (rewards - rewards.mean()) / rewards.std()
    assert warped[4] - warped[3] > 10 * (plain[4] - plain[3])
    assert np.all(warp_rewards(np.array([2.0, 2.0, 2.0])) == 0.0)
    # the predicted reward a run reports is the warp undone
    for value, reward in zip(warped, rewards, strict=True):
        assert _unwarp(float(value), rewards) == pytest.approx(reward, rel=1e-9)


def test_a_prediction_far_below_the_fitted_rewards_unwarps_to_minus_infinity_not_an_overflow():
    # seen in a 100-evaluation portfolio run on Bukin: a network extrapolating to a warped value whose
    # exponential inverse is beyond a float raised OverflowError out of the ask
    rewards = np.array([-250.0, -40.0, -12.0, -3.0, -1.0])
    assert _unwarp(-1000.0, rewards) == -np.inf
    assert np.isfinite(_unwarp(float(warp_rewards(rewards).min()) - 5.0, rewards))  # a modest one maps back


# -- the strategy -------------------------------------------------------------------------------


def test_starts_with_a_sobol_design_then_fits():
    opt = EnsembleBO(square(2), seed=4, **SMALL)
    first = [opt.ask() for _ in range(1)]
    assert opt.last_ask_info == {"branch": "initial", "index": 0}
    for _ in range(4):
        z = opt.ask()
        opt.tell(z, float(-np.sum((z - 7.0) ** 2)))
    z = opt.ask()
    info = opt.last_ask_info
    assert info["branch"] == "acquisition" and info["think_seconds"] > 0
    assert np.isfinite(info["predicted_reward"]) and info["predicted_spread"] >= 0
    assert opt.space.is_feasible(z) and first[0].shape == (2,)
    mean, spread = opt.predict(z)
    assert mean[0] == pytest.approx(info["predicted_mean"], abs=1e-6)
    assert spread[0] == pytest.approx(info["predicted_spread"], abs=1e-6)


@pytest.mark.parametrize("acquisition", ["ucb", "ei"])
def test_with_equal_rewards_the_next_design_is_in_the_unexplored_region(acquisition):
    """Every observation in the left third earned the same reward: the ask goes right.

    Without the trust region, which after so many trials without improvement would (rightly)
    have shrunk around one of them: this is about the acquisition over the whole space.
    """
    space = square(2)
    opt = EnsembleBO(space, seed=1, n_initial=1, acquisition=acquisition, trust_region=False, **SMALL)
    for z in np.random.default_rng(2).uniform([0.0, 0.0], [3.0, 10.0], size=(12, 2)):
        opt.tell(z, 1.0)
    z = opt.ask()
    assert z[0] > 4.0, f"{acquisition} asked for {z}, inside the explored region"


def test_improves_on_its_initial_design():
    opt = EnsembleBO(square(2), seed=0, **SMALL)
    rewards = []
    for _ in range(16):
        z = opt.ask()
        rewards.append(float(-np.sum((opt.space.to_unit(z) - 0.7) ** 2)))
        opt.tell(z, rewards[-1])
    assert max(rewards[4:]) > max(rewards[:4])
    assert max(rewards) > -0.01


def test_bad_options_are_refused():
    with pytest.raises(ValueError, match="acquisition"):
        EnsembleBO(square(), acquisition="pi")
    with pytest.raises(ValueError, match="beta"):
        EnsembleBO(square(), beta=-1.0)
    with pytest.raises(ValueError, match="raw_samples"):
        EnsembleBO(square(), raw_samples=0)
    with pytest.raises(ValueError, match="members"):
        EnsembleBO(square(), members=1)


def test_a_run_resumed_from_its_store_asks_for_the_same_designs(tmp_path):
    """The strategy rebuilt from the trial store after any trial asks what the run asked next."""
    run = plan_run(
        "airplane", trials=13, seed=3, optimizer="ensemble", space="airplane3", run_dir=tmp_path / "r"
    )
    run.update(optimizer_options=SMALL)  # read when the session builds its optimizer
    assert execute(run).state == "completed"
    store = TrialStore(run.store_file)
    completed = store.trials("completed")
    assert len(completed) == 13
    space = make_optimizer("ensemble", _space("airplane3")).space
    for k in (7, 10, 12):  # before and after the fits begin (2 d = 6 initial designs)
        opt = make_optimizer("ensemble", space, seed=3, **SMALL)
        for record in completed[:k]:
            opt.tell(np.asarray(space.from_mapping(record.design)), float(record.reward))
        assert space.as_dict(opt.ask()) == pytest.approx(completed[k].design, abs=1e-9)
    rebuilt = rebuild_optimizer("ensemble", space, 3, store, run.read()["optimizer_options"])
    assert rebuilt.n_observations == 13
    store.close()


def _space(name: str) -> DesignSpace:
    from optimizer.spaces import get_space

    return get_space(name)


# -- the trust region ---------------------------------------------------------------------------


def test_trust_region_grows_on_success_shrinks_on_failure_and_restarts():
    region = TrustRegion(dim=2)
    assert region.length == 0.8 and region.failure_tolerance == 4  # TuRBO: max(4, d)
    region.observe_initial(1.0)
    for reward in (2.0, 3.0, 4.0):  # three improvements in a row double it
        region.update(reward)
    assert region.length == pytest.approx(1.6)
    region.update(5.0)
    region.update(6.0)
    region.update(7.0)
    assert region.length == pytest.approx(1.6)  # capped at max_length
    region.update(7.0 + 1e-6)  # not an improvement by TuRBO's 1e-3 relative rule
    for _ in range(3):
        region.update(0.0)
    assert region.length == pytest.approx(0.8) and region.failures == 0
    while region.restarts == 0:
        region.update(0.0)
    assert region.length == pytest.approx(0.8) and region.restarts == 1
    low, high = region.bounds(np.array([0.1, 0.5]))
    assert np.allclose(low, [0.0, 0.1]) and np.allclose(high, [0.5, 0.9])


def test_the_fit_uses_the_designs_near_the_best_once_the_region_is_small():
    space = square(2)
    opt = EnsembleBO(space, seed=0, n_initial=2, **SMALL)
    rng = np.random.default_rng(5)
    for z in rng.uniform(0.0, 10.0, size=(40, 2)):
        opt.tell(z, float(-np.sum((z - 6.0) ** 2)))
    opt.region.length = 0.1
    chosen = opt._choose_data()
    centre = space.to_unit(opt.best()[0])
    near = np.max(np.abs(space.to_unit(opt.designs) - centre), axis=1) <= 0.1
    assert chosen.sum() >= 6 and np.all(chosen[near])
    z = opt.ask()
    assert np.all(np.abs(space.to_unit(z) - centre) <= 0.05 + 1e-9)  # inside the region
    assert opt.last_ask_info["region_length"] == 0.1


def test_without_a_trust_region_every_observation_is_fitted():
    opt = EnsembleBO(square(2), seed=0, n_initial=2, trust_region=False, **SMALL)
    for z in np.random.default_rng(1).uniform(0.0, 10.0, size=(8, 2)):
        opt.tell(z, float(z[0]))
    opt.ask()
    assert opt.last_ask_info["fit_observations"] == 8 and opt.region is None
