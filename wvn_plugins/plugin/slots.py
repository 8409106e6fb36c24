"""The names of the four plugin slots, in the order a config and `wvn plugins` list them.

Apart from `interfaces` (which pairs each with its base class) so that what reads only
configs and presets.yaml (`wvn presets`) does not import torch.
"""

SLOT_NAMES: tuple[str, ...] = ("backbone", "subsampler", "score", "inference")
