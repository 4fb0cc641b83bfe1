"""Atomic writes keep the old file on failure; one writer per directory (the run lock); the demo runs end to
end on a tiny budget."""

from __future__ import annotations

import json
import os
import signal
import socket
import stat
import subprocess
import sys

import pytest
import torch

from evf_rl.utils.io import LOCK_NAME, atomic_torch_save, atomic_write, atomic_write_text, directory_lock


def test_atomic_write_replaces_whole_files_with_normal_permissions(tmp_path):
    path = atomic_write_text(tmp_path / "sub" / "a.txt", "first")
    atomic_write_text(path, "second")
    assert path.read_text() == "second"
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~umask
    atomic_torch_save({"x": torch.arange(3)}, tmp_path / "t.pt")
    assert torch.equal(torch.load(tmp_path / "t.pt", weights_only=True)["x"], torch.arange(3))


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    path = atomic_write_text(tmp_path / "a.txt", "good")

    def boom(f):
        f.write("partial")
        raise RuntimeError("killed mid-write")

    with pytest.raises(RuntimeError, match="mid-write"):
        atomic_write(path, boom)
    assert path.read_text() == "good"
    assert [p.name for p in tmp_path.iterdir()] == ["a.txt"]


def _hold_lock(root, purpose: str) -> subprocess.Popen:
    """A subprocess that takes ``root``'s lock, says so, and sleeps."""
    code = ("import sys, time; from evf_rl.utils.io import directory_lock\n"
            f"with directory_lock({str(root)!r}, purpose={purpose!r}):\n"
            "    print('held', flush=True); time.sleep(60)")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "held"
    return proc


def test_a_second_writer_is_refused_with_the_holders_process_host_and_purpose(tmp_path):
    holder = _hold_lock(tmp_path, "evf-rl train")
    try:
        with pytest.raises(FileExistsError) as err:
            with directory_lock(tmp_path, purpose="evf-rl evaluate"):
                pass
        message = str(err.value)
        assert f"process {holder.pid} on {socket.gethostname()} (evf-rl train)" in message
        assert str(tmp_path / LOCK_NAME) in message and "refused: evf-rl evaluate" in message
    finally:
        holder.kill()
        holder.wait()


def test_a_lock_of_a_killed_process_is_taken_again_at_once(tmp_path):
    holder = _hold_lock(tmp_path, "doomed")
    holder.send_signal(signal.SIGKILL)
    holder.wait()
    assert (tmp_path / LOCK_NAME).read_text().split()[0] == str(holder.pid)  # the dead holder's line is left
    (tmp_path / ".partial.abc.tmp").write_text("the dead writer's partial file")
    with directory_lock(tmp_path, purpose="next"):  # wait_s=0: refused if anyone still held it
        pid, host, purpose = (tmp_path / LOCK_NAME).read_text().split(maxsplit=2)
        assert (int(pid), host, purpose.strip()) == (os.getpid(), socket.gethostname(), "next")
        assert not (tmp_path / ".partial.abc.tmp").exists()
    assert not (tmp_path / LOCK_NAME).exists()


def test_a_lock_file_that_nobody_holds_is_taken_whatever_pid_it_names(tmp_path):
    # a live pid (1) on another host: a pid file with a liveness check would refuse; an OS lock is free
    (tmp_path / LOCK_NAME).write_text("1 another-host evf-rl train\n")
    with directory_lock(tmp_path, purpose="mine"):
        with directory_lock(tmp_path, purpose="nested"):  # the holder's own nested call re-enters
            assert (tmp_path / LOCK_NAME).read_text().split()[2] == "mine"
        assert (tmp_path / LOCK_NAME).exists()  # still held by the outer call
    assert not (tmp_path / LOCK_NAME).exists()


def test_demo_runs_end_to_end(tmp_path):
    from evf_rl.demo import run_demo

    summary = run_demo(out=tmp_path / "demo", objects=3, pushes_per_object=8, steps=2, seed=0)
    out = tmp_path / "demo"
    assert summary["data"]["objects"] == 3 and summary["data"]["unseen"] == 1
    for f in ("contact_sheet.png", "evaluation/results.md", "evaluation/curves.png", "evaluation/predictions.gif",
              "control/results.md", "summary.json"):
        assert (out / f).stat().st_size > 0, f
    assert summary["control"]["gifs"], "the re-positioning episode GIF"
    assert set(summary["evaluation"]["methods"]) >= {"EVF", "SAVP", "SAVP-F", "copy-last-frame"}
    assert json.loads((out / "summary.json").read_text())["total_seconds"] > 0
