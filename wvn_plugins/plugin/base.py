"""The base of every plugin: `Params`, `Context`, `Plugin`; without torch at import, so that the
navigation slots (numpy only) load without it.
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, ClassVar

from pydantic import BaseModel, ConfigDict

if TYPE_CHECKING:
    import torch


def _cpu() -> torch.device:
    import torch

    return torch.device("cpu")


class Params(BaseModel):
    """Base of a plugin's declared parameters: strict types; unknown keys, NaN and inf rejected."""

    model_config = ConfigDict(strict=True, extra="forbid", frozen=True, allow_inf_nan=False)


@dataclass(frozen=True)
class Context:
    """What the runtime hands every plugin it builds."""

    device: torch.device = field(default_factory=_cpu)
    seed: int = 0
    origin: str = ""  # the distribution it came from, as error messages name it; "" when built by hand


_Params = Params  # inside Plugin the class attribute `Params` hides the base model's name


class Plugin:
    """Base of every plugin class."""

    name: ClassVar[str]
    Params: ClassVar[type[Params]] = Params

    def __init__(self, params: _Params | None = None, context: Context | None = None):
        self.params = params if params is not None else type(self).Params()
        self.context = context if context is not None else Context()

    def state_dict(self) -> dict:
        """State that must survive a checkpoint (filter state, random generators); plain data and tensors."""
        return {}

    def load_state_dict(self, state: dict) -> None:
        pass

    @classmethod
    def summary(cls) -> str:
        """The first line of the class docstring: shown by ``wvn plugins``."""
        doc = inspect.getdoc(cls) or ""
        return doc.strip().splitlines()[0] if doc.strip() else ""
