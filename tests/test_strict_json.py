"""Every --json output is strict JSON: no NaN or Infinity tokens, which JSON does not have."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from hal.cliutil import strict_json

SEEDS = (1, 2, 3, 4, 5)


def strict_loads(text: str):
    """json.loads that refuses NaN, Infinity and -Infinity (Python's json accepts them)."""

    def refuse(token: str) -> None:
        raise ValueError(f"not JSON: {token}")

    return json.loads(text, parse_constant=refuse)


def test_non_finite_numbers_become_null_everywhere_in_the_tree() -> None:
    data = {
        "nan": math.nan,
        "inf": [1.5, -math.inf, (np.float64("nan"), np.float32(0.25), np.int64(7))],
        "array": np.array([1.0, np.inf]),
        "nested": {"ok": True, "none": None, "text": "NaN"},
    }
    text = strict_json(data, sort_keys=True)
    assert strict_loads(text) == {
        "array": [1.0, None],
        "inf": [1.5, None, [None, 0.25, 7]],
        "nan": None,
        "nested": {"none": None, "ok": True, "text": "NaN"},
    }
    with pytest.raises(ValueError):
        strict_loads(json.dumps(data["nan"]))  # what the tools printed before


def test_kobot_sim_prints_a_nan_summary_value_as_null(capsys: pytest.CaptureFixture[str]) -> None:
    from sim_hal.cli import print_summary

    print_summary({"nas_steady": math.nan, "landmark_range_err_m": math.inf, "seed": 1}, True)
    line = capsys.readouterr().out.strip().splitlines()[-1]
    assert strict_loads(line) == {"nas_steady": None, "landmark_range_err_m": None, "seed": 1}


@pytest.mark.robot
def test_kobot_hil_json_is_strict_over_five_seeds() -> None:
    """The issue's command (it printed landmark_range_err_m: NaN with OpenCV 5.1), over 5 seeds.

    As many runs at a time as there are cores: five 10-robot HIL runs on CI's two cores made its
    lockstep waits time out (``sync_timeouts``), which is the machine, not the JSON.
    """
    pytest.importorskip("cv2")
    pytest.importorskip("serial")
    base = [sys.executable, "-m", "sim_hal.hil", "--robots", "10", "--duration", "600", "--json", "--quiet"]
    at_once = max(1, os.cpu_count() or 1)
    pipes = {"stdout": subprocess.PIPE, "stderr": subprocess.PIPE, "text": True}
    runs: list[subprocess.Popen[str]] = []
    outputs: list[tuple[str, str]] = []
    try:
        for i in range(0, len(SEEDS), at_once):
            batch = [subprocess.Popen([*base, "--seed", str(s)], **pipes) for s in SEEDS[i : i + at_once]]
            runs += batch
            outputs += [p.communicate(timeout=240) for p in batch]
    finally:
        for p in runs:
            if p.poll() is None:
                p.kill()
    for seed, p, (out, err) in zip(SEEDS, runs, outputs, strict=True):
        assert p.returncode == 0, (seed, err[-2000:])
        summary = strict_loads(out.strip().splitlines()[-1])
        assert summary["seed"] == seed and summary["robots"] == 10 and summary["sim_seconds"] >= 600
        assert summary["camera_frames"] > 0 and summary["sync_timeouts"] == 0
        for key in ("landmark_range_err_m", "landmark_bearing_err_deg"):
            assert summary[key] is None or math.isfinite(summary[key]), (seed, key, summary[key])
