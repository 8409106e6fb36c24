"""The names of the plugin slots, in the order a config and `wvn plugins` list them: the four of the
learning pipeline, then the three of the closed loop (docs/navigation.md).

Apart from `interfaces` (which pairs each with its base class) so that what reads only
configs and presets.yaml (`wvn presets`) does not import torch.
"""

LEARNING_SLOTS: tuple[str, ...] = ("backbone", "subsampler", "score", "inference")
NAVIGATION_SLOTS: tuple[str, ...] = ("mapper", "planner", "follower")
SLOT_NAMES: tuple[str, ...] = LEARNING_SLOTS + NAVIGATION_SLOTS
