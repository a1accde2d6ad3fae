"""A run's answer: the ensemble's model answer, the confirmation phase, and answer.json in status."""

from __future__ import annotations

import json

import numpy as np
import pytest

from cell.runtime.run_answer import ANSWER_FILE, describe_answer, format_answer, read_answer
from cell.runtime.session import PlanError, execute, plan_run
from cell.runtime.status import format_status, run_status
from optimizer import DesignSpace, make_optimizer
from optimizer.confirmation import ConfirmationPhase

LINE = DesignSpace.box(["x"], [0.0], [1.0])
FAST_ENSEMBLE = {
    "members": 4,
    "fit_steps": 150,
    "raw_samples": 64,
    "restarts": 4,
    "local_starts": 4,
    "design_steps": 10,
}


def bowl(x: float) -> float:
    return -((x - 0.3) ** 2)


def test_the_ensembles_answer_is_not_a_lucky_throw():
    opt = make_optimizer("ensemble", LINE, seed=0)
    assert opt.answer() is None
    rng = np.random.default_rng(0)
    for x in np.linspace(0.0, 1.0, 25):
        opt.tell(np.array([x]), bowl(x) + 0.01 * float(rng.standard_normal()))
    opt.tell(np.array([0.9]), 0.05)  # far from the optimum, one throw that caught a draft
    assert opt.best()[0][0] == 0.9
    design, expected = opt.answer()
    assert abs(design[0] - 0.3) < 0.05  # an observed design among those near the optimum
    assert np.any(np.all(opt.designs == design, axis=1))
    assert abs(expected - bowl(design[0])) < 0.02  # the fit's prediction there, in reward units
    again = opt.answer()
    assert np.array_equal(again[0], design) and again[1] == expected  # depends on the data only


def test_the_ensembles_answer_keeps_a_best_design_that_stands_clear():
    opt = make_optimizer("ensemble", LINE, seed=1, **FAST_ENSEMBLE)
    for x in np.linspace(0.0, 1.0, 9):  # noiseless and well apart: nothing to smooth away
        opt.tell(np.array([x]), 10.0 * bowl(x))
    assert np.array_equal(opt.answer()[0], opt.best()[0])


def test_the_ensembles_answer_before_its_initial_designs_is_the_best_observed():
    opt = make_optimizer("ensemble", LINE, seed=0)
    opt.tell(np.array([0.2]), 1.0)
    opt.tell(np.array([0.7]), 2.0)
    design, expected = opt.answer()  # n_initial = 2 d = 2: no model yet
    assert design.tolist() == [0.7] and expected == 2.0


def confirming(trials: int = 10, confirm: int = 4, seed: int = 3) -> ConfirmationPhase:
    return ConfirmationPhase(make_optimizer("random", LINE, seed=seed), trials=trials, confirm=confirm)


def test_the_last_trials_re_measure_the_candidates_in_turn():
    opt = confirming()
    searched = []
    for _ in range(6):
        z = opt.ask()
        searched.append(z.copy())
        opt.tell(z, bowl(z[0]))
        assert opt.last_ask_info.get("branch") != "confirmation"
    assert opt.confirming and len(opt.candidates) == 2  # ceil(4 / 2)
    ranked = sorted(searched, key=lambda z: -bowl(z[0]))
    assert [c[0] for c in opt.candidates] == [ranked[0][0], ranked[1][0]]  # the answer, then the next best
    asked = [opt.ask() for _ in range(1)]
    opt.tell(asked[0], bowl(asked[0][0]))
    for _ in range(3):
        z = opt.ask()
        asked.append(z)
        opt.tell(z, bowl(z[0]))
    assert [a[0] for a in asked] == [opt.candidates[k % 2][0] for k in range(4)]
    assert opt.last_ask_info == {"branch": "confirmation", "candidate": 1, "of": 2}


def test_the_confirmed_answer_is_the_best_mean_not_the_best_single_measurement():
    opt = confirming(trials=8, confirm=4)
    for _ in range(4):
        z = opt.ask()
        opt.tell(z, bowl(z[0]))
    lucky, steady = opt.candidates[0].copy(), opt.candidates[1].copy()
    # the first candidate measured low twice, the second high twice: its mean wins
    for z, reward in ((lucky, -1.0), (steady, 0.5), (lucky, -1.0), (steady, 0.5)):
        assert np.array_equal(opt.ask(), z)
        opt.tell(z, reward)
    design, mean = opt.answer()
    assert np.array_equal(design, steady)
    steady_rewards = opt.rewards[np.all(opt.designs == steady, axis=1)]
    assert mean == pytest.approx(steady_rewards.mean()) and len(steady_rewards) == 3
    assert opt.best()[1] == 0.5  # the paper's answer is still the best single trial


def test_a_failed_confirmation_moves_on_and_a_rebuilt_phase_asks_the_same():
    live = confirming(trials=8, confirm=4)
    told = []
    for _ in range(4):
        z = live.ask()
        live.tell(z, bowl(z[0]))
        told.append((z, bowl(z[0])))
    first = live.ask()  # this trial fails: never told
    second = live.ask()
    assert not np.array_equal(first, second)
    rebuilt = confirming(trials=8, confirm=4)
    for z, reward in told:
        rebuilt.tell(z, reward)
    rebuilt.skip_asks(1)  # what rebuild_optimizer does for the failed trial after the last completed one
    assert np.array_equal(rebuilt.ask(), second)
    # and the searching asks of a wrapped strategy are its own, unchanged by the wrapper
    plain = make_optimizer("random", LINE, seed=3)
    wrapped = confirming(trials=8, confirm=4)
    for _ in range(3):
        a, b = plain.ask(), wrapped.ask()
        assert np.array_equal(a, b)
        plain.tell(a, 0.0)
        wrapped.tell(b, 0.0)


def test_a_confirmation_that_leaves_no_search_is_refused():
    with pytest.raises(ValueError, match="leaves no trial to search with in a 5-trial run"):
        confirming(trials=5, confirm=5)
    with pytest.raises(ValueError, match="1 or more"):
        confirming(trials=5, confirm=0)
    with pytest.raises(
        PlanError, match="--confirm must be at least 1 and leave a trial to search with: 1 to 3"
    ):
        plan_run("airplane", trials=4, optimizer="random", confirm=4, run_dir="unused")


def test_describe_answer_names_its_rule():
    opt = make_optimizer("random", LINE, seed=0)
    assert describe_answer(opt, LINE, []) is None
    for x, r in ((0.1, 1.0), (0.5, 3.0)):
        opt.tell(np.array([x]), r)
    described = describe_answer(opt, LINE, [1, 2])
    assert described["rule"] == "best observed" and described["trial"] == 2
    assert described["design"] == {"x": 0.5} and described["best_observed"]["reward"] == 3.0
    assert "the best single trial" in format_answer(described)[1]


def test_a_run_with_a_confirmation_phase_answers_with_the_best_mean(tmp_path):
    run = plan_run(
        "airplane", trials=4, optimizer="random", seed=2, confirm=2, run_dir=tmp_path / "run", faults="0"
    )
    outcome = execute(run)
    assert outcome.state == "completed"
    answer = json.loads((run.path / ANSWER_FILE).read_text())
    assert answer["rule"] == "confirmed" and answer["after_trials"] == 4
    (measured,) = answer["measurements"]  # ceil(2 / 2) = 1 candidate, measured three times
    assert len(measured["rewards"]) == 3 and answer["design"] == measured["design"]
    assert answer["expected_reward"] == pytest.approx(np.mean(measured["rewards"]))
    status = run_status(run)
    assert status["answer"] == answer == read_answer(run.path)
    assert "by the best mean of repeated measurements" in format_status(status)
    assert run.read()["sessions"][-1]["answer"] == str(run.path / ANSWER_FILE)
