"""Real robot data from the Wild Visual Navigation authors (MIT; see tests/assets/wvn_assets/SOURCE.md)."""

from pathlib import Path

ASSETS = Path(__file__).resolve().parents[1] / "assets" / "wvn_assets"
