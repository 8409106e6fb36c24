"""Helpers shared by the tests: scenes and recordings they write, the authors' assets, plugin distributions."""
