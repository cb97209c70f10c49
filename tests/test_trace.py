"""The on-robot trace.csv: the simulator's schema, bounded and rotated, whole rows only, never a crash.

Rows are read back with the csv module by column name (not by the writer's own code), and a
real agent's trace is checked against what kobot-sim --out writes and against its STATUS.
"""

from __future__ import annotations

import csv
import logging
import math
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from faultkit import FullDisk
from helpers import free_port, wait_until
from hypothesis import given, settings
from hypothesis import strategies as st

from kobot_agent.methods.base import Outcome
from kobot_agent.trace import TRACE_HEADER, TraceFile, TraceRow

pytestmark = pytest.mark.robot

KEY = b"trace-test-key-0123456789abcdef!"
OUTCOMES = {o.name.lower() for o in Outcome}
SIM_ARGS = ("--method", "rla", "--robots", "4", "--duration", "400", "--seed", "2")
COLUMNS = ["robot", "t", "epoch", "landmark", "action", "epsilon", "outcome", "reward"]  # as documented


def row(i: int, reward: float = 1.5) -> TraceRow:
    return TraceRow(10.0 + i, i + 1, 3, i % 44, 0.25, Outcome.REACHED if i % 2 else Outcome.WALL, reward)


def read_rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as fh:
        reader = csv.DictReader(fh)
        assert reader.fieldnames == [
            "robot",
            "t",
            "epoch",
            "landmark",
            "action",
            "epsilon",
            "outcome",
            "reward",
        ]
        rows = list(reader)
    for r in rows:
        assert None not in r and all(v is not None for v in r.values()), r  # no short or long rows
    return rows


def test_rows_are_appended_under_the_header_and_read_back_by_name(tmp_path: Path) -> None:
    trace = TraceFile(tmp_path / "state" / "trace.csv", 1 << 20, "kobot-07")
    assert not (tmp_path / "state").exists()  # nothing is written before the first row
    for i in range(5):
        assert trace.append(row(i, reward=math.nan if i == 4 else 200.0 + i))
    rows = read_rows(tmp_path / "state" / "trace.csv")  # readable while the agent runs: no buffer
    trace.close()
    assert [r["robot"] for r in rows] == ["kobot-07"] * 5
    assert [int(r["epoch"]) for r in rows] == [1, 2, 3, 4, 5]
    assert [float(r["t"]) for r in rows] == [10.0, 11.0, 12.0, 13.0, 14.0]
    assert rows[0]["outcome"] == "wall" and rows[1]["outcome"] == "reached"
    assert float(rows[3]["reward"]) == 203.0 and math.isnan(float(rows[4]["reward"]))
    assert float(rows[0]["epsilon"]) == 0.25
    assert (tmp_path / "state").stat().st_mode & 0o077 == 0
    assert (tmp_path / "state" / "trace.csv").stat().st_mode & 0o777 == 0o600


@settings(max_examples=25, deadline=None)
@given(max_bytes=st.integers(min_value=2 * len(TRACE_HEADER), max_value=2000), count=st.integers(0, 150))
def test_rotation_keeps_at_most_two_files_each_within_the_bound_and_the_newest_rows(
    tmp_path_factory: pytest.TempPathFactory, max_bytes: int, count: int
) -> None:
    folder = tmp_path_factory.mktemp("trace")
    trace = TraceFile(folder / "trace.csv", max_bytes, "r1")
    for i in range(count):
        assert trace.append(row(i))
    trace.close()
    names = sorted(p.name for p in folder.iterdir())
    assert names in ([], ["trace.csv"], ["trace.csv", "trace.csv.1"])
    kept = []
    for name in ("trace.csv.1", "trace.csv"):
        path = folder / name
        if path.exists():
            assert path.stat().st_size <= max_bytes
            kept += [int(r["epoch"]) for r in read_rows(path)]
    # whatever is kept is the newest rows, in order, without a gap; the current file never empty
    assert kept == list(range(count - len(kept) + 1, count + 1))
    if count:
        assert read_rows(folder / "trace.csv")


def test_a_row_cut_short_by_a_power_cut_is_dropped_and_a_foreign_file_moved_aside(tmp_path: Path) -> None:
    path = tmp_path / "trace.csv"
    path.write_text(TRACE_HEADER + "r1,1.000,1,3,4,0.2500,wall,-1.000\nr1,2.00")  # the cut
    trace = TraceFile(path, 1 << 20, "r1")
    assert trace.append(row(7))
    trace.close()
    assert [r["epoch"] for r in read_rows(path)] == ["1", "8"]
    path.write_text("t,nas\n0.0,0.1\n")  # not a trace: never appended to, kept for a look
    trace = TraceFile(path, 1 << 20, "r1")
    assert trace.append(row(1))
    trace.close()
    assert (tmp_path / "trace.csv.1").read_text() == "t,nas\n0.0,0.1\n"
    assert [r["epoch"] for r in read_rows(path)] == ["2"]


# -- a real agent --------------------------------------------------------------------------------


def agent_config(tmp_path: Path, port: int | None = None, **state: object) -> Path:
    key = tmp_path / "fleet.key"
    key.write_bytes(KEY)
    key.chmod(0o600)
    cfg = {
        "robot": {"id": "r7"},
        "agent": {"autostart": True, "status_every_s": 600},
        "controller": {"method": "rla"},
        "hal": {"backend": "sim", "sim": {"seed": 5}},
        "link": {"enabled": port is not None, "bind": "127.0.0.1", "port": port or 1, "key_file": str(key)},
        "state": {"dir": str(tmp_path / "state"), "save_every_s": 0.5, **state},
    }
    path = tmp_path / "config.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


def status(tmp_path: Path, port: int) -> dict:
    """The agent's STATUS; ``{"actions": 0, "trace_rows": 0}`` while it does not answer yet."""
    from kobot_agent.link import LinkClient, LinkTimeout, Target, load_key

    client = LinkClient(load_key(tmp_path / "fleet.key"), "test@trace", tmp_path / "ctr.json")
    (reply,) = client.request_many([Target("127.0.0.1", port, "r7")], "STATUS", 1.0)
    if isinstance(reply, LinkTimeout):
        return {"actions": 0, "trace_rows": 0}
    assert isinstance(reply, dict), reply
    return reply


def test_an_agent_writes_the_simulators_schema_and_status_counts_its_rows(tmp_path: Path) -> None:
    port = free_port()
    config = agent_config(tmp_path, port)
    proc = subprocess.Popen(
        [sys.executable, "-m", "kobot_agent.cli", "--config", str(config), "--speed", "max"],
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        busy = wait_until(lambda: (s := status(tmp_path, port))["actions"] >= 30 and s, 60, every=0.2)
        assert busy, "no actions"
        proc.terminate()
        assert proc.wait(timeout=10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    log = proc.stderr.read()
    assert "Traceback" not in log
    rows = read_rows(tmp_path / "state" / "trace.csv")
    assert len(rows) >= busy["trace_rows"] == busy["actions"] >= 30
    assert {r["robot"] for r in rows} == {"r7"} and {r["outcome"] for r in rows} <= OUTCOMES
    epochs = [int(r["epoch"]) for r in rows]
    assert epochs == sorted(epochs) and epochs[0] >= 1  # the learning state's epoch, rising
    assert busy["epsilon"] is not None and busy["rewards"] == pytest.approx(
        sum(float(r["reward"]) for r in rows[: busy["actions"]] if r["reward"] != "nan"), abs=0.01 * len(rows)
    )
    # the same header and value formats as kobot-sim --out's trace.csv
    out = tmp_path / "sim"
    subprocess.run(
        [sys.executable, "-m", "sim_hal.cli", *SIM_ARGS, "--out", str(out)],
        check=True,
        capture_output=True,
        timeout=120,
    )
    sim = read_rows(out / "trace.csv")
    assert (out / "trace.csv").read_text().splitlines()[0] == TRACE_HEADER.strip()
    for a, b in ((rows[0], sim[0]), (rows[-1], sim[-1])):
        for column in ("t", "epsilon", "reward"):  # the same decimals by column name
            decimals = [len(v.split(".")[1]) if "." in v else 0 for v in (a[column], b[column])]
            assert decimals[0] == decimals[1] or "nan" in (a[column], b[column]), (column, a, b)


def test_a_small_bound_rotates_in_a_running_agent(tmp_path: Path) -> None:
    config = agent_config(tmp_path, None, trace_max_bytes=4096)
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "kobot_agent.cli",
            "--config",
            str(config),
            "--speed",
            "max",
            "--duration",
            "20000",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode == 0, p.stderr[-2000:]
    files = sorted(p.name for p in (tmp_path / "state").glob("trace.csv*"))
    assert files == ["trace.csv", "trace.csv.1"], files
    for name in files:
        assert (tmp_path / "state" / name).stat().st_size <= 4096
    older = read_rows(tmp_path / "state" / "trace.csv.1")
    newer = read_rows(tmp_path / "state" / "trace.csv")
    assert int(older[-1]["epoch"]) < int(newer[0]["epoch"])
    assert sum("rotated to trace.csv.1" in line for line in p.stderr.splitlines()) >= 1


def test_a_full_disk_loses_rows_quietly_shows_it_in_status_and_recovers(tmp_path: Path) -> None:
    port = free_port()
    config = agent_config(tmp_path, port)
    with FullDisk(tmp_path / "state") as disk:
        proc = subprocess.Popen(
            # at full speed: a full tmpfs still takes rows into the trace's last page (up to 4 KiB)
            [sys.executable, "-m", "kobot_agent.cli", "--config", str(config), "--speed", "max"],
            stderr=subprocess.PIPE,
            text=True,
        )
        disk.watch(proc.pid)
        try:
            assert wait_until(lambda: status(tmp_path, port)["trace_rows"] >= 2, 60, every=0.2)
            disk.fill()
            failing = wait_until(
                lambda: (s := status(tmp_path, port))["actions"] >= s["trace_rows"] + 3 and s, 60, every=0.2
            )
            assert failing and failing["trace_error"] and failing["state"] == "RUNNING", failing
            disk.clear()
            healed = wait_until(
                lambda: (
                    (s := status(tmp_path, port)).get("trace_error") is None
                    and s["trace_rows"] > failing["trace_rows"]
                    and s
                ),
                60,
                every=0.2,
            )
            assert healed, status(tmp_path, port)
            time.sleep(0.5)
            proc.terminate()
            proc.wait(timeout=10)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        log = proc.stderr.read()
        rows = read_rows(tmp_path / "state" / "trace.csv")  # whole rows only, from before and after
    assert "Traceback" not in log and "tick failed" not in log, log[-3000:]
    failed = [line for line in log.splitlines() if "writing the trace" in line]
    assert len(failed) == 1 and "ERROR" in failed[0], failed  # once for the whole episode
    assert sum("written again, after" in line for line in log.splitlines()) == 1
    assert healed["actions"] - healed["trace_rows"] >= 3  # the rows lost while the disk was full
    assert len(rows) >= healed["trace_rows"]


def test_write_failures_never_raise_and_log_once(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    blocker = tmp_path / "not-a-dir"
    blocker.write_text("a file where the state directory should be")
    trace = TraceFile(blocker / "trace.csv", 1 << 20, "r1")
    with caplog.at_level(logging.WARNING, logger="kobot_agent"):
        assert not any(trace.append(row(i)) for i in range(50))
    assert trace.error and trace.failed_rows == 50
    assert sum("writing the trace" in r.message for r in caplog.records) == 1


def test_a_disk_that_takes_a_row_now_and_then_is_one_episode(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    """A full disk takes a row that fits the file's last page, then refuses the next: one ERROR,
    and the episode ends (one warning) only once a page's worth has been written since."""
    import kobot_agent.trace as trace_module

    trace = TraceFile(tmp_path / "trace.csv", 1 << 20, "r1")
    assert trace.append(row(0))
    real_write, calls = trace_module.os.write, [0]

    def every_other(fd: int, data: bytes) -> int:
        calls[0] += 1
        if calls[0] % 2:
            raise OSError(28, "No space left on device")
        return real_write(fd, data)

    with caplog.at_level(logging.WARNING, logger="kobot_agent"):
        monkeypatch.setattr(trace_module.os, "write", every_other)
        written = [trace.append(row(i)) for i in range(1, 41)]
        assert written.count(True) == 20 and trace.error is not None  # still the same episode
        monkeypatch.setattr(trace_module.os, "write", real_write)
        k = 41
        while trace.error is not None and k < 1000:
            assert trace.append(row(k))
            k += 1
    lines = [r.message for r in caplog.records]
    assert sum("writing the trace" in m for m in lines) == 1
    assert sum("written again, after 20 rows" in m for m in lines) == 1
    assert trace.error is None and 10 < k - 41 < 200  # a page's worth of rows (about 90 bytes each)
