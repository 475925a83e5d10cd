"""Tests for fokd_pyg/locks.py."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import pytest

from fokd_pyg.files import exclusive_lock


def test_a_second_holder_says_it_waits_and_enters_after_release(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    lock = tmp_path / "sub" / "run.lock"
    held, released = threading.Event(), []

    def hold() -> None:
        with exclusive_lock(lock):
            held.set()
            time.sleep(0.3)
            released.append(time.perf_counter())

    worker = threading.Thread(target=hold)
    worker.start()
    held.wait()
    with exclusive_lock(lock, "busy: waiting"):
        entered = time.perf_counter()
    worker.join()
    assert entered >= released[0]
    assert "busy: waiting" in capsys.readouterr().err


def test_a_free_lock_is_taken_silently_and_again(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    for _ in range(2):
        with exclusive_lock(tmp_path / "run.lock", "busy"):
            pass
    assert capsys.readouterr().err == ""
