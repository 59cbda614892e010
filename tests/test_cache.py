"""fmu_src.cache: the one cache folder and the one way to build a shared library into it."""

from __future__ import annotations

import ctypes
from pathlib import Path

import pytest

from fmu_src import cache

ANSWER_C = "int answer(void) { return 42; }\n"


def write_answer(folder: Path) -> list[Path]:
    (folder / "answer.c").write_text(ANSWER_C)
    return [folder / "answer.c"]


def test_cache_root_follows_the_environment_variable(tmp_path, monkeypatch):
    monkeypatch.setenv(cache.ENVIRONMENT_VARIABLE, str(tmp_path / "here"))
    assert cache.cache_root() == tmp_path / "here" and (tmp_path / "here").is_dir()


def test_an_unwritable_cache_falls_back_once_with_a_note(tmp_path, monkeypatch, capsys):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    locked = blocker / "cache"   # cannot be made, even by root
    monkeypatch.setenv(cache.ENVIRONMENT_VARIABLE, str(locked))
    monkeypatch.setattr(cache, "fallback_cache_root", lambda: tmp_path / "fallback")
    monkeypatch.setattr(cache, "_FALLBACKS_SAID", set())
    assert cache.cache_root() == tmp_path / "fallback"
    assert cache.cache_root() == tmp_path / "fallback"
    notes = [line for line in capsys.readouterr().err.splitlines() if line.startswith("note:")]
    assert len(notes) == 1 and str(locked) in notes[0]


def test_a_shared_library_is_built_once_and_loads(tmp_path):
    calls = []

    def write(folder: Path) -> list[Path]:
        calls.append(folder)
        return write_answer(folder)

    path = cache.shared_library(tmp_path / "answer.so", write, what="the answer")
    assert ctypes.CDLL(str(path)).answer() == 42
    assert cache.shared_library(tmp_path / "answer.so", write, what="the answer") == path
    assert len(calls) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["answer.so"]   # no build folder left


def test_a_failing_compile_says_what_and_leaves_nothing(tmp_path):
    def broken(folder: Path) -> list[Path]:
        (folder / "broken.c").write_text("int broken(void) { return }\n")
        return [folder / "broken.c"]

    with pytest.raises(cache.CompileError, match=r"compiling the broken part failed \(gcc exit 1\)"):
        cache.shared_library(tmp_path / "broken.so", broken, what="the broken part")
    assert list(tmp_path.iterdir()) == []


def test_a_missing_compiler_is_named_with_the_hint(tmp_path):
    with pytest.raises(cache.CompileError, match=r"the answer needs a C compiler: 'no-such-cc' was "
                                                 r"not found on PATH \(install one\)"):
        cache.shared_library(tmp_path / "answer.so", write_answer, what="the answer",
                             compiler="no-such-cc", hint="install one")
    assert list(tmp_path.iterdir()) == []
