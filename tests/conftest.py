"""Shared fixtures. Importing wvn_plugins first sets its thread policy before torch loads."""

import wvn_plugins  # noqa: F401  (sets OMP_WAIT_POLICY before torch is imported)
