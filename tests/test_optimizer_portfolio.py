"""The portfolio strategy: the GP or the ensemble per ask, by whose predictions of this run were closer."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("botorch", reason="the portfolio's GP needs the 'baselines' extra (botorch)")

from optimizer import make_optimizer  # noqa: E402
from optimizer.spaces.design_space import DesignSpace  # noqa: E402
from optimizer.strategies.portfolio import PortfolioBO  # noqa: E402

SMALL = {
    "gp": {"num_restarts": 2, "raw_samples": 32},
    "ensemble": {
        "members": 3,
        "fit_steps": 60,
        "raw_samples": 64,
        "restarts": 4,
        "local_starts": 4,
        "design_steps": 10,
    },
}
SPACE = DesignSpace.box(names=["a", "b"], low=[0.0, 0.0], high=[1.0, 1.0])


def bowl(z: np.ndarray) -> float:
    return -float((z[0] - 0.3) ** 2 + (z[1] - 0.7) ** 2)


def run(portfolio: PortfolioBO, asks: int) -> list[np.ndarray]:
    designs = []
    for _ in range(asks):
        z = portfolio.ask()
        portfolio.tell(z, bowl(z))
        designs.append(z)
    return designs


def test_the_leader_is_the_gp_until_enough_trials_are_scored_then_whoever_predicted_closer():
    portfolio = PortfolioBO(SPACE, seed=0, window=8, patience=None, **SMALL)
    assert portfolio.leader() == "gp"  # nothing scored
    portfolio.errors = {"gp": [1.0, 1.0, 1.0], "ensemble": [0.1, 0.1, 0.1]}
    assert portfolio.leader() == "gp"  # 3 scored: fewer than window // 2
    portfolio.errors = {"gp": [1.0] * 4, "ensemble": [0.1] * 4}
    assert portfolio.leader() == "ensemble"
    portfolio.errors = {"gp": [0.1] * 4, "ensemble": [0.1] * 4}
    assert portfolio.leader() == "gp"  # a tie
    # only the last window counts: an ensemble that was better long ago, worse lately, is not the leader
    portfolio.errors = {"gp": [1.0] * 20 + [0.2] * 8, "ensemble": [0.0] * 20 + [0.5] * 8}
    assert portfolio.leader() == "gp" and portfolio.recent_errors() == {"gp": 0.2, "ensemble": 0.5}


def test_each_told_trial_scores_both_members_predictions_made_before_its_reward():
    portfolio = make_optimizer("portfolio", SPACE, seed=1, **SMALL)
    designs = run(portfolio, 9)
    n_initial = 2 * SPACE.dim
    assert all(SPACE.is_feasible(z) for z in designs)
    # the Sobol start is the GP's alone; every ask after it was scored for both members
    assert len(portfolio.errors["gp"]) == len(portfolio.errors["ensemble"]) == 9 - n_initial
    assert portfolio.last_ask_info["member"] in ("gp", "ensemble")
    assert set(portfolio.last_ask_info["recent_errors"]) == {"gp", "ensemble"}
    # a scored error is the distance between a member's prediction and the reward then told
    gp = portfolio.members["gp"]
    z = portfolio.ask()
    predicted = float(gp.predict_reward(z.reshape(1, -1))[0])
    portfolio.tell(z, bowl(z))
    assert portfolio.errors["gp"][-1] == pytest.approx(abs(predicted - bowl(z)))
    # both members were told every trial
    assert gp.n_observations == portfolio.members["ensemble"].n_observations == 10


def test_the_same_seed_asks_the_same_designs():
    first = run(PortfolioBO(SPACE, seed=2, **SMALL), 7)
    again = run(PortfolioBO(SPACE, seed=2, **SMALL), 7)
    assert [z.tolist() for z in again] == [z.tolist() for z in first]


@pytest.mark.parametrize("name", ["gp", "ensemble"])
def test_a_member_that_only_fits_predicts_and_asks_later_as_one_that_asked(name):
    """fit_for_ask fits the model of the ask it stands for, and leaves the strategy where that ask would."""
    asked = make_optimizer(name, SPACE, seed=4, **SMALL[name])
    fitted = make_optimizer(name, SPACE, seed=4, **SMALL[name])
    probe = np.array([[0.2, 0.6], [0.8, 0.1], [0.5, 0.5]])
    for round_ in range(8):
        z = asked.ask()
        if round_ >= 2 * SPACE.dim:  # after the Sobol start, where there is a model to fit
            fitted.fit_for_ask()
            assert fitted.predict_reward(probe).tolist() == asked.predict_reward(probe).tolist()
            assert fitted.asks_since_tell == asked.asks_since_tell == 1
        else:
            assert fitted.ask().tolist() == z.tolist()
        for strategy in (asked, fitted):
            strategy.tell(z, bowl(z))
    assert fitted.ask().tolist() == asked.ask().tolist()


def test_only_the_leader_proposes_the_other_member_only_fits(monkeypatch):
    portfolio = PortfolioBO(SPACE, seed=5, **SMALL)
    run(portfolio, 2 * SPACE.dim)  # the Sobol start, through the GP
    portfolio.errors = {"gp": [1.0] * 4, "ensemble": [0.1] * 4}  # the ensemble leads

    def refuse(rng):
        raise AssertionError("the GP proposed although the ensemble leads")

    monkeypatch.setattr(portfolio.members["gp"], "_propose", refuse)
    z = portfolio.ask()
    assert portfolio.last_ask_info["member"] == "ensemble"
    # the GP fitted this ask's model all the same: it predicted the design asked
    assert set(portfolio._predicted) == {"gp", "ensemble"}
    assert portfolio._predicted["gp"] == float(portfolio.members["gp"].predict_reward(z.reshape(1, -1))[0])


def test_a_member_whose_prediction_was_minus_infinity_does_not_lead_until_it_leaves_the_window():
    portfolio = PortfolioBO(SPACE, seed=6, window=4, patience=None, **SMALL)
    portfolio.errors = {"gp": [0.5] * 4, "ensemble": [0.1, 0.1, 0.1, float("inf")]}
    assert portfolio.leader() == "gp"
    portfolio.errors["gp"].append(0.5)
    portfolio.errors["ensemble"] += [0.1] * 3
    assert portfolio.leader() == "gp"  # the infinite error is still among the last 4
    portfolio.errors["gp"] += [0.5] * 3
    portfolio.errors["ensemble"].append(0.1)
    assert portfolio.leader() == "ensemble"


def test_the_ensemble_leads_only_when_its_lead_is_larger_than_the_noise_of_the_errors():
    portfolio = PortfolioBO(SPACE, seed=7, window=8, patience=None, **SMALL)
    # noisy errors: the ensemble is closer on average (mean difference 0.05) but the paired
    # differences scatter by far more (their standard error is 0.24): no clear lead, the GP keeps it
    gp = [0.9, 0.1, 0.8, 0.2, 0.7, 0.3, 0.9, 0.1]
    ensemble = [0.2, 0.9, 0.1, 0.8, 0.3, 0.6, 0.1, 0.6]
    portfolio.errors = {"gp": gp, "ensemble": ensemble}
    assert np.mean(gp) > np.mean(ensemble)
    assert portfolio.leader() == "gp"
    # the first version's rule (margin 0) follows the means, noise and all
    portfolio.margin = 0.0
    assert portfolio.leader() == "ensemble"
    # a lead that holds trial after trial is clear whatever the scale of the errors
    portfolio.margin = 1.0
    portfolio.errors = {"gp": [e + 0.05 for e in ensemble], "ensemble": ensemble}
    assert portfolio.leader() == "ensemble"
    # one scored trial (window 2): no spread to measure, the lead is its sign
    single = PortfolioBO(SPACE, seed=7, window=2, patience=None, **SMALL)
    single.errors = {"gp": [0.4], "ensemble": [0.3]}
    assert single.leader() == "ensemble"


def stalled_leaders(portfolio: PortfolioBO) -> list[tuple[int, str]]:
    """Who leads at each of eight tells of a run whose best rose at its second trial, then at its ninth."""
    for reward in [-1.0, -0.5]:
        portfolio.tell(np.array([0.5, 0.5]), reward)
    leaders = []
    for reward in [-0.7, -0.9, -0.6, -0.8, -0.9, -0.6, -0.4, -0.5]:
        leaders.append((portfolio.trials_since_improvement(), portfolio.leader()))
        portfolio.tell(np.array([0.5, 0.5]), reward)
    return leaders


def test_without_an_explorer_a_stalled_run_gives_the_gp_every_other_ask_until_a_new_best():
    portfolio = PortfolioBO(SPACE, seed=8, window=4, patience=3, explore_when_stalled=None, **SMALL)
    portfolio.errors = {"gp": [1.0] * 4, "ensemble": [0.1] * 4}  # the ensemble is clearly closer
    assert stalled_leaders(portfolio) == [
        (0, "ensemble"),
        (1, "ensemble"),
        (2, "ensemble"),
        (3, "gp"),  # three trials without a new best
        (4, "ensemble"),
        (5, "gp"),
        (6, "ensemble"),
        (0, "ensemble"),  # -0.4 was a new best
    ]
    # the stall decides who proposes, not whose answer it is
    assert portfolio.more_accurate() == "ensemble"
    # the GP's own lead is not affected by a stall
    portfolio = PortfolioBO(SPACE, seed=8, window=4, patience=3, explore_when_stalled=None, **SMALL)
    portfolio.errors = {"gp": [0.1] * 4, "ensemble": [1.0] * 4}
    assert {leader for _, leader in stalled_leaders(portfolio)} == {"gp"}


@pytest.mark.parametrize("explorer", ["random", "thompson"])
def test_an_exploring_stall_gives_its_asks_by_turns_to_the_gp_the_leader_and_the_explorer(explorer):
    portfolio = PortfolioBO(SPACE, seed=8, window=4, patience=3, explore_when_stalled=explorer, **SMALL)
    portfolio.errors = {"gp": [1.0] * 4, "ensemble": [0.1] * 4}  # the ensemble is clearly closer
    assert [leader for _, leader in stalled_leaders(portfolio)] == [
        "ensemble",
        "ensemble",
        "ensemble",
        "gp",  # three trials without a new best
        "ensemble",
        explorer,
        "gp",
        "ensemble",  # -0.4 was a new best
    ]
    # a stall while the GP leads: the GP, the GP, the explorer
    portfolio = PortfolioBO(SPACE, seed=8, window=4, patience=3, explore_when_stalled=explorer, **SMALL)
    portfolio.errors = {"gp": [0.1] * 4, "ensemble": [1.0] * 4}
    assert [leader for _, leader in stalled_leaders(portfolio)][3:7] == ["gp", "gp", explorer, "gp"]


def stalled_portfolio(explorer: str, seed: int) -> PortfolioBO:
    """A portfolio past its Sobol start whose next ask is its stall's exploring one."""
    portfolio = PortfolioBO(SPACE, seed=seed, window=4, patience=1, explore_when_stalled=explorer, **SMALL)
    run(portfolio, 2 * SPACE.dim)
    for _ in range(3):  # trials without a new best, until the stall's turn to explore
        if portfolio.leader() == explorer:
            break
        portfolio.tell(np.array([0.9, 0.1]), -10.0)
    assert portfolio.leader() == explorer
    return portfolio


def test_a_random_design_of_a_stall_is_feasible_scores_nothing_and_counts_as_an_ask_of_both_members():
    portfolio = stalled_portfolio("random", seed=11)
    refused = []
    for member in portfolio.members.values():
        member._propose = lambda rng, name=member.name: refused.append(name)  # type: ignore[method-assign]
        member._fit = lambda rng, name=member.name: refused.append(name)  # type: ignore[method-assign]
    z = portfolio.ask()
    assert refused == []  # neither member proposed nor fitted
    assert portfolio.last_ask_info["member"] == "random"
    assert "predicted" not in portfolio.last_ask_info
    assert SPACE.is_feasible(z)
    assert [m.asks_since_tell for m in portfolio.members.values()] == [1, 1]
    errors = {name: list(e) for name, e in portfolio.errors.items()}
    portfolio.tell(z, bowl(z))
    assert portfolio.errors == errors


def test_a_thompson_design_of_a_stall_is_the_gps_both_members_predict_it_and_are_scored():
    portfolio = stalled_portfolio("thompson", seed=12)
    proposed = []
    for member in portfolio.members.values():
        member._propose = lambda rng, name=member.name: proposed.append(name)  # type: ignore[method-assign]
    z = portfolio.ask()
    assert proposed == []  # both members only fitted
    assert portfolio.last_ask_info["member"] == "thompson"
    gp = portfolio.members["gp"]
    assert portfolio.last_ask_info["predicted"]["gp"] == pytest.approx(
        float(gp.predict_reward(z.reshape(1, -1))[0])
    )
    # the design is the GP's draw from this ask's stream: the same stream draws it again
    assert gp.thompson_design(np.random.default_rng([12, portfolio.n_observations, 0])).tolist() == z.tolist()
    scored = len(portfolio.errors["gp"])
    portfolio.tell(z, bowl(z))
    assert len(portfolio.errors["gp"]) == len(portfolio.errors["ensemble"]) == scored + 1


@pytest.mark.parametrize(
    "options",
    [{"margin": -1.0}, {"margin": float("nan")}, {"patience": 0}, {"explore_when_stalled": "sobol"}],
)
def test_bad_switching_options_are_refused_naming_the_option(options):
    with pytest.raises(ValueError, match=f"portfolio: {next(iter(options))}"):
        PortfolioBO(SPACE, seed=0, **options, **SMALL)


@pytest.mark.parametrize(
    ("patience", "explorer"),
    [(10, None), (1, "random"), (1, "thompson")],
    ids=["no stall", "random", "thompson"],
)
def test_a_portfolio_given_back_its_asks_info_scores_and_asks_as_the_one_that_never_stopped(
    patience, explorer
):
    options = {"window": 4, "patience": patience, "explore_when_stalled": explorer, **SMALL}
    live = PortfolioBO(SPACE, seed=9, **options)
    history = []
    for _ in range(11):
        z = live.ask()
        reward = round(bowl(z), 1)  # a coarse reward: the best soon stops rising, a stall with patience 1
        history.append((z, dict(live.last_ask_info), reward))
        live.tell(z, reward)
    members = [info["member"] for _, info, _ in history]
    assert len(live.errors["gp"]) == 11 - 2 * SPACE.dim - members.count("random")
    assert (explorer in members) == (explorer is not None)
    rebuilt = PortfolioBO(SPACE, seed=9, **options)
    for z, info, reward in history:
        rebuilt.recall_ask(z, info)
        rebuilt.tell(z, reward)
    assert rebuilt.errors == live.errors
    assert rebuilt.ask().tolist() == live.ask().tolist()
    # told without its asks' info (how a resume was before), nothing is scored
    forgetful = PortfolioBO(SPACE, seed=9, **options)
    for z, _, reward in history:
        forgetful.tell(z, reward)
    assert forgetful.errors == {"gp": [], "ensemble": []}


def test_a_told_design_other_than_the_one_asked_scores_no_prediction():
    portfolio = PortfolioBO(SPACE, seed=10, **SMALL)
    run(portfolio, 2 * SPACE.dim)
    z = portfolio.ask()
    other = np.array([0.9, 0.9])  # another cell's trial, told before this cell's own
    portfolio.tell(other, bowl(other))
    assert portfolio.errors == {"gp": [], "ensemble": []}
    portfolio.tell(z, bowl(z))
    assert len(portfolio.errors["gp"]) == len(portfolio.errors["ensemble"]) == 1


def test_a_resumed_portfolio_run_rebuilds_its_prediction_errors_from_the_trial_store(tmp_path):
    from cell.runtime.optimizer_catch_up import rebuild_optimizer
    from cell.runtime.session import execute, plan_run
    from optimizer.spaces import get_space
    from optimizer.stores.sqlite import TrialStore

    options = {"window": 4, **SMALL}
    run_ = plan_run(
        "airplane", trials=12, seed=3, optimizer="portfolio", space="airplane3", run_dir=tmp_path / "r"
    )
    run_.update(optimizer_options=options)
    assert execute(run_).state == "completed"
    store = TrialStore(run_.store_file)
    completed = store.trials("completed")
    space = get_space("airplane3")
    n_initial = 2 * space.dim
    # every ask after the Sobol start recorded both members' predictions with the trial
    scored = [r for r in completed if "predicted" in r.proposal]
    assert [r.trial for r in scored] == [r.trial for r in completed[n_initial:]]
    rebuilt = rebuild_optimizer("portfolio", space, 3, store, run_.read()["optimizer_options"])
    expected = {
        name: [abs(r.proposal["predicted"][name] - r.reward) for r in scored] for name in ("gp", "ensemble")
    }
    assert rebuilt.errors == expected
    # and a portfolio told the first k trials with their asks' info asks trial k + 1's design
    for k in (n_initial + 2, len(completed) - 1):
        opt = make_optimizer("portfolio", space, seed=3, **options)
        for record in completed[:k]:
            design = np.asarray(space.from_mapping(record.design))
            opt.recall_ask(design, record.proposal)
            opt.tell(design, float(record.reward))
        assert space.as_dict(opt.ask()) == pytest.approx(completed[k].design, abs=1e-9)
    store.close()
