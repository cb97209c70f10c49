"""The station against a rehearsal's ground truth: issue 23's end-to-end figures, measured.

    python benchmarks/bench_rehearsal.py [--seeds 4101..4104] [--until 1800] [--speed 20]
                                         [--noise-m 0.002] [--dropout 0.01] [--set station.KEY=V ...]
                                         [--out DIR] [--json]

For each seed: ``kobot-sim serve`` (real-4, RLA, real time at ``--speed``, its NatNet stream with
the given jitter and dropout, the truth in ``--out``), 4 real ``kobot-agent`` processes joined to
it, and ``kobot-arena run --until UNTIL --source natnet://...`` (``align_samples``) starting and
stopping them over the link (the rig of tests/test_arena_rehearsal.py, tests/rehearsal_rig.py).
Per run, and as medians with [min, max] over the seeds:

- ``mad``: mean absolute difference of the station's NAS series and the server's truth (the
  truth sample of the same 10 s slot), ``steady_diff``: |steady NAS - true steady NAS| (the mean
  of the last 100 samples of each), ``exact``: the share of station samples taken on a frame of
  the truth sample's own tick;
- ``t_steady``: the steady state the station marks live (where ``--until steady`` ends), the same
  rule over the truth series (``t_steady_truth``), and the offline MSER-5 reading of the truth
  series (``t_offline``): ``online - offline``, and whether the station's and the truth's agree
  (the rule's minimum is 0.7 of ``--until``: a run shorter than two windows has none);
- the self-reported NAS (from STATUS ``intensity``, polled every ``station.poll_s`` of wall time):
  its mean minus the tracked NAS's (``self_bias``) and its mean absolute difference (``self_mad``);
- the world's late commands per robot-tick, overruns and achieved speed, and the wall time.

The machine's load average before and after is printed: real time on a loaded machine is late.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from rehearsal_rig import Rehearsal, exact_share, last_json, station_vs_truth  # noqa: E402

from tools.arena.steady import SteadyRule, offline_t_steady, online_t_steady  # noqa: E402

WINDOW = 100  # the scenario's nas.steady_samples: the rule's default window
TOL = 0.05


def parse_seeds(text: str) -> list[int]:
    a, sep, b = text.partition("..")
    return list(range(int(a), int(b) + 1)) if sep else [int(s) for s in text.split(",")]


def one_run(tmp: Path, seed: int, args: argparse.Namespace) -> dict[str, Any]:
    os.environ["XDG_STATE_HOME"] = str(tmp / "xdg")
    began = time.monotonic()
    rehearsal = Rehearsal(tmp, seed=seed, speed=args.speed, mocap=(args.noise_m, args.dropout))
    try:
        sets = [a for s in args.overrides for a in ("--set", s)]
        run = subprocess.run(
            rehearsal.arena_cmd("--until", f"{args.until:g}", *sets),
            capture_output=True, text=True, timeout=args.until / args.speed * 4 + 300,
        )  # fmt: skip
        world = rehearsal.finish_world()
    finally:
        rehearsal.close()
    if run.returncode != 0:
        raise SystemExit(f"seed {seed}: kobot-arena exited {run.returncode}: {run.stderr[-2000:]}")
    summary = last_json(run.stdout)
    truth_series = rehearsal.truth_series()
    pairs = station_vs_truth(tmp / "run", truth_series)
    tail = pairs[-WINDOW:]
    truth = [(t, b) for t, _, b in pairs]
    online = summary["t_steady"]
    offline = offline_t_steady(truth, WINDOW)
    not_before = SteadyRule().not_before(0.0, args.until)  # the planned duration is --until
    truth_t_steady = online_t_steady(truth, WINDOW, None, TOL, not_before)
    ticks = max(1, world["ticks"] * 4)
    return {
        "seed": seed,
        "samples": len(pairs),
        "mad": sum(abs(a - b) for _, a, b in pairs) / len(pairs),
        "steady_diff": abs(sum(a for _, a, _ in tail) - sum(b for _, _, b in tail)) / len(tail),
        "nas_steady": summary["nas_steady"],
        "exact": exact_share(tmp / "run", truth_series),
        "t_steady": online,
        "t_steady_truth": truth_t_steady,
        "t_offline": offline,
        "online_minus_offline": None if online is None or offline is None else online - offline,
        "same_t_steady": None if online is None else online == truth_t_steady,
        "self_bias": None
        if summary["nas_self_mean"] is None
        else summary["nas_self_mean"] - summary["nas_mean"],
        "self_mad": summary["nas_self_mean_abs_diff"],
        "late_per_robot_tick": world["late_commands"] / ticks,
        "overruns": world["overruns"],
        "achieved_speed": world["achieved_speed"],
        "bodies_dropped": world.get("mocap", {}).get("bodies_dropped"),
        "wall_s": round(time.monotonic() - began, 1),
    }


def spread(values: list[float]) -> str:
    vals = [v for v in values if v is not None]
    if not vals:
        return "-"
    return f"{statistics.median(vals):.4g} [{min(vals):.4g}, {max(vals):.4g}]"


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", default="4101..4104")
    p.add_argument("--until", type=float, default=1800.0)
    p.add_argument("--speed", type=float, default=20.0)
    p.add_argument("--noise-m", type=float, default=0.0)
    p.add_argument("--dropout", type=float, default=0.0)
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="station.KEY=V")
    p.add_argument("--out", type=Path, help="keep each run's folders here (default: a temporary one)")
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    print(f"load average before: {os.getloadavg()}", file=sys.stderr)
    rows = []
    with tempfile.TemporaryDirectory() as scratch:
        base = args.out or Path(scratch)
        for seed in parse_seeds(args.seeds):
            tmp = base / f"seed-{seed}"
            tmp.mkdir(parents=True, exist_ok=False)
            row = one_run(tmp, seed, args)
            rows.append(row)
            print(json.dumps(row), file=sys.stderr, flush=True)
    print(f"load average after: {os.getloadavg()}", file=sys.stderr)
    keys = [k for k in rows[0] if k not in ("seed", "same_t_steady")]
    within = [r["same_t_steady"] for r in rows if r["same_t_steady"] is not None]
    if args.json:
        print(json.dumps({"runs": rows, "same_t_steady": f"{sum(within)}/{len(within)}"}))
    else:
        for k in keys:
            print(f"{k:>22}: {spread([r[k] for r in rows])}")
        print(f"{'same_t_steady':>22}: {sum(within)}/{len(within)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
