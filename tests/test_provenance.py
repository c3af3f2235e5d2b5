"""The commit a process names is read once, when it starts."""

import subprocess

from hairjax import provenance


def test_the_commit_is_read_at_import_and_not_again(monkeypatch):
    first = provenance.git_commit()
    assert first == "unknown" or len(first.removesuffix("+dirty")) == 12

    def no_git(*a, **k):
        raise AssertionError("git read again")

    monkeypatch.setattr(subprocess, "run", no_git)
    assert provenance.git_commit() == first


def test_outside_a_checkout_the_commit_is_unknown(monkeypatch):
    def missing(*a, **k):
        raise FileNotFoundError("git")

    monkeypatch.setattr(subprocess, "run", missing)
    assert provenance._read_commit() == "unknown"
