"""A two-node Ray cluster on this machine for one command, in a network namespace of its own.

Run as ``unshare --user --map-root-user --net --pid --fork --mount-proc python
tests/ray_cluster.py -- COMMAND...``: inside, only a loopback interface exists (brought up
here), so every Ray process — a head (``ray start --head``) and a second node (``ray start
--address``), one CPU and an 80 MB object store each — talks over 127.0.0.1 only (Ray
takes a host's outward address otherwise), and when this script, the namespace's first
process, exits, every process in it ends with it. ``{RAY_HEAD}`` in the command's arguments
becomes the head's address; first a line ``nodes: N`` says how many nodes are alive.
"""

from __future__ import annotations

import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

RAY = Path(sys.executable).with_name("ray")


def _started(log: Path, proc: subprocess.Popen[bytes], deadline: float) -> None:
    while "Ray runtime started" not in log.read_text(errors="replace"):
        if proc.poll() is not None or time.monotonic() > deadline:
            sys.exit(f"ray did not start:\n{log.read_text(errors='replace')[-3000:]}")
        time.sleep(0.2)


def main(command: list[str]) -> int:
    from helpcue.viewer.gate import loopback_up

    loopback_up()
    tmp = Path(tempfile.mkdtemp(prefix="hr-", dir="/tmp"))  # Ray's socket paths must stay short
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    common = ["--num-cpus", "1", "--object-store-memory", str(80 * 1024 * 1024), "--disable-usage-stats",
              "--node-ip-address", "127.0.0.1", "--block"]
    procs = []
    try:
        head_log = tmp / "head.log"
        with head_log.open("wb") as log:
            procs.append(subprocess.Popen([str(RAY), "start", "--head", "--port", str(port), "--temp-dir", str(tmp),
                                           "--include-dashboard", "false", *common], stdout=log, stderr=log))
        _started(head_log, procs[0], time.monotonic() + 120)
        node_log = tmp / "node.log"
        with node_log.open("wb") as log:
            procs.append(subprocess.Popen([str(RAY), "start", "--address", f"127.0.0.1:{port}", *common],
                                          stdout=log, stderr=log))
        _started(node_log, procs[1], time.monotonic() + 120)
        address = f"127.0.0.1:{port}"
        count = subprocess.run(
            [sys.executable, "-c", f"import ray; ray.init(address={address!r}, logging_level='ERROR'); "
             "print(sum(1 for n in ray.nodes() if n['Alive']))"],
            capture_output=True, text=True, timeout=120, check=True).stdout.strip().splitlines()[-1]
        print(f"nodes: {count}", flush=True)
        return subprocess.run([a.replace("{RAY_HEAD}", address) for a in command], check=False).returncode
    finally:
        for proc in reversed(procs):
            proc.terminate()
        for proc in reversed(procs):
            try:
                proc.wait(30)
            except subprocess.TimeoutExpired:
                proc.kill()


if __name__ == "__main__":
    args = sys.argv[1:]
    sys.exit(main(args[args.index("--") + 1:] if "--" in args else args))
