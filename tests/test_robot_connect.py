"""A real-protocol arm that does not answer: the run fails with a message that says where and what to do,
no traceback, and the bench left safe (nothing was moved)."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from bt_lab.robot import FrankyRobot, PandaPythonRobot, RobotError

ROOT = Path(__file__).resolve().parent.parent


class _Refusing:
    """A vendor module whose robot connection is refused, as libfranka's is when nothing listens."""

    class NetworkException(RuntimeError):
        pass

    class RealtimeConfig:
        Enforce, Ignore = "enforce", "ignore"

    def Robot(self, host, realtime_config=None):  # noqa: N802 - the vendor's name
        raise self.NetworkException("libfranka: Connection to FCI refused. Please install FCI feature or enable "
                                    "FCI mode in Desk.")

    Panda = Robot


@pytest.mark.parametrize("host, hint", [("127.0.0.1", "franky-sim -s mujoco --hostname 127.0.0.1"),
                                        ("172.16.0.2", "FCI")])
def test_franky_that_cannot_connect_says_where_and_what_to_do(host, hint):
    with pytest.raises(RobotError) as err:
        FrankyRobot(host, franky_module=_Refusing(), realtime="ignore")
    text = str(err.value)
    assert f"cannot connect to the arm at {host}" in text
    assert "NetworkException: libfranka: Connection to FCI refused" in text  # the library's own words too
    assert hint in text


def test_panda_python_that_cannot_connect_says_where():
    with pytest.raises(RobotError, match=r"cannot connect to the arm at 172\.16\.0\.2 .*Connection to FCI refused"):
        PandaPythonRobot("172.16.0.2", panda_py_module=_Refusing())


def test_a_run_with_no_franky_sim_listening_fails_clearly_and_safe(tmp_path):
    pytest.importorskip("franky", reason="franky-control is not installed (pip install 'bt-lab[franka-sim]')")
    text = (ROOT / "devices" / "franka_sim_lab.yaml").read_text()
    assert "host: 127.0.0.1" in text
    lab = tmp_path / "lab.yaml"
    lab.write_text(text.replace("host: 127.0.0.1", "host: 127.0.0.3"))  # loopback, and nothing listens there
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "bt_lab.cli", "run", "trees/pick_pour_place.yaml", "--lab", str(lab),
                        "--out", str(out), "--quiet"], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert r.returncode == 1, r.stdout + r.stderr
    assert "Traceback" not in r.stdout + r.stderr
    assert "cannot connect to the arm at 127.0.0.3" in r.stdout
    assert "franky-sim -s mujoco --hostname 127.0.0.3" in r.stdout
    events = [json.loads(line) for line in (out / "journal.jsonl").read_text().splitlines()]
    assert events[-1]["event"] == "safe_state"
    assert not any(e["event"] in ("node_started", "motion_started") for e in events)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "failed" and "cannot connect to the arm" in summary["reason"]
