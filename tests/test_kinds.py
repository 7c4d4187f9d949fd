"""Every config refuses a value of the wrong kind in the same words, and takes lists for tuples."""

import numpy as np
import pytest

from bottlefarm.common import kinds
from bottlefarm.mjx_env.task import TaskConfig
from bottlefarm.train.config import PPOConfig
from bottlefarm.train.sweep import SweepConfig, SweepConfigError


def test_mismatch_names_kind_type_and_value_with_hints():
    assert kinds.mismatch("a number", "abc") == "expected a number, got str 'abc'"
    assert kinds.mismatch("a number", "nan").endswith("(YAML read 'nan' as text: NaN and infinity are "
                                                      "spelled .nan and .inf)")
    assert kinds.mismatch("a whole number", 1e5) == "expected a whole number, got float 100000.0 (write 100000)"
    assert kinds.mismatch("a whole number", 2.5) == "expected a whole number, got float 2.5"


def test_kinds_take_numpy_scalars_and_refuse_bools():
    assert kinds.is_number(np.float32(0.5)) and kinds.is_whole(np.int64(3))
    assert not kinds.is_number(True) and not kinds.is_whole(False) and not kinds.is_whole(3.0)
    assert kinds.is_pair([0, 1.5]) and not kinds.is_pair((1, 2, 3)) and not kinds.is_pair([1, "2"])


@pytest.mark.parametrize("build, error, prefix", [
    (lambda v: TaskConfig(max_delta_rad=v), ValueError, "task config max_delta_rad: "),
    (lambda v: PPOConfig(learning_rate=v), TypeError, "PPOConfig.learning_rate: "),
    (lambda v: SweepConfig(total_timesteps=v), SweepConfigError, "sweep config key 'total_timesteps': "),
])
def test_each_config_words_a_wrong_kind_alike(build, error, prefix):
    with pytest.raises(error) as info:
        build("0.1")
    want = {"task": "a finite number", "PPOC": "a number", "swee": "a whole number"}[prefix[:4]]
    assert str(info.value) == prefix + kinds.mismatch(want, "0.1")


def test_python_lists_become_tuples():
    cfg = SweepConfig(n_runs=2, learning_rates=[1e-3, 2e-3], friction_ranges_nm=[[0.1, 0.2], [0.1, 0.5]],
                      ppo=PPOConfig(hidden_sizes=[32, 32]))
    assert cfg.learning_rates == (1e-3, 2e-3) and cfg.friction_ranges_nm == ((0.1, 0.2), (0.1, 0.5))
    assert cfg.ppo.hidden_sizes == (32, 32)
    hash(cfg.ppo)  # frozen and hashable, as jit's static arguments need
