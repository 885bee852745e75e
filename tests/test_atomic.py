"""Crash-safe replacement (pake/artifacts/atomic.py): the old directory or file stays whole until
the new one is in place, including when the process dies between the two renames of a swap."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from pake.artifacts import atomic
from pake.artifacts.atomic import aside_path, atomic_path, recover_dir, remove_dir, swap_dir, write_atomic


def make_dir(path: Path, files: dict[str, str]) -> Path:
    path.mkdir(parents=True)
    for rel, text in files.items():
        (path / rel).parent.mkdir(parents=True, exist_ok=True)
        (path / rel).write_text(text)
    return path


def contents(path: Path) -> dict[str, str]:
    return {str(p.relative_to(path)): p.read_text() for p in sorted(path.rglob("*")) if p.is_file()}


OLD = {"a.txt": "old", "only_old.txt": "stale", "sub/b.txt": "old b"}
NEW = {"a.txt": "new", "sub/b.txt": "new b"}


def failing_replace(monkeypatch: pytest.MonkeyPatch, fail_at: set[int]) -> list[tuple[str, str]]:
    """Patch os.replace so that its calls numbered in ``fail_at`` (from 1) raise; the calls made."""
    real, calls = os.replace, []

    def replace(src, dst):
        calls.append((Path(src).name, Path(dst).name))
        if len(calls) in fail_at:
            raise OSError(f"simulated failure of call {len(calls)}")
        real(src, dst)

    monkeypatch.setattr(atomic.os, "replace", replace)
    return calls


@pytest.fixture
def dirs(tmp_path: Path) -> tuple[Path, Path]:
    return make_dir(tmp_path / "new.tmp", NEW), make_dir(tmp_path / "final", OLD)


def test_swap_into_an_absent_target_moves_the_new_directory(tmp_path):
    new = make_dir(tmp_path / "new.tmp", NEW)
    swap_dir(new, tmp_path / "final")
    assert contents(tmp_path / "final") == NEW
    assert sorted(p.name for p in tmp_path.iterdir()) == ["final"]


def test_swap_replaces_the_whole_old_directory_and_leaves_nothing_behind(tmp_path, dirs):
    new, final = dirs
    swap_dir(new, final)
    assert contents(final) == NEW  # nothing of the old one survives, not even its extra file
    assert sorted(p.name for p in tmp_path.iterdir()) == ["final"]


@pytest.mark.parametrize("fail_at", [1, 2], ids=["moving-the-old-aside", "moving-the-new-in"])
def test_a_failed_rename_leaves_the_old_directory_in_place(tmp_path, dirs, monkeypatch, fail_at):
    new, final = dirs
    failing_replace(monkeypatch, {fail_at})
    with pytest.raises(OSError, match="simulated"):
        swap_dir(new, final)
    assert contents(final) == OLD and contents(new) == NEW  # undone at once; the new one kept
    assert not aside_path(final).exists()
    monkeypatch.undo()
    swap_dir(new, final)  # the next try goes through
    assert contents(final) == NEW and sorted(p.name for p in tmp_path.iterdir()) == ["final"]


def test_a_kill_between_the_two_renames_keeps_the_old_directory_whole(tmp_path, dirs, monkeypatch):
    """A process killed right after moving the old directory aside cannot undo anything: every
    rename after the first fails, as if it had died there."""
    new, final = dirs
    calls = failing_replace(monkeypatch, {2, 3})
    with pytest.raises(OSError, match="simulated"):
        swap_dir(new, final)
    assert calls == [("final", ".final.old"), ("new.tmp", "final"), (".final.old", "final")]
    assert not final.exists() and contents(aside_path(final)) == OLD and contents(new) == NEW
    monkeypatch.undo()
    recover_dir(final)  # what a reader resuming after the crash runs
    assert contents(final) == OLD and not aside_path(final).exists()
    swap_dir(new, final)
    assert contents(final) == NEW and sorted(p.name for p in tmp_path.iterdir()) == ["final"]


def test_the_next_swap_recovers_from_a_kill_between_the_renames(tmp_path, dirs):
    new, final = dirs
    os.replace(final, aside_path(final))  # the state a kill after the first rename leaves
    swap_dir(new, final)
    assert contents(final) == NEW and sorted(p.name for p in tmp_path.iterdir()) == ["final"]


def test_recover_drops_a_stale_aside_next_to_a_complete_target(tmp_path):
    """Killed after the new directory was in place, before the old one was removed."""
    final = make_dir(tmp_path / "final", NEW)
    make_dir(aside_path(final), OLD)
    recover_dir(final)
    assert contents(final) == NEW and not aside_path(final).exists()
    recover_dir(tmp_path / "absent")  # nothing to do: no error
    assert sorted(p.name for p in tmp_path.iterdir()) == ["final"]


def test_remove_dir_removes_the_target_and_its_aside(tmp_path):
    final = make_dir(tmp_path / "final", NEW)
    make_dir(aside_path(final), OLD)
    remove_dir(final)
    recover_dir(final)  # nothing left to bring back
    assert list(tmp_path.iterdir()) == []


def test_the_aside_is_hidden():
    assert aside_path(Path("root/kind/local-0123456789")).name.startswith(".")


@pytest.mark.parametrize("data", ["text\n", b"\x00bytes"], ids=["text", "bytes"])
def test_write_atomic_replaces_the_file_and_leaves_no_temporary(tmp_path, data):
    path = tmp_path / "state.json"
    path.write_text("old")
    write_atomic(path, data)
    assert (path.read_bytes() if isinstance(data, bytes) else path.read_text()) == data
    assert [p.name for p in tmp_path.iterdir()] == ["state.json"]


def test_a_failed_file_write_keeps_the_old_file_and_removes_the_temporary(tmp_path, monkeypatch):
    path = tmp_path / "state.json"
    path.write_text(json.dumps({"old": True}))
    failing_replace(monkeypatch, {1})
    with pytest.raises(OSError, match="simulated"):
        write_atomic(path, json.dumps({"new": True}))
    assert json.loads(path.read_text()) == {"old": True}
    assert [p.name for p in tmp_path.iterdir()] == ["state.json"]


def test_atomic_path_keeps_the_suffix_and_discards_a_write_that_raised(tmp_path):
    path = tmp_path / "video.gif"
    path.write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_path(path, suffix=path.suffix) as tmp:
            assert tmp.parent == tmp_path and tmp.name.startswith(".") and tmp.suffix == ".gif"
            tmp.write_text("half")
            raise RuntimeError("the writer failed")
    assert path.read_text() == "old" and [p.name for p in tmp_path.iterdir()] == ["video.gif"]
    with atomic_path(path, suffix=path.suffix) as tmp:
        tmp.write_text("new")
    assert path.read_text() == "new" and [p.name for p in tmp_path.iterdir()] == ["video.gif"]


def test_a_checkpoint_left_aside_by_a_kill_is_resumed(tmp_path):
    """pake/rl/callbacks.py: the PPO checkpoint is swapped with :func:`swap_dir`; a run killed
    mid-swap resumes from the checkpoint it had moved aside."""
    from pake.rl.callbacks import CHECKPOINT_DIR, load_checkpoint_state

    make_dir(aside_path(tmp_path / CHECKPOINT_DIR), {"state.json": json.dumps({"num_timesteps": 64})})
    make_dir(tmp_path / f"{CHECKPOINT_DIR}.tmp", {"policy.json": "half written"})
    assert load_checkpoint_state(tmp_path) == {"num_timesteps": 64}
    assert (tmp_path / CHECKPOINT_DIR / "state.json").is_file() and not aside_path(tmp_path / CHECKPOINT_DIR).exists()
