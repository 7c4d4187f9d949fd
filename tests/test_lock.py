"""constraints.txt is the lock file: the suite runs on exactly the versions it pins."""

import importlib.metadata as md
import pathlib
import re
import tomllib

from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _pins() -> dict[str, Version]:
    pins = {}
    for line in (ROOT / "constraints.txt").read_text().splitlines():
        line = line.split("#")[0].strip()
        if line:
            m = re.fullmatch(r"([A-Za-z0-9_.\-]+)==([^\s;]+)", line)
            assert m, f"constraints.txt: expected NAME==VERSION, got {line!r}"
            pins[canonicalize_name(m[1])] = Version(m[2])
    return pins


def test_every_dependency_is_pinned():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    deps = project["dependencies"] + [d for ds in project["optional-dependencies"].values() for d in ds]
    pins = _pins()
    missing = [d for d in deps if canonicalize_name(Requirement(d).name) not in pins]
    assert not missing, f"add these to constraints.txt (pip freeze of a green run): {missing}"
    off = [d for d in deps if pins[canonicalize_name(Requirement(d).name)] not in Requirement(d).specifier]
    assert not off, f"constraints.txt pins versions pyproject.toml does not allow: {off}"


def test_installed_versions_are_the_locked_ones():
    wrong = []
    for name, pinned in _pins().items():
        try:
            have = Version(md.version(name))
        except md.PackageNotFoundError:
            continue  # e.g. a platform-only package
        if Version(have.public) != pinned:  # torch 2.13.0+cpu is 2.13.0
            wrong.append(f"{name} {have} (locked {pinned})")
    assert not wrong, ("installed versions differ from constraints.txt; reinstall with "
                       f"`pip install -c constraints.txt -e '.[test]'`: {wrong}")
