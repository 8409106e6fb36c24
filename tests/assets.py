"""Real robot data from the Wild Visual Navigation authors (MIT; see data/wvn_assets/SOURCE.md)."""

from pathlib import Path

ASSETS = Path(__file__).resolve().parent / "data" / "wvn_assets"
