"""Third-party plugin distributions written and installed by the tests."""

import textwrap
from pathlib import Path


def make_distribution(root: Path, dist: str, module: str, source: str, version: str = "1.2.3") -> Path:
    """Write a minimal pyproject-based distribution with an entry point in group wvn_plugins."""
    project = root / "src" / dist
    (project / module).mkdir(parents=True)
    (project / module / "__init__.py").write_text(textwrap.dedent(source))
    (project / "pyproject.toml").write_text(textwrap.dedent(f'''
        [build-system]
        requires = ["setuptools>=61"]
        build-backend = "setuptools.build_meta"

        [project]
        name = "{dist}"
        version = "{version}"

        [project.entry-points.wvn_plugins]
        {module} = "{module}"

        [tool.setuptools]
        packages = ["{module}"]
    '''))
    return project
