"""The learning-state store: atomic generations, corruption handling, throttling, kill -9."""

from __future__ import annotations

import errno
import json
import logging
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from kobot_agent import store
from kobot_agent.store import (
    CorruptState,
    LoadStatus,
    SaveThrottle,
    StateStore,
    read_file,
)

ROOT = Path(__file__).resolve().parents[1]


def payload(n: int) -> dict:
    return {"fingerprint": "abc123", "epoch": n, "q": [[n + 0.1, -1.5e-300], [2.0, n / 3]], "name": "é"}


def test_round_trip(tmp_path: Path) -> None:
    s = StateStore(tmp_path / "state")
    s.save(payload(1))
    r = StateStore(tmp_path / "state").load()
    assert r.status is LoadStatus.LOADED
    assert r.payload == payload(1)
    assert r.path == tmp_path / "state" / "state.json"
    assert not r.from_previous and r.moved_aside == ()
    assert r.saved_at is not None and abs(time.time() - r.saved_at.timestamp()) < 60
    assert (tmp_path / "state" / "state.json").stat().st_mode & 0o777 == 0o600


def test_save_rotates_previous_generation(tmp_path: Path) -> None:
    s = StateStore(tmp_path)
    s.save(payload(1))
    assert not s.previous.exists()
    s.save(payload(2))
    s.save(payload(3))
    assert read_file(s.current).payload == payload(3)
    assert read_file(s.previous).payload == payload(2)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["state.json", "state.prev.json"]


def test_rotation_without_hard_links_copies(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    def no_link(*_a: object) -> None:
        raise OSError(errno.EPERM, "no hard links here")

    s = StateStore(tmp_path)
    s.save(payload(1))
    monkeypatch.setattr(store.os, "link", no_link)
    s.save(payload(2))
    assert read_file(s.previous).payload == payload(1)
    assert read_file(s.current).payload == payload(2)


@pytest.mark.parametrize(
    "damage",
    [
        lambda b: b[: len(b) // 2],  # truncated mid-write
        lambda b: b"",  # zero-length after a power cut
        lambda b: b.replace(b'"epoch": 2', b'"epoch": 7'),  # valid JSON, wrong checksum
        lambda b: b.replace(b'"version": 1', b'"version": 99'),  # unknown format version
        lambda b: b"\xff\xfe" + b[2:],  # not UTF-8
    ],
    ids=["truncated", "empty", "bit-flip", "version", "garbage"],
)
def test_corrupt_current_is_moved_aside_and_previous_loaded(
    tmp_path: Path, damage, caplog: pytest.LogCaptureFixture
) -> None:
    s = StateStore(tmp_path)
    s.save(payload(1))
    s.save(payload(2))
    good = s.current.read_bytes()
    assert damage(good) != good
    s.current.write_bytes(damage(good))
    with caplog.at_level(logging.WARNING, logger="kobot_agent.store"):
        r = s.load()
    assert r.status is LoadStatus.LOADED
    assert r.payload == payload(1) and r.from_previous
    assert len(r.moved_aside) == 1 and r.moved_aside[0].name.startswith("state.json.corrupt-")
    assert r.moved_aside[0].exists() and not s.current.exists()
    assert any("CORRUPT" in m and r.moved_aside[0].name in m for m in caplog.messages)
    assert any(rec.levelno >= logging.ERROR for rec in caplog.records)
    # the next save must not rotate anything bad over the good previous generation
    s.save(payload(3))
    assert read_file(s.current).payload == payload(3)
    assert read_file(s.previous).payload == payload(1)


def test_corrupt_file_met_by_save_is_moved_aside_not_rotated(tmp_path: Path) -> None:
    s = StateStore(tmp_path)
    s.save(payload(1))
    s.save(payload(2))
    s.current.write_bytes(s.current.read_bytes()[:-20])
    s.save(payload(3))
    assert read_file(s.previous).payload == payload(1)
    assert len(list(tmp_path.glob("state.json.corrupt-*"))) == 1


def test_both_corrupt_is_unloadable_and_stays_so(tmp_path: Path) -> None:
    s = StateStore(tmp_path)
    s.save(payload(1))
    s.save(payload(2))
    s.current.write_bytes(b'{"format": "kobot-agent-state-file", "ver')
    s.previous.write_bytes(s.previous.read_bytes()[:-30])
    r = s.load()
    assert r.status is LoadStatus.UNLOADABLE and r.payload is None
    assert {p.name.split(".corrupt-")[0] for p in r.moved_aside} == {"state.json", "state.prev.json"}
    # a restart after the move still reports "present but not loadable", not "never saved"
    again = s.load()
    assert again.status is LoadStatus.UNLOADABLE and again.moved_aside == ()


def test_every_corrupt_copy_is_kept_even_within_one_second(tmp_path: Path) -> None:
    """Moved-aside files are evidence: a second corruption in the same second gets its own name."""
    s = StateStore(tmp_path)
    bad = [b"{" + bytes([65 + i]) for i in range(3)]
    for data in bad:
        s.save(payload(1))
        s.current.write_bytes(data)
        assert len(s.load().moved_aside) == 1
    aside = sorted(tmp_path.glob("state.json.corrupt-*"))
    assert sorted(p.read_bytes() for p in aside) == bad


def test_an_unreadable_state_file_is_reported_and_the_previous_loaded(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    s = StateStore(tmp_path)
    s.save(payload(1))
    s.save(payload(2))
    s.current.unlink()
    s.current.mkdir()  # reading it fails with an OSError that is not "missing"
    with caplog.at_level(logging.ERROR, logger="kobot_agent.store"):
        r = s.load()
    assert r.status is LoadStatus.LOADED and r.from_previous and r.payload == payload(1)
    assert s.current.is_dir() and r.moved_aside == ()  # not ours to move: left for the operator
    assert any("cannot read learning state file" in m for m in caplog.messages)


def test_report_only_load_moves_nothing(tmp_path: Path) -> None:
    s = StateStore(tmp_path)
    s.save(payload(1))
    s.current.write_bytes(b"{")
    r = s.load(move_aside=False)
    assert r.status is LoadStatus.UNLOADABLE and r.moved_aside == ()
    assert s.current.read_bytes() == b"{"


def test_empty_or_missing_directory_is_none(tmp_path: Path) -> None:
    assert StateStore(tmp_path).load().status is LoadStatus.NONE
    assert StateStore(tmp_path / "never-created").load().status is LoadStatus.NONE


def test_leftover_temporary_file_is_ignored_and_removed(tmp_path: Path) -> None:
    s = StateStore(tmp_path)
    s.save(payload(1))
    (tmp_path / "state.json.tmp").write_bytes(b'{"half a')
    r = s.load()
    assert r.status is LoadStatus.LOADED and r.payload == payload(1) and r.moved_aside == ()
    assert not (tmp_path / "state.json.tmp").exists()


def test_unserialisable_payload_is_refused_at_save(tmp_path: Path) -> None:
    s = StateStore(tmp_path)
    with pytest.raises(ValueError):
        s.save({"fingerprint": "x", "q": [float("nan")]})
    with pytest.raises(TypeError):
        s.save([1, 2])  # type: ignore[arg-type]
    assert list(tmp_path.iterdir()) == []


def test_decode_rejects_envelope_problems(tmp_path: Path) -> None:
    good = store.encode(payload(1), store.datetime.now(store.UTC))
    doc = json.loads(good)
    for key in ("payload", "sha256", "saved_at"):
        broken = dict(doc)
        del broken[key]
        with pytest.raises(CorruptState):
            store.decode(json.dumps(broken).encode(), tmp_path / "x")
    with pytest.raises(CorruptState, match="checksum"):
        store.decode(json.dumps({**doc, "payload": {**doc["payload"], "epoch": 2}}).encode(), tmp_path)
    assert store.decode(good, tmp_path).payload == payload(1)


def test_throttle() -> None:
    t = SaveThrottle(5.0)
    assert not t.due(0.0)  # nothing learned, nothing to save
    t.mark_dirty()
    assert t.due(100.0)  # first save after an update is immediate
    t.saved(100.0)
    assert not t.due(101.0)
    t.mark_dirty()
    assert not t.due(104.9)
    assert t.due(105.0)
    t.saved(105.0)
    assert not t.due(200.0)  # clean again
    with pytest.raises(ValueError):
        SaveThrottle(-1)


WRITER = """
import sys
from kobot_agent.store import StateStore
s = StateStore(sys.argv[1])
n = int(sys.argv[2])
while True:
    s.save({"fingerprint": "abc123", "epoch": n, "blob": [n] * 20000})
    print(n, flush=True)
    n += 1
"""


def test_kill_9_at_random_instants_always_leaves_a_loadable_state(tmp_path: Path) -> None:
    rng = random.Random(1234)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    n, deadline = 0, time.monotonic() + 12
    for _ in range(20):
        assert time.monotonic() < deadline, "crash test ran too long"
        proc = subprocess.Popen(
            [sys.executable, "-c", WRITER, str(tmp_path), str(n)], stdout=subprocess.PIPE, env=env, text=True
        )
        try:
            last = int(proc.stdout.readline())  # at least one save has completed
            time.sleep(rng.uniform(0, 0.15))
        finally:
            proc.send_signal(signal.SIGKILL)
            out, _ = proc.communicate(timeout=5)
        assert proc.returncode == -signal.SIGKILL
        last = max([last, *(int(x) for x in out.split())])
        r = StateStore(tmp_path).load()
        assert r.status is LoadStatus.LOADED, r
        assert r.moved_aside == ()
        epoch = r.payload["epoch"]
        # current is the last reported save, or one that finished just before the kill
        assert epoch in (last, last + 1) and r.path == tmp_path / "state.json"
        assert r.payload["blob"] == [epoch] * 20000
        if (tmp_path / "state.prev.json").exists():
            assert read_file(tmp_path / "state.prev.json").payload["epoch"] in (epoch - 1, epoch)
        n = epoch + 1
    assert n > 20


def _only_even_epochs(payload: dict) -> None:
    if payload.get("epoch", 0) % 2:
        raise ValueError(f"epoch {payload['epoch']} is odd")


def test_a_payload_the_validator_refuses_is_quarantined_like_a_bad_checksum(tmp_path: Path, caplog) -> None:
    s = StateStore(tmp_path, validate=_only_even_epochs)
    s.save(payload(2))
    s.save(payload(3))  # a valid checksum over contents the validator refuses
    with caplog.at_level(logging.ERROR, logger="kobot_agent.store"):
        r = s.load()
    assert r.status is LoadStatus.LOADED and r.from_previous and r.payload == payload(2)
    assert len(r.moved_aside) == 1 and "epoch 3 is odd" in caplog.text
    assert StateStore(tmp_path).load(move_aside=False).payload == payload(2)  # it stays aside


def test_save_never_rotates_an_invalid_current_over_the_good_previous(tmp_path: Path) -> None:
    StateStore(tmp_path).save(payload(2))
    StateStore(tmp_path).save(payload(3))  # written by a store that did not check
    s = StateStore(tmp_path, validate=_only_even_epochs)
    s.save(payload(4))
    assert read_file(s.previous).payload == payload(2)
    assert read_file(s.current).payload == payload(4)
    assert len(list(tmp_path.glob("state.json.corrupt-*"))) == 1
