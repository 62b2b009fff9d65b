"""What regenerates a run: the code's git commit (and whether its tree was dirty) and the versions
of the packages that decide the numbers, as MLflow tags.

- ``mlflow.source.git.commit``: MLflow's own tag (its UI shows it on the run page); the commit of
  the checkout the code runs from (``ray job submit --working-dir .`` uploads ``.git`` with it),
  else :data:`COMMIT_ENV` if set (for an installed package or a Docker image), else ``unknown``.
- ``git.dirty``: ``true`` if tracked files differ from the commit (untracked files, such as the
  MLflow store or checkpoints, do not count), else ``false``; ``unknown`` without a checkout.
- ``version.<package>`` for :data:`PACKAGES`, and ``version.python``.

The spec file's text is logged as an artifact by the training itself (``spec/``).
"""

from __future__ import annotations

import importlib.metadata
import os
import platform
import subprocess
from pathlib import Path

#: the packages whose versions change the numbers
PACKAGES = ("ray", "torch", "highway-env", "mpe2", "pettingzoo", "mlflow", "numpy", "numba", "stlmarl")
#: a commit given by the submitter, for a job whose working directory is not a checkout
COMMIT_ENV = "STLMARL_GIT_COMMIT"
UNKNOWN = "unknown"
ROOT = Path(__file__).resolve().parents[2]


def _git(root: Path, *args: str) -> str | None:
    try:
        result = subprocess.run(
            ["git", "-C", str(root), *args], capture_output=True, text=True, timeout=30, check=False
        )
    except (OSError, subprocess.TimeoutExpired):
        return None
    return result.stdout if result.returncode == 0 else None


def git_state(root: str | Path = ROOT) -> tuple[str, str]:
    """``(commit, dirty)`` of the checkout at ``root``: a 40-digit sha and ``true``/``false``,
    else :data:`COMMIT_ENV` (or ``unknown``) and ``unknown``."""
    root = Path(root)
    inside = _git(root, "rev-parse", "--show-toplevel")
    if inside is None or Path(inside.strip()).resolve() != root.resolve():
        return os.environ.get(COMMIT_ENV) or UNKNOWN, UNKNOWN
    commit = (_git(root, "rev-parse", "HEAD") or UNKNOWN).strip()
    status = _git(root, "status", "--porcelain", "--untracked-files=no")
    dirty = UNKNOWN if status is None else str(bool(status.strip())).lower()
    return commit, dirty


def package_versions() -> dict[str, str]:
    """``version.<name>`` for :data:`PACKAGES` (``not installed`` where one is missing), and Python's."""
    versions = {"version.python": platform.python_version()}
    for name in PACKAGES:
        try:
            versions[f"version.{name}"] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            versions[f"version.{name}"] = "not installed"
    return versions


def provenance_tags(root: str | Path = ROOT) -> dict[str, str]:
    """The tags of this module's docstring, for a run started from the code at ``root``."""
    commit, dirty = git_state(root)
    return {"mlflow.source.git.commit": commit, "git.dirty": dirty, **package_versions()}
