"""End to end against franky-sim: the unmodified franky library drives a MuJoCo FR3 that speaks the libfranka
network protocol on a loopback address, and the shipped trees run to success with the simulated bench around it.

Each test session's franky-sim listens on its own random loopback address (``HOST``, 127.x.y.z; nothing
else listening there) and the runs use devices/franka_sim_lab.yaml with that host (``LAB``, a copy): two
sessions on one machine (parallel CI jobs, several worktrees) would otherwise share one server on
127.0.0.1:1337, and each run would drive the other's arm.

franky-sim runs in real time, so these tests take a minute or two of wall time. Without franky-sim and
franky-control installed (``pip install "bt-lab[franka-sim]"``; ``.ci/run`` installs them) they skip.
"""

from __future__ import annotations

import atexit
import json
import os
import random
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

pytest.importorskip("franky", reason="franky-control is not installed (pip install 'bt-lab[franka-sim]')")
pytest.importorskip("franky_sim", reason="franky-sim is not installed (pip install 'bt-lab[franka-sim]')")
pytest.importorskip("mujoco", reason="franky-sim's MuJoCo simulator is not installed")

ROOT = Path(__file__).resolve().parent.parent
SHIPPED_LAB = ROOT / "devices" / "franka_sim_lab.yaml"
LIBFRANKA_PORT = 1337  # the robot's TCP command port


def _answers(host: str, port: int) -> bool:
    try:
        with socket.create_connection((host, port), timeout=0.2):
            return True
    except OSError:
        return False


def _free_loopback_host() -> str:
    rng = random.Random(os.getpid() ^ time.time_ns())
    for _ in range(100):
        host = f"127.{rng.randint(1, 254)}.{rng.randint(0, 255)}.{rng.randint(1, 254)}"
        if not _answers(host, LIBFRANKA_PORT):
            return host
    raise RuntimeError("no free loopback address for franky-sim")


def _lab_copy(host: str) -> Path:
    text = SHIPPED_LAB.read_text()
    assert "  host: 127.0.0.1\n" in text
    folder = Path(tempfile.mkdtemp(prefix="franky-sim-lab-"))
    atexit.register(shutil.rmtree, folder, True)
    lab = folder / SHIPPED_LAB.name
    lab.write_text(text.replace("  host: 127.0.0.1\n", f"  host: {host}\n", 1))
    return lab


HOST = _free_loopback_host()
LAB = _lab_copy(HOST)


def _wait_for_port(port: int, limit_s: float, proc) -> None:
    deadline = time.monotonic() + limit_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"franky-sim exited with {proc.returncode}: {proc.stdout.read()}")
        if _answers(HOST, port):
            return
        time.sleep(0.2)
    raise RuntimeError(f"franky-sim did not answer on {HOST} in time")


@pytest.fixture(scope="module")
def franky_sim():
    exe = shutil.which("franky-sim") or str(Path(sys.executable).parent / "franky-sim")
    assert not _answers(HOST, LIBFRANKA_PORT), f"something already listens on {HOST}:{LIBFRANKA_PORT}"
    proc = subprocess.Popen([exe, "-s", "mujoco", "--hostname", HOST], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    try:
        _wait_for_port(LIBFRANKA_PORT, 60.0, proc)
        yield proc
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def _run(tree: str, out: Path) -> dict:
    result = subprocess.run([sys.executable, "-m", "bt_lab.cli", "run", str(ROOT / "trees" / tree), "--lab", str(LAB),
                             "--out", str(out), "--quiet"], capture_output=True, text=True, timeout=600,
                            cwd=ROOT, env={**os.environ})
    assert result.returncode == 0, result.stdout + result.stderr
    return json.loads((out / "summary.json").read_text())


def _journal(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / "journal.jsonl").read_text().splitlines()]


def test_pick_pour_place_runs_to_success_against_franky_sim(franky_sim, tmp_path):
    summary = _run("pick_pour_place.yaml", tmp_path / "ppp")
    assert summary["status"] == "success"
    assert summary["results"]["motions"] == {**summary["results"]["motions"], "finished": 3, "failed": 0}
    events = _journal(tmp_path / "ppp")
    started = [e for e in events if e["event"] == "run_started"][0]
    assert started["lab"].endswith("franka_sim_lab.yaml")
    # franky-sim starts at (0, 0, 0, -1.57, 0, 1.57, 0.785): the run first went to the start joints.
    moved = [e for e in events if e["event"] == "moved_to_start"]
    assert moved and abs(moved[0]["q_from"][3] + 1.57) < 0.05
    world = json.loads((tmp_path / "ppp" / "sim_state.json").read_text())
    assert world["things"]["beaker"]["at"] == "beaker_pick" and world["held"] is None  # carried and put back


def test_magnetite_runs_to_success_against_franky_sim(franky_sim, tmp_path):
    summary = _run("magnetite.yaml", tmp_path / "mag")
    assert summary["status"] == "success"
    assert summary["results"]["motions"]["failed"] == 0
    world = json.loads((tmp_path / "mag" / "sim_state.json").read_text())
    # The world followed the arm franky reported: the FeSO4 dispensed into the held beaker was poured
    # into the flask, and the beaker went back empty.
    assert world["things"]["flask"]["contents"]["FeSO4"] > 90.0
    assert not world["things"]["beaker"]["contents"] and world["things"]["beaker"]["at"] == "beaker_pick"



def test_a_protocol_refused_by_pre_flight_never_moves_the_arm(franky_sim, tmp_path):
    """Pre-flight runs before the move to the start joints (and plans from those joints, not from where
    franky-sim left the arm): a collision refuses the run with the arm where it stood."""
    text = LAB.read_text()
    assert "\nlabware:\n" in text
    lab = tmp_path / "lab.yaml"
    lab.write_text(text.replace("\nlabware:\n", "\nlabware:\n  wall: {kind: box, position: [0.465, 0.175, 0.0], "
                                "size: [0.02, 0.25, 0.35]}\n", 1))
    out = tmp_path / "refused"
    r = subprocess.run([sys.executable, "-m", "bt_lab.cli", "run", str(ROOT / "trees" / "pick_pour_place.yaml"),
                        "--lab", str(lab), "--out", str(out), "--quiet"], capture_output=True, text=True,
                       timeout=600, cwd=ROOT)
    assert r.returncode == 2, r.stdout + r.stderr
    assert "hits wall" in r.stderr and "Traceback" not in r.stderr
    events = _journal(out)
    assert not [e for e in events if e["event"] == "moved_to_start"]
    refused = [e for e in events if e["event"] == "preflight" and not e["ok"]]
    assert refused and all(e["failure"] == "collision" and "wall" in e["message"] for e in refused)
    assert all(e["ok"] or e["failure"] == "collision" for e in events if e["event"] == "preflight")
