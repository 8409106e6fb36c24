"""Reading foreign weight files (DINO, timm, STEGO) without ever running code from them.

``.safetensors`` files hold tensors only. Pickle-based files (``.pth``, ``.pt``,
``.ckpt``, ``.bin``) are read with torch's weights-only unpickler. PyTorch Lightning
checkpoints (STEGO's ``.ckpt``) also pickle non-tensor objects, such as the training
config (an OmegaConf ``DictConfig``): every class or function such a file names beyond
torch's allowlist is bound to an inert stand-in that only records what it was given,
so the tensors load and nothing in the file is imported or called. torch refuses
names from ``os``, ``sys``, ``posix`` and ``nt`` outright; such a file is rejected.
"""

from __future__ import annotations

import pickle
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

from ..core.errors import CheckpointError

BLOCKED_MODULES = {"os", "sys", "posix", "nt"}  # torch's weights-only unpickler refuses these


class Inert:
    """Stands in for a class or function named in a checkpoint's pickle; it runs nothing."""

    stands_for = "?"

    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs

    def __setstate__(self, state):
        self.state = state

    def __repr__(self) -> str:
        return f"<inert stand-in for {self.stands_for}>"


def load_weights(path: str | Path) -> Any:
    """The tensors and plain data in `path`; raises CheckpointError when it cannot be read safely."""
    path = Path(path)
    if path.suffix == ".safetensors":
        from safetensors import SafetensorError
        from safetensors.torch import load_file

        try:
            return load_file(path)
        except (SafetensorError, OSError) as exc:
            raise CheckpointError(f"weights file '{path}' is not a readable safetensors file: {exc}") from None
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError:
        pass  # names objects beyond torch's allowlist: retry with inert stand-ins
    except (RuntimeError, EOFError, OSError, ValueError, zipfile.BadZipFile) as exc:
        raise _corrupt(path, exc) from None
    try:
        names = torch.serialization.get_unsafe_globals_in_checkpoint(path)
    except (RuntimeError, OSError, ValueError, zipfile.BadZipFile) as exc:
        raise _corrupt(path, exc) from None
    blocked = [name for name in names if name.split(".")[0] in BLOCKED_MODULES]
    if blocked:
        raise CheckpointError(
            f"weights file '{path}' is not loaded: its pickle names {', '.join(blocked)}, "
            "which could run code; a weights file holds tensors and plain data only"
        )
    stand_ins: list[Callable[..., Any] | tuple[Callable[..., Any], str]] = [
        (type(name, (Inert,), {"stands_for": name}), name) for name in names]
    try:
        with torch.serialization.safe_globals(stand_ins):
            return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        raise CheckpointError(f"weights file '{path}' is not loaded: {_cause(exc)}") from None
    except (RuntimeError, EOFError, OSError, ValueError, zipfile.BadZipFile) as exc:
        raise _corrupt(path, exc) from None


def _cause(exc: BaseException) -> str:
    """The specific sentence of torch's unpickling error, without its generic advice."""
    parts = [p.strip() for p in str(exc).split("\n\n") if p.strip()]
    specific = [p for p in parts if not p.startswith(("Weights only load failed", "Check the documentation"))]
    return (specific or parts or [type(exc).__name__])[0]


def _corrupt(path: Path, exc: BaseException) -> CheckpointError:
    first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    return CheckpointError(
        f"weights file '{path}' is corrupt or not a PyTorch/safetensors weights file: {first}"
    )
