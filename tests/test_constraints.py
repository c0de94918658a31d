"""`.ci/constraints.txt` pins every dependency that `.ci/setup.sh` installs, so a fresh clone gets the libraries
behind `dvc.lock` (pyarrow 26 -> 27 alone changed every parquet file's bytes, and so every hash after `scenes`)."""

from __future__ import annotations

import tomllib
from importlib import metadata
from pathlib import Path

from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

ROOT = Path(__file__).resolve().parents[1]


def _pins() -> dict[str, str]:
    pins: dict[str, str] = {}
    for raw in (ROOT / ".ci/constraints.txt").read_text().splitlines():
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        name, sep, version = line.partition("==")
        assert sep and version, f"constraints.txt: {raw!r} is not an exact pin (name==version)"
        key = canonicalize_name(name.split("[")[0])
        assert key not in pins, f"constraints.txt pins {name} twice"
        pins[key] = version
    return pins


def _requirements() -> list[Requirement]:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    reqs = list(project["dependencies"])
    for extra in ("dev",):
        reqs += project["optional-dependencies"][extra]
    return [Requirement(r) for r in reqs]


def test_every_dependency_is_pinned_within_its_range() -> None:
    pins = _pins()
    for req in _requirements():
        key = canonicalize_name(req.name)
        assert key in pins, f"{req.name} (pyproject.toml) has no pin in .ci/constraints.txt"
        assert req.specifier.contains(Version(pins[key]), prereleases=True), (
            f"{req.name}=={pins[key]} in .ci/constraints.txt is outside pyproject.toml's {req.specifier}")


def test_installed_libraries_are_the_pinned_ones() -> None:
    """The environment running the tests is the one `.ci/setup.sh` makes (re-run it after the pins change)."""
    pins = _pins()
    wrong = []
    for req in _requirements():
        key = canonicalize_name(req.name)
        installed = metadata.version(req.name)
        if Version(installed) != Version(pins[key]):
            wrong.append(f"{req.name} {installed} (pinned {pins[key]})")
    assert not wrong, "not the pinned versions; run bash .ci/setup.sh: " + ", ".join(wrong)
