"""Where a junk flood starts to cost an operator's link requests (docs/reliability.md, the flood).

    python benchmarks/bench_link_flood.py [--rates 0,5000,10000,...] [--seconds 5] [--junk random|header]
                                          [--requests 40] [--senders 1] [--code CHECKOUT]

A real agent (``kobot-agent --hal sim``, BEECLUST, the link on 127.0.0.1) runs in its own process.
``--senders`` flood processes send junk datagrams to its link port at each rate in turn, paced in 1 ms
slices: ``random`` junk is random bytes (refused at the first bytes), ``header`` junk has a valid
header (magic, version, kind, sender, the robot's current session, as an eavesdropper on the LAN
would copy it) and a random tag, so each one costs the robot an HMAC.  Meanwhile an operator
process sends ``--requests`` STATUS requests with the project's LinkClient (one every
``--seconds`` / ``--requests`` s, timeout 1 s each) and counts the answers.  A row per rate: the
junk rate reached, the answered fraction, the reply latency (median, max) and how many junk
datagrams the agent counted as rejected (from its last STATUS), so the drain rate.  ``--code``
runs the agent and the operator from another checkout (an older commit, for before/after).

Loopback only, ephemeral ports; the machine's load average is printed, since the flood and the
agent share the CPU with whatever else runs.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

FLOOD = """
import os, socket, sys, time
port, rate, seconds = int(sys.argv[1]), float(sys.argv[2]), float(sys.argv[3])
kind, session = sys.argv[4], sys.argv[5]
sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 22)
addr = ("127.0.0.1", port)
if kind == "header":  # a copied header: version, kind Q, sender, session; random counter, body and tag
    version = int(session.split(":")[0])
    head = b"KL" + bytes((version, ord("Q"), 8)) + b"eavesdrp"
    if version >= 2:
        head += int(session.split(":")[1]).to_bytes(8, "big")
    frames = [head + os.urandom(8) + b'{"cmd":"STOP","to":"r"}' + os.urandom(32) for _ in range(512)]
else:
    frames = [os.urandom(96) for _ in range(512)]
sent, start = 0, time.monotonic()
end = start + seconds
while (now := time.monotonic()) < end:
    due = int((now - start) * rate)
    while sent < due:
        try:
            sock.sendto(frames[sent & 511], addr)
        except OSError:
            pass
        sent += 1
    time.sleep(0.001)
print(sent / (time.monotonic() - start))
"""

OPERATOR = """
import json, statistics, sys, time
from kobot_agent.link import LinkClient, LinkError, load_key
port, n, every = int(sys.argv[2]), int(sys.argv[3]), float(sys.argv[4])
client = LinkClient(load_key(sys.argv[1]), "operator", None)
latencies, last = [], None
for i in range(n):
    t0 = time.monotonic()
    try:
        last = client.request("127.0.0.1", port, "STATUS", timeout=1.0, to="r")
        latencies.append(time.monotonic() - t0)
    except LinkError:
        pass
    time.sleep(max(0.0, every - (time.monotonic() - t0)))
print(json.dumps({"answered": len(latencies), "latencies": latencies,
                  "rejected": last.get("link_rejected") if last else None,
                  "session": last.get("session") if last else None}))
"""


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def operator(env: dict[str, str], key: Path, port: int, n: int, every: float) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-c", OPERATOR, str(key), str(port), str(n), str(every)],
        stdout=subprocess.PIPE,
        text=True,
        env=env,
        cwd=key.parent,  # not this checkout: "python -c" imports from its working directory first
    )


def session_of(env: dict[str, str], key: Path, port: int) -> str:
    """``VERSION:SESSION`` of the running agent, what an eavesdropper reads off any frame."""
    code = (
        "import socket, sys, time\n"
        "from kobot_agent.link import wire\n"
        "from kobot_agent.link import LinkClient, load_key\n"
        "c = LinkClient(load_key(sys.argv[1]), 'spy', None)\n"
        "c.request('127.0.0.1', int(sys.argv[2]), 'STATUS', timeout=2.0, to='r')\n"
        "print(f'{wire.VERSION}:{getattr(c, \"last_session\", 0)}')\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code, str(key), str(port)],
        capture_output=True,
        text=True,
        env=env,
        timeout=30,
        cwd=key.parent,
    )
    return out.stdout.strip() or "1:0"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rates", default="0,5000,10000,20000,40000,80000,160000", help="junk datagrams/s")
    ap.add_argument("--seconds", type=float, default=5.0, help="flood time per rate (default 5)")
    ap.add_argument("--junk", choices=("random", "header"), default="header")
    ap.add_argument("--requests", type=int, default=40, help="operator STATUS requests per rate")
    ap.add_argument("--senders", type=int, default=1, help="flood processes sharing the rate (default 1)")
    ap.add_argument("--code", help="run the agent and the operator from another checkout")
    args = ap.parse_args()
    code = Path(args.code).resolve() if args.code else ROOT
    env = {**os.environ, "PYTHONPATH": str(code)}
    with tempfile.TemporaryDirectory() as tmp:
        key = Path(tmp) / "fleet.key"
        key.write_text(os.urandom(16).hex())
        key.chmod(0o600)
        port = free_port()
        level = "DEBUG" if os.environ.get("BENCH_DEBUG") else "ERROR"
        agent_argv = [sys.executable, "-m", "kobot_agent.cli", "--hal", "sim", "--log-level", level]
        for setting in (
            "robot.id=r",
            "agent.autostart=false",
            "link.enabled=true",
            "link.bind=127.0.0.1",
            f"link.port={port}",
            f"link.key_file={key}",
            f"state.dir={tmp}/state",
        ):
            agent_argv += ["--set", setting]
        log = (Path(tmp) / "agent.log").open("w")
        agent = subprocess.Popen(agent_argv, env=env, cwd=tmp, stderr=log)
        try:
            time.sleep(3.0)  # imports and the backend
            if agent.poll() is not None:
                print((Path(tmp) / "agent.log").read_text()[-2000:], file=sys.stderr)
                return 1
            session = session_of(env, key, port)
            print(
                f"# {code.name or code} agent, {args.junk} junk, {args.requests} STATUS per rate, "
                f"{args.seconds:g} s each; {platform.node()} load {os.getloadavg()[0]:.2f} at start"
            )
            print(f"# python {' '.join(sys.argv)}")
            print("| junk/s asked | junk/s sent | answered | latency median ms | max ms | drained/s |")
            print("| --- | --- | --- | --- | --- | --- |")
            rejected_before = 0
            for rate in (float(r) for r in args.rates.split(",")):
                op = operator(env, key, port, args.requests, args.seconds / args.requests)
                flood_argv = [str(port), str(rate / args.senders), str(args.seconds), args.junk, session]
                floods = [
                    subprocess.Popen(
                        [sys.executable, "-c", FLOOD, *flood_argv], stdout=subprocess.PIPE, text=True
                    )
                    for _ in range(args.senders)
                ]
                sent = sum(float(f.communicate(timeout=args.seconds + 60)[0] or 0.0) for f in floods)
                result = json.loads(op.communicate(timeout=args.seconds + args.requests + 60)[0])
                lat = result["latencies"] or [float("nan")]
                rejected = result["rejected"] if result["rejected"] is not None else rejected_before
                drained = (rejected - rejected_before) / args.seconds
                rejected_before = rejected
                print(
                    f"| {rate:.0f} | {sent:.0f} | {result['answered']}/{args.requests} | "
                    f"{1000 * statistics.median(lat):.1f} | {1000 * max(lat):.1f} | {drained:.0f} |",
                    flush=True,
                )
            print(f"# load average at the end {', '.join(f'{x:.2f}' for x in os.getloadavg())}")
        finally:
            agent.terminate()
            agent.wait(timeout=10)
            log.close()
            if os.environ.get("BENCH_DEBUG"):
                print((Path(tmp) / "agent.log").read_text()[-3000:], file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
