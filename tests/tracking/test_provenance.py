"""Provenance tags: the git state of a real checkout, package versions."""

from __future__ import annotations

import subprocess

import numpy as np
import pytest

from stlmarl.tracking import provenance
from stlmarl.tracking.provenance import COMMIT_ENV, git_state, package_versions, provenance_tags


def git(root, *args: str) -> str:
    return subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True, check=True).stdout.strip()


@pytest.fixture
def checkout(tmp_path):
    root = tmp_path / "repo"
    root.mkdir()
    git(root, "init", "-q")
    (root / "code.py").write_text("x = 1\n")
    git(root, "add", "code.py")
    git(root, "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "first")
    return root


def test_a_clean_checkout_gives_its_commit(checkout):
    assert git_state(checkout) == (git(checkout, "rev-parse", "HEAD"), "false")


def test_untracked_files_do_not_make_it_dirty_a_changed_tracked_file_does(checkout):
    (checkout / "mlflow.db").write_text("a store")
    assert git_state(checkout)[1] == "false"
    (checkout / "code.py").write_text("x = 2\n")
    assert git_state(checkout)[1] == "true"


def test_without_a_checkout_the_commit_is_unknown_or_the_submitters(tmp_path, monkeypatch):
    monkeypatch.delenv(COMMIT_ENV, raising=False)
    assert git_state(tmp_path) == ("unknown", "unknown")
    monkeypatch.setenv(COMMIT_ENV, "abc123")
    assert git_state(tmp_path) == ("abc123", "unknown")


def test_a_folder_inside_another_checkout_is_not_that_checkout(checkout):
    inner = checkout / "inner"
    inner.mkdir()
    assert git_state(inner)[0] != git(checkout, "rev-parse", "HEAD")


def test_versions_of_the_packages_that_decide_the_numbers(monkeypatch):
    versions = package_versions()
    assert versions["version.numpy"] == np.__version__
    assert {f"version.{p}" for p in ("ray", "torch", "highway-env", "mpe2", "mlflow")} <= set(versions)
    monkeypatch.setattr(provenance, "PACKAGES", ("no-such-package-xyz",))
    assert package_versions()["version.no-such-package-xyz"] == "not installed"


def test_the_tags_of_this_repository():
    tags = provenance_tags()
    assert len(tags["mlflow.source.git.commit"]) == 40
    assert tags["git.dirty"] in {"true", "false"}
