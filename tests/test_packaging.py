"""What installs where: pyproject.toml gives ranges (a vendor or Jetson build of torch installs), and
requirements.lock, which `make setup` and so CI install with (`pip install -c requirements.lock`), pins
every package exactly, inside those ranges."""

import tomllib
from importlib.metadata import version
from pathlib import Path

from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

ROOT = Path(__file__).parents[1]


def requirements() -> list[Requirement]:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    extras = [r for group in project["optional-dependencies"].values() for r in group]
    return [Requirement(r) for r in [*project["dependencies"], *extras]]


def lock() -> dict[str, str]:
    pins = {}
    for n, line in enumerate((ROOT / "requirements.lock").read_text().splitlines(), 1):
        if line.strip() and not line.startswith("#"):
            name, sep, pinned = line.partition("==")
            assert sep and pinned.strip(), f"requirements.lock:{n}: {line!r} is not NAME==VERSION"
            pins[canonicalize_name(name)] = pinned.strip()
    return pins


def test_pyproject_gives_ranges_not_pins():
    pinned = [str(r) for r in requirements() if any(s.operator in ("==", "===") for s in r.specifier)]
    assert not pinned, f"pyproject.toml pins {pinned}; give a range there and the exact version in requirements.lock"
    torch = next(r for r in requirements() if r.name == "torch")
    for build in ("2.14.1", "2.14.1+cu130", "2.9.0+l4t", "2.6.0"):  # this lock's, a CUDA wheel's, vendor builds
        assert torch.specifier.contains(Version(build)), f"{torch} refuses torch {build}"
    assert not torch.specifier.contains(Version("3.0.0"))


def test_the_lock_pins_every_dependency_inside_its_range_and_is_what_is_installed():
    pins = lock()
    assert pins["torch"] == "2.14.1" and pins["torchvision"] == "0.29.1"
    for req in requirements():
        name = canonicalize_name(req.name)
        assert name in pins, f"{req.name} is a dependency in pyproject.toml but requirements.lock does not pin it"
        assert req.specifier.contains(Version(pins[name]), prereleases=True), \
            f"requirements.lock pins {req.name}=={pins[name]}, outside pyproject.toml's {req.specifier}"
        assert version(req.name) == pins[name], \
            f"{req.name} {version(req.name)} is installed, requirements.lock says {pins[name]}: run make setup"
