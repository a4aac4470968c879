"""One fault schema: a scenario's reader faults, given in `faults` or in `reader.faults`, reach
the reader of `testbed run`, of the env and of `testbed reader-server` alike
(`scenarios.reader_faults`), and a scenario that gives them in both places is refused."""

from pathlib import Path

import numpy as np
import pytest

import scenarios
from sim.envs import ENV_SPECS, LAB_ID
from sim.envs.relock_env import RelockEnv

LOSS = 0.2
#: the same 20 % read loss, in either section of a scenario, as `--set` items
LOSSY = {
    "faults": ["faults.reads_lost_fraction=0.2"],
    "reader.faults": ["reader.faults.read_loss_prob=0.2"],
}


def _reads_total(scenario: str, steps: int = 8) -> int:
    env = RelockEnv(**{**ENV_SPECS[LAB_ID], "scenario": scenario,
                       "time_budget_s": float(steps)})
    env.reset(seed=3)
    info: dict = {}
    for _ in range(steps):
        _, _, term, trunc, info = env.step(np.array([1.0, 0.0], np.float32))
        if term or trunc:
            break
    return int(info["reads_total"])


@pytest.mark.parametrize("section", sorted(LOSSY))
def test_the_env_loses_reads_like_testbed_run(tmp_path: Path, section: str):
    """`--set reader.faults.read_loss_prob=0.2` (or `faults.reads_lost_fraction=0.2`) costs
    the env's reader about 20 % of its reads, as it does `testbed run`'s."""
    sc = scenarios.load_scenario("single_v", scenarios.parse_overrides(LOSSY[section]))
    lossy = tmp_path / "lossy.toml"
    lossy.write_text(scenarios.dump_toml(sc))
    clean_n, lossy_n = _reads_total("single_v"), _reads_total(str(lossy))
    assert clean_n > 300
    # the reads lost are independent draws (binomial, n ≈ clean_n): 5 sigma about 1 - LOSS
    sigma = np.sqrt(LOSS * (1 - LOSS) / clean_n)
    assert abs(lossy_n / clean_n - (1 - LOSS)) < 5 * sigma, (lossy_n, clean_n)
