"""Helpers shared by the benchmark scripts: package versions, the git commit and the usable CPU count, for the
machine record each script writes into its JSON, and writing that JSON."""

from __future__ import annotations

import datetime
import importlib.metadata
import json
import os
import subprocess
from pathlib import Path

HERE = Path(__file__).resolve().parent


def package_version(name: str) -> str | None:
    """The installed version of distribution ``name``, or None."""
    try:
        return importlib.metadata.version(name)
    except importlib.metadata.PackageNotFoundError:
        return None


def git_commit() -> str | None:
    """The repository's HEAD commit, or None outside a git checkout."""
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, cwd=HERE,
                              check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None


def usable_cpu_count() -> int | None:
    """CPUs this process may run on (its affinity mask), or None where the OS does not say."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return None


def write_results(path, payload: dict) -> None:
    """Write ``payload`` with the UTC time of writing as ``date`` to the JSON file ``path`` (folders created)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    out = {"date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"), **payload}
    path.write_text(json.dumps(out, indent=1) + "\n")
    print(f"wrote {path}")
