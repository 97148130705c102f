#!/usr/bin/env python3
"""Write ``requirements.lock``: every package that ``jaxnav[dev]`` needs, pinned ``==`` at the
version installed in this Python environment.

    python3 tools/lock.py              # the lock of the environment as installed now
    python3 tools/lock.py --upgrade    # first upgrade it to the newest pyproject.toml allows

The set is the dependency closure of pyproject.toml's ``dependencies`` and its ``dev`` extra,
walked through the installed packages' metadata (``importlib.metadata``): each requirement with
its environment markers and requested extras, so packages installed here for other reasons are
left out, and so is jaxnav itself (installed editable, from the working tree). A requirement
that the installed environment does not satisfy stops the script with an error instead of
writing a lock that would not install. ``--check`` writes nothing and exits 1 when the committed
lock differs from the one this environment gives.
"""

from __future__ import annotations

import argparse
import importlib.metadata as md
import os
import subprocess
import sys
import tomllib

from packaging.markers import default_environment
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
LOCK = os.path.join(ROOT, "requirements.lock")
HEADER = """\
# Every package jaxnav[dev] needs, pinned at the versions it is tested with: the dependency
# closure of pyproject.toml's dependencies and its dev extra (jaxnav itself excluded).
# Install: python3 -m pip install -r requirements.lock -e '.[dev]'
# Written by python3 tools/lock.py (see docs/development.md); do not edit by hand.
"""


def direct_requirements(pyproject: str = os.path.join(ROOT, "pyproject.toml")) -> list[Requirement]:
    """pyproject.toml's ``dependencies`` and ``optional-dependencies.dev``."""
    with open(pyproject, "rb") as f:
        project = tomllib.load(f)["project"]
    return [Requirement(s) for s in project["dependencies"] + project["optional-dependencies"]["dev"]]


def _applies(req: Requirement, extras: frozenset[str]) -> bool:
    if req.marker is None:
        return True
    env = default_environment()
    return any(req.marker.evaluate({**env, "extra": e}) for e in (extras | {""}))


def closure(roots: list[Requirement]) -> dict[str, md.Distribution]:
    """Canonical name -> installed distribution for every package the requirements reach."""
    found: dict[str, md.Distribution] = {}
    seen: set[tuple[str, frozenset[str]]] = set()
    todo = [(r, frozenset()) for r in roots]
    problems = []
    while todo:
        req, parent_extras = todo.pop()
        if not _applies(req, parent_extras):
            continue
        name, extras = canonicalize_name(req.name), frozenset(req.extras)
        try:
            dist = found.get(name) or md.distribution(req.name)
        except md.PackageNotFoundError:
            problems.append(f"{req} is not installed")
            continue
        if not req.specifier.contains(dist.version, prereleases=True):
            problems.append(f"{req} is not satisfied by the installed {dist.version}")
        found[name] = dist
        if (name, extras) in seen:
            continue
        seen.add((name, extras))
        todo += [(Requirement(s), extras) for s in (dist.requires or [])]
    if problems:
        raise SystemExit("the environment does not satisfy jaxnav[dev]:\n  " + "\n  ".join(sorted(set(problems))))
    found.pop("jaxnav", None)
    return found


def lock_text() -> str:
    dists = closure(direct_requirements())
    lines = [f"{d.metadata['Name']}=={d.version}" for _, d in sorted(dists.items())]
    return HEADER + "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--upgrade", action="store_true",
                    help="first run pip install --upgrade --upgrade-strategy eager -e '.[dev]'")
    ap.add_argument("--check", action="store_true", help="write nothing; exit 1 if the lock differs")
    args = ap.parse_args(argv)
    if args.upgrade:
        subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--upgrade", "--upgrade-strategy", "eager",
                        "-e", f"{ROOT}[dev]"], check=True)
    text = lock_text()
    if args.check:
        old = open(LOCK).read() if os.path.exists(LOCK) else ""
        if old != text:
            print("requirements.lock differs from this environment's; run python3 tools/lock.py", file=sys.stderr)
            return 1
        return 0
    with open(LOCK, "w") as f:
        f.write(text)
    print(f"wrote {os.path.relpath(LOCK)}: {text.count(chr(10)) - HEADER.count(chr(10))} packages")
    return 0


if __name__ == "__main__":
    sys.exit(main())
