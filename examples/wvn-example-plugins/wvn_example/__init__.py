"""Example plugins for wvn-plugins (README.md): `grid` (subsampler), `slip` (score), a CSV log (observer)."""
