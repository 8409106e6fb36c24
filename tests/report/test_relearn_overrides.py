"""benchmarks/relearn.py reads its --set values as the learning settings expect them."""

import pytest

from benchmarks.relearn import parse_overrides
from wvn_plugins.config import LearningConfig


def test_names_numbers_and_null_are_read_as_the_learning_settings_expect():
    # names that begin as JSON's true / false / null would (nearest, nonnegative) are names too
    items = ["learning.novelty=nearest", "learning.untraversed=nonnegative", "learning.threshold_rule=otsu", "learning.k_sigma=3",
             "learning.confidence_quantile=null", "learning.memory_replay=512"]
    overrides = parse_overrides(items)
    assert overrides == {"novelty": "nearest", "untraversed": "nonnegative", "threshold_rule": "otsu", "k_sigma": 3,
                         "confidence_quantile": None, "memory_replay": 512}
    settings = LearningConfig(**overrides)  # each value of the type its field takes
    assert (settings.novelty, settings.untraversed, settings.confidence_quantile) == ("nearest", "nonnegative", None)


@pytest.mark.parametrize("item", ["k_sigma=3", "learning.k_sigma=", "mission.spacing=base"])
def test_an_item_that_is_not_a_learning_setting_is_refused_by_name(item):
    with pytest.raises(ValueError, match=f"--set {item}: expected learning.KEY=VALUE"):
        parse_overrides([item])
