"""Faults: kill -9 part-way through a command, rerun it, get the uninterrupted result; one writer per --out.

Each kill test starts the real command in a subprocess, kills it with SIGKILL once it has written
something (or after a few seconds), reruns the same command and compares with an uninterrupted
run. Afterwards no lock and no temporary file may be left. About 20-40 s each on 2 cores.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from evf_rl.utils.io import LOCK_NAME, directory_lock

ENV = dict(os.environ, MUJOCO_GL="egl", RL_WARNINGS="0", MPLBACKEND="Agg", OMP_NUM_THREADS="1")


def _leftovers(root: Path) -> list[str]:
    return sorted(str(p.relative_to(root)) for p in root.rglob("*")
                  if p.name == LOCK_NAME or p.name.endswith(".tmp") or p.name.startswith((".tmp-", ".old-")))


def _kill_when(cmd: list[str], ready, *, timeout: float = 120.0) -> bool:
    """Starts ``cmd``, SIGKILLs it once ``ready()`` holds; returns whether it was killed before it ended."""
    proc = subprocess.Popen(cmd, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    t0 = time.time()
    while proc.poll() is None and time.time() - t0 < timeout:
        if ready():
            proc.send_signal(signal.SIGKILL)
            proc.wait()
            return True
        time.sleep(0.05)
    proc.wait()
    return False


def _without_times(x):
    """``x`` without wall-clock fields (``*_s``, ``*_ms``), which differ between any two runs."""
    if isinstance(x, dict):
        return {k: _without_times(v) for k, v in x.items() if not k.endswith(("_s", "_ms"))}
    if isinstance(x, list):
        return [_without_times(v) for v in x]
    return x


def _cli(*args: str) -> subprocess.CompletedProcess:
    out = subprocess.run([sys.executable, "-m", "evf_rl", *args], env=ENV, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    return out


def test_a_second_writer_refuses_and_a_stale_lock_is_taken_over(tmp_path):
    holder = subprocess.Popen([sys.executable, "-c", "import time, sys; from evf_rl.utils.io import directory_lock\n"
                               f"with directory_lock({str(tmp_path)!r}, purpose='test'):\n"
                               "    print('held', flush=True); time.sleep(30)"], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(FileExistsError, match=f"process {holder.pid}"):
            with directory_lock(tmp_path, purpose="second"):
                pass
    finally:
        holder.kill()
        holder.wait()
    # the holder died without releasing: its lock is stale, and its partial files go
    (tmp_path / ".checkpoint.pt.abc.tmp").write_text("partial")
    with directory_lock(tmp_path, purpose="third"):
        assert (tmp_path / LOCK_NAME).read_text().split()[0] == str(os.getpid())
    assert _leftovers(tmp_path) == []


def test_a_waiting_writer_takes_the_lock_once_its_holder_releases_it(tmp_path):
    holder = subprocess.Popen([sys.executable, "-c", "import time, sys; from evf_rl.utils.io import directory_lock\n"
                               f"with directory_lock({str(tmp_path)!r}, purpose='test'):\n"
                               "    print('held', flush=True); time.sleep(1.5)\n"
                               "print('released', flush=True); time.sleep(30)"], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        t0 = time.monotonic()
        with pytest.raises(FileExistsError, match=f"process {holder.pid}"):  # waits 0.3 s, then refuses
            with directory_lock(tmp_path, purpose="impatient", wait_s=0.3):
                pass
        assert time.monotonic() - t0 >= 0.3
        with directory_lock(tmp_path, purpose="patient", wait_s=20.0):
            # the holder is still alive: the lock was released, not taken over as stale
            assert holder.poll() is None
            assert (tmp_path / LOCK_NAME).read_text().split()[0] == str(os.getpid())
        assert holder.stdout.readline().strip() == "released"
    finally:
        holder.kill()
        holder.wait()


@pytest.mark.slow
def test_train_killed_then_resumed_equals_uninterrupted(tiny_dataset, tmp_path):
    script = ("import sys; from evf_rl.config import preset; from evf_rl.training import train\n"
              "cfg = preset('debug', model='evf'); cfg.log.checkpoint_every = 3; cfg.log.gif_every = 0; cfg.threads = 1\n"
              f"train(cfg, data={str(tiny_dataset)!r}, out=sys.argv[1], steps=12, progress=False, "
              "resume=len(sys.argv) > 2)\n")
    whole, killed = tmp_path / "whole", tmp_path / "killed"
    subprocess.run([sys.executable, "-c", script, str(whole)], env=ENV, check=True, timeout=600)

    def has_checkpoint() -> bool:
        return (killed / "checkpoint.pt").exists()

    _kill_when([sys.executable, "-c", script, str(killed)], has_checkpoint)
    subprocess.run([sys.executable, "-c", script, str(killed), "resume"], env=ENV, check=True, timeout=600)
    a = torch.load(whole / "checkpoint.pt", weights_only=True)
    b = torch.load(killed / "checkpoint.pt", weights_only=True)
    assert a["step"] == b["step"] == 12
    for k in a["model"]:
        torch.testing.assert_close(a["model"][k], b["model"][k], rtol=0, atol=0, msg=k)
    assert _leftovers(killed) == []


@pytest.mark.slow
def test_generate_killed_then_rerun_equals_uninterrupted(tmp_path):
    args = ["generate", "--objects", "4", "--pushes-per-object", "3", "--image-size", "16", "--workers", "1",
            "--no-progress"]
    _cli(*args, "--out", str(tmp_path / "whole"))
    killed = tmp_path / "killed"
    _kill_when([sys.executable, "-m", "evf_rl", *args, "--out", str(killed)],
               lambda: len(list((killed / "shards").glob("0*"))) >= 2 if (killed / "shards").exists() else False)
    _cli(*args, "--out", str(killed))
    a = json.loads((tmp_path / "whole" / "manifest.json").read_text())["shards"]
    b = json.loads((killed / "manifest.json").read_text())["shards"]
    assert {k: v["sha256"] for k, v in a.items()} == {k: v["sha256"] for k, v in b.items()}
    assert _leftovers(killed) == []


def test_plan_killed_then_rerun_equals_uninterrupted(tmp_path):
    args = ["plan", "--methods", "no-motion", "simulator", "--quick", "--seeds", "2", "--image-size", "32",
            "--no-progress"]
    _cli(*args, "--out", str(tmp_path / "whole"))
    killed = tmp_path / "killed"
    t0 = time.time()
    _kill_when([sys.executable, "-m", "evf_rl", *args, "--out", str(killed)], lambda: time.time() - t0 > 6)
    _cli(*args, "--out", str(killed))
    a = json.loads((tmp_path / "whole" / "results.json").read_text())["summary"]
    b = json.loads((killed / "results.json").read_text())["summary"]
    assert {m: v["mean_mm"] for m, v in a.items()} == {m: v["mean_mm"] for m, v in b.items()}
    assert _leftovers(killed) == []


@pytest.mark.slow  # ~40-56 s: `make test` stays under 10 minutes; `make test-slow` runs it
def test_evaluate_killed_then_rerun_equals_uninterrupted(tiny_dataset, tmp_path):
    from evf_rl.config import preset
    from evf_rl.training import train

    cfg = preset("debug", model="savp")
    cfg.log.gif_every = 0
    train(cfg, data=tiny_dataset, out=tmp_path / "run", steps=2, progress=False)
    args = ["evaluate", "--data", str(tiny_dataset), "--runs", str(tmp_path / "run"), "--split", "unseen",
            "--samples", "2", "--clips-per-object", "1", "--threads", "1"]
    _cli(*args, "--out", str(tmp_path / "whole"))
    killed = tmp_path / "killed"
    t0 = time.time()
    _kill_when([sys.executable, "-m", "evf_rl", *args, "--out", str(killed)], lambda: time.time() - t0 > 6)
    _cli(*args, "--out", str(killed))
    a = json.loads((tmp_path / "whole" / "results.json").read_text())
    b = json.loads((killed / "results.json").read_text())
    assert a["methods"] and _without_times(a["methods"]) == _without_times(b["methods"])
    assert _leftovers(killed) == []


def test_a_manifest_that_lists_a_missing_shard_names_the_file(tiny_dataset, tmp_path):
    import shutil

    from evf_rl.data import EpisodicDataset
    from evf_rl.data.shards import ShardError

    copy = tmp_path / "data"
    shutil.copytree(tiny_dataset, copy)
    victim = sorted((copy / "shards").iterdir())[0]
    shutil.rmtree(victim)
    with pytest.raises(ShardError, match=victim.name):
        EpisodicDataset(copy, split="all", clip_length=4, support_size=1, support_length=4)


def test_a_checkpoint_of_another_model_kind_is_refused_naming_it(tiny_dataset, tmp_path):
    from evf_rl.config import preset
    from evf_rl.training import train

    cfg = preset("debug", model="savp")
    cfg.log.gif_every = 0
    train(cfg, data=tiny_dataset, out=tmp_path / "run", steps=1, progress=False)
    other = preset("debug", model="evf")
    other.log.gif_every = 0
    with pytest.raises(ValueError, match="checkpoint.pt"):
        train(other, data=tiny_dataset, out=tmp_path / "run", steps=2, progress=False, resume=True)
    (tmp_path / "run" / "checkpoint.pt").write_bytes(b"truncated")
    with pytest.raises(ValueError, match="checkpoint.pt"):
        train(cfg, data=tiny_dataset, out=tmp_path / "run", steps=2, progress=False, resume=True)
