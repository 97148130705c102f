"""requirements.lock, the locked install: every direct dependency of pyproject.toml (the dev
extra included) is pinned there at a version its pin allows, and every line is one exact pin."""

import os
import re
import tomllib

from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PIN = re.compile(r"([A-Za-z0-9][A-Za-z0-9._-]*)==([^\s;#]+)")


def direct_requirements():
    with open(os.path.join(ROOT, "pyproject.toml"), "rb") as f:
        project = tomllib.load(f)["project"]
    return [Requirement(s) for s in project["dependencies"] + project["optional-dependencies"]["dev"]]


def lock_pins():
    """Canonical name -> version of every pin in requirements.lock; fails on any other line."""
    pins, bad = {}, []
    with open(os.path.join(ROOT, "requirements.lock")) as f:
        for line in f:
            line = line.strip()
            if not line or line.startswith("#"):
                continue
            m = PIN.fullmatch(line)
            if not m:
                bad.append(line)
                continue
            name = canonicalize_name(m.group(1))
            assert name not in pins, f"{name} pinned twice"
            pins[name] = Version(m.group(2))
    assert not bad, f"lines of requirements.lock that are not one name==version pin: {bad}"
    return pins


def test_every_direct_dependency_is_locked_at_a_version_its_pin_allows():
    pins = lock_pins()
    missing, outside = [], []
    for req in direct_requirements():
        name = canonicalize_name(req.name)
        if name not in pins:
            missing.append(str(req))
        elif not req.specifier.contains(pins[name], prereleases=True):
            outside.append(f"{req} but locked {pins[name]}")
    assert not missing, f"direct dependencies missing from requirements.lock: {missing}"
    assert not outside, f"locked versions outside pyproject.toml's pins: {outside}"


def test_the_lock_holds_exact_pins_and_not_jaxnav():
    pins = lock_pins()
    assert "jaxnav" not in pins                        # installed editable from the working tree
    assert len(pins) > len(direct_requirements())      # the transitive packages too
    assert "tfp-nightly" in pins                       # distrax's unpinned nightly dependency
    assert PIN.fullmatch("tfp-nightly==0.26.0.dev20261208") and not PIN.fullmatch("numpy>=2")
