"""``paperbot bench --ray``: the bench's runs as Ray tasks give the process pool's records, run for run."""

from __future__ import annotations

import json

import pytest

from cell.runtime.bench import bench

pytestmark = pytest.mark.slow(seconds=100)

ray = pytest.importorskip("ray", reason="Ray arrives with EvoTorch (the baselines extra)")

TIMING = {"think_s"}  # wall-clock figures: the only fields that may differ between two executions


def records(out_dir) -> dict[tuple, dict]:
    lines = (out_dir / "runs.jsonl").read_text().splitlines()
    found = {}
    for line in lines:
        record = json.loads(line)
        found[(record["optimizer"], record["space"], record["seed"])] = {
            k: v for k, v in record.items() if k not in TIMING
        }
    return found


def test_ray_tasks_give_the_pools_records_and_resume_the_same_way(tmp_path):
    runs = (["random", "ensemble"], ["airplane3"], [0, 1], 8)  # ensemble fits twice after its 6 Sobol points
    pool, on_ray = tmp_path / "pool", tmp_path / "ray"
    bench(*runs, 2, pool, "test")
    # a Ray bench that finds half of its runs already done runs only the others
    on_ray.mkdir()
    first = (pool / "runs.jsonl").read_text().splitlines()
    kept = [line for line in first if json.loads(line)["optimizer"] == "random"]
    (on_ray / "runs.jsonl").write_text("\n".join(kept) + "\n")
    ran = []
    bench(
        *runs,
        2,
        on_ray,
        "test",
        on_done=lambda record, done, total: ran.append(record["optimizer"]),
        ray_address="local",
    )
    assert ran == ["ensemble", "ensemble"]
    assert records(on_ray) == records(pool)  # every design, reward and answer identical
    assert {p.name for p in on_ray.iterdir()} == {p.name for p in pool.iterdir()}
    assert not ray.is_initialized()  # the Ray this bench started is shut down
