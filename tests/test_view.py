"""The 3D view: scene.html of a real run folder (offline, the robot and the lab drawn, every motion
animated at the journal's pace), ``bt-lab view`` exit codes, and the live meshcat view bound to 127.0.0.1."""

import base64
import hashlib
import io
import json
import math
import os
import re
import shutil
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from bt_lab.cli import main
from bt_lab.config.lab import default_lab_path, load_lab
from bt_lab.robot import Panda
from bt_lab.run import view
from bt_lab.run.journal import read_journal
from bt_lab.run.session import RunOptions, run_protocol

ROOT = Path(__file__).resolve().parents[1]
PANDA_MESHES = [f"panda_link{i}_0" for i in range(8)] + ["panda_hand_0", "panda_leftfinger_0", "panda_rightfinger_0"]


@pytest.fixture(scope="module")
def ppp_run(tmp_path_factory):
    outcome, folder = run_protocol(RunOptions(protocol=str(ROOT / "trees" / "pick_pour_place.yaml"),
                                              out=str(tmp_path_factory.mktemp("view") / "ppp"), quiet=True),
                                   out=io.StringIO(), err=io.StringIO())
    assert outcome.status == "success", outcome.reason
    return folder


@pytest.fixture(scope="module")
def scene(ppp_run):
    path = view.write_scene(ppp_run)
    manifest, commands = view.read_scene_commands(path)
    return path, manifest, commands


def journal_motions(folder):
    """(motion_path event, its action_finished event, joint path) per motion, straight from the files."""
    events = read_journal(folder)
    out = []
    for i, ev in enumerate(events):
        if ev["event"] == "motion_path":
            end = next(e for e in events[i + 1:] if e["event"] == "action_finished"
                       and e["action_id"] == ev["action_id"])
            path = np.loadtxt(folder / ev["file"], delimiter=",", skiprows=1, ndmin=2)
            out.append((ev, end, path))
    return out


def expected_frames(folder, fps=view.FRAME_RATE):
    """(frames per motion, first frame of each motion) from the journal's durations."""
    counts = [math.ceil((end["time"] - ev["time"]) * fps - 1e-9) + 1 for ev, end, _ in journal_motions(folder)]
    gap = round(view.GAP_S * fps)
    starts = [0]
    for n in counts[:-1]:
        starts.append(starts[-1] + n - 1 + gap)
    return counts, starts


def animation_tracks(commands):
    anim = [c for c in commands if c["type"] == "set_animation"]
    assert len(anim) == 1
    return {a["path"]: {t["name"]: t["keys"] for t in a["clip"]["tracks"]} for a in anim[0]["animations"]}


def key_at(keys, frame):
    (value,) = [k["value"] for k in keys if k["time"] == frame]
    return np.array(value)


# -- scene.html ------------------------------------------------------------------------------------------

def test_scene_is_a_self_contained_page(scene):
    path, manifest, commands = scene
    text = path.read_text(encoding="utf-8")
    assert path.name == "scene.html" and path.stat().st_size > 1_000_000
    links = re.findall(r"""\b(?:src|href)\s*=\s*["']?([^"'\s>]*)""", text, re.I)
    assert not [u for u in links if re.match(r"(https?:)?//", u, re.I)], links
    assert not re.search(r"<script[^>]*\bsrc\b|<link\b|@import", text, re.I)
    # The only absolute URLs in the page are XML namespace names inside meshcat's bundle (never fetched).
    assert set(re.findall(r"https?://[^\s\"'<>)]+", text)) <= {"http://www.w3.org/1999/xhtml",
                                                                "http://www.w3.org/2000/svg"}
    assert "MeshCat.Viewer" in text and "handle_command_bytearray" in text
    assert "compressed" in re.search(r"<title>(.*?)</title>", text).group(1)


def test_scene_draws_the_panda_and_every_lab_object(scene, ppp_run):
    _, manifest, commands = scene
    objects = {c["path"] for c in commands if c["type"] == "set_object"}
    for mesh in PANDA_MESHES:
        assert f"/meshcat/panda/visuals/{mesh}" in objects
    dae = [c for c in commands if c["type"] == "set_object" and c["path"].startswith("/meshcat/panda/")]
    assert all(c["object"]["object"]["format"] == "dae" for c in dae)  # the URDF's visual meshes
    lab = load_lab(read_journal(ppp_run)[0]["lab"])
    transforms = {c["path"]: np.array(c["matrix"]).reshape(4, 4).T for c in commands if c["type"] == "set_transform"}
    for name, obj in lab.objects.items():
        assert f"/meshcat/lab/{name}/part0" in objects
        assert f"/meshcat/lab_labels/{name}" in objects
        np.testing.assert_allclose(transforms[f"/meshcat/lab/{name}"], obj.pose, atol=1e-9)
    assert "/meshcat/bench" in objects
    assert manifest["objects"] == sorted(lab.objects)


def test_animation_plays_every_motion_at_the_journal_pace(scene, ppp_run):
    _, manifest, commands = scene
    tracks = animation_tracks(commands)
    counts, starts = expected_frames(ppp_run)
    assert len(counts) == 3
    for mesh in PANDA_MESHES:
        keys = tracks[f"/meshcat/panda/visuals/{mesh}"]
        assert len(keys[".position"]) == len(keys[".quaternion"]) == sum(counts)
        times = [k["time"] for k in keys[".position"]]
        assert times == sorted(set(times))
    assert [m["frames"] for m in manifest["motions"]] == counts
    panda = Panda()
    link7 = tracks["/meshcat/panda/visuals/panda_link7_0"][".position"]
    for (_ev, _, path), n, start in zip(journal_motions(ppp_run), counts, starts):
        np.testing.assert_allclose(key_at(link7, start), panda.frame_pose(path[0], "panda_link7")[:3, 3], atol=1e-6)
        np.testing.assert_allclose(key_at(link7, start + n - 1), panda.frame_pose(path[-1], "panda_link7")[:3, 3],
                                   atol=1e-6)
    # the arm moves during a motion (the pour's middle is far from both its ends)
    mid = key_at(link7, starts[1] + counts[1] // 2)
    assert np.linalg.norm(mid - key_at(link7, starts[1])) > 0.02


def test_fingers_close_on_the_pick_and_open_on_the_place(scene, ppp_run):
    _, _, commands = scene
    tracks = animation_tracks(commands)
    counts, starts = expected_frames(ppp_run)
    left = tracks["/meshcat/panda/visuals/panda_leftfinger_0"][".position"]
    right = tracks["/meshcat/panda/visuals/panda_rightfinger_0"][".position"]
    def gap(frame):
        return float(np.linalg.norm(key_at(left, frame) - key_at(right, frame)))
    open_gap = gap(0)
    assert gap(starts[0] + counts[0] - 1) < open_gap - 0.07  # 0.08 m apart open, touching closed
    assert gap(starts[2] + counts[2] - 1) == pytest.approx(open_gap, abs=1e-6)


def test_the_beaker_travels_with_the_gripper(scene, ppp_run):
    _, manifest, commands = scene
    assert manifest["carried"] == ["beaker_pick"]
    keys = animation_tracks(commands)["/meshcat/lab/beaker_pick"][".position"]
    home = load_lab(default_lab_path()).objects["beaker_pick"].position
    counts, starts = expected_frames(ppp_run)
    np.testing.assert_allclose(key_at(keys, 0), home, atol=1e-9)
    assert np.linalg.norm(key_at(keys, starts[1] + counts[1] // 2) - home) > 0.1  # over the flask
    assert np.linalg.norm(key_at(keys, starts[2] + counts[2] - 1) - home) < 0.02  # put back


def test_scene_loader_script_unpacks_every_command_in_node(scene, tmp_path):
    node = shutil.which("node")
    if node is None:
        pytest.skip("node is not installed: the page's loader script cannot be run outside a browser here")
    path, _, _ = scene
    script = tmp_path / "run_loader.js"
    script.write_text(NODE_LOADER, encoding="utf-8")
    r = subprocess.run([node, str(script), str(path)], capture_output=True, text=True, timeout=120)
    if r.returncode != 0 and "DecompressionStream" in r.stderr:
        pytest.skip(f"this node has no DecompressionStream: {r.stderr.strip()[:200]}")
    assert r.returncode == 0, r.stderr
    result = json.loads(r.stdout)
    text = path.read_text(encoding="utf-8")
    packed = json.loads(re.search(r'id="bt-lab-commands">(.*?)</script>', text, re.S).group(1))
    import gzip

    expected = [hashlib.sha256(gzip.decompress(base64.b64decode(c))).hexdigest() for c in packed]
    assert result["digests"] == expected
    assert result["status"] == ""


NODE_LOADER = r"""
// scene.html's own loader script run against a stand-in viewer: one digest per command it hands over.
const fs = require("fs");
const crypto = require("crypto");
const text = fs.readFileSync(process.argv[2], "utf8");
function block(id) {
  return text.match(new RegExp('<script type="application/json" id="' + id + '">([\\s\\S]*?)</script>'))[1];
}
const loader = [...text.matchAll(/<script>([\s\S]*?)<\/script>/g)].map(m => m[1])
  .find(s => s.includes("btLabLoad = function"));
const elements = {"bt-lab-commands": {textContent: block("bt-lab-commands")},
                  "bt-lab-manifest": {textContent: block("bt-lab-manifest")},
                  "bt-lab-status": {textContent: "loading"}, "bt-lab-now": {textContent: ""}};
global.document = {getElementById: id => elements[id]};
global.window = global;
global.setInterval = () => 0;
eval(loader);
const digests = [];
window.btLabLoad({handle_command_bytearray: u8 => digests.push(crypto.createHash("sha256").update(u8).digest("hex"))})
  .then(() => console.log(JSON.stringify({status: elements["bt-lab-status"].textContent, digests})));
"""


def test_a_stopped_motion_is_cut_where_the_journal_ended_it():
    panda = Panda()
    path = np.linspace(panda.q_ready, panda.q_ready + np.array([0.5, 0.3, 0, -0.3, 0, 0.4, 0]), 40)
    whole = view.RunMotion(0, "a", "f", path, [], "pick", "x", 10.0, None, None)
    full = view.motion_frames(panda, whole)
    assert full.duration_s > 1.0
    np.testing.assert_allclose(full.q[-1], path[-1])
    stopped = view.RunMotion(0, "a", "f", path, [], "pick", "x", 10.0, 10.6, False)
    cut = view.motion_frames(panda, stopped)
    assert len(cut.q) == math.ceil(0.6 * view.FRAME_RATE) + 1 and cut.duration_s == pytest.approx(0.6)
    assert np.linalg.norm(cut.q[-1] - path[-1]) > 0.1
    slow = view.RunMotion(0, "a", "f", path, [], "pick", "x", 10.0, 10.0 + 2 * full.duration_s, True)
    stretched = view.motion_frames(panda, slow)
    assert len(stretched.q) == math.ceil(2 * full.duration_s * view.FRAME_RATE - 1e-9) + 1
    np.testing.assert_allclose(stretched.q[-1], path[-1])
    # stretched twice as long: at frame 2k it is where the plain law is at frame k
    np.testing.assert_allclose(stretched.q[20], full.q[10], atol=1e-9)


def test_each_motion_ends_at_its_own_finish_unless_a_motion_or_a_resume_comes_first(tmp_path):
    """``read_motions`` pairs a ``motion_path`` with its action's ``action_finished`` (ok as written, true
    when the line has none); the next motion or a resume, before it, leaves its end unknown."""
    motions = tmp_path / "data" / "motions"
    motions.mkdir(parents=True)
    lines = [{"time": 1.0, "event": "run_started", "protocol": "p.yaml"}]
    for n, aid in enumerate(["root/0", "root/1", "root/2", "root/3", "root/4"], start=1):
        (motions / f"{n:04d}.csv").write_text("q1,q2,q3,q4,q5,q6,q7\n" + "0,0,0,-1.5,0,1.5,0.7\n" * 2)
        lines.append({"time": 10.0 * n, "event": "motion_path", "action_id": aid, "file": f"data/motions/{n:04d}.csv",
                      "rows": 2, "events": [[1, "close"]] if n == 1 else [], "skill": "pick", "object": "vial_a"})
        finish = {"time": 10.0 * n + 2.5, "event": "action_finished", "action_id": aid, "kind": "motion"}
        if n == 1:
            lines += [{"time": 11.0, "event": "action_finished", "action_id": "root/9", "kind": "motion", "ok": False},
                      dict(finish, ok=True)]
        elif n == 2:
            lines.append(dict(finish, ok=False, reason="stopped"))
        elif n == 3:
            lines.append({"time": 31.0, "event": "run_resumed", "from_time": 30.0})
        elif n == 5:
            lines.append(finish)  # no ok: a hand-written journal
    (tmp_path / "journal.jsonl").write_text("".join(json.dumps(line) + "\n" for line in lines))
    got = [(m.index, m.action_id, m.start_s, m.end_s, m.ok, m.events, m.skill) for m in view.read_motions(tmp_path)]
    assert got == [(0, "root/0", 10.0, 12.5, True, [(1, "close")], "pick"),
                   (1, "root/1", 20.0, 22.5, False, [], "pick"),
                   (2, "root/2", 30.0, None, None, [], "pick"),  # a resume came first
                   (3, "root/3", 40.0, None, None, [], "pick"),  # the next motion came first
                   (4, "root/4", 50.0, 52.5, True, [], "pick")]


# -- bt-lab view ------------------------------------------------------------------------------------------

def run_view(*argv):
    out, err = io.StringIO(), io.StringIO()
    code = main(["view", *argv], out=out, err=err)
    return code, out.getvalue(), err.getvalue()


def test_view_command_exit_codes(ppp_run, tmp_path):
    code, _, err = run_view(str(tmp_path / "nowhere"))
    assert code == 2 and "not a directory" in err and "Traceback" not in err
    code, _, err = run_view(str(tmp_path))
    assert code == 2 and "not a run folder" in err
    idle = tmp_path / "idle"
    idle.mkdir()
    (idle / "journal.jsonl").write_text(json.dumps({"time": 0, "event": "run_started", "lab": default_lab_path()})
                                        + "\n")
    code, _, err = run_view(str(idle))
    assert code == 2 and "no motions" in err
    assert not (idle / "scene.html").exists()

    run = tmp_path / "copy"
    shutil.copytree(ppp_run, run, ignore=shutil.ignore_patterns("scene.html"))
    code, out, err = run_view(str(run))
    assert code == 0, err
    scene = run / "scene.html"
    assert out.strip() == str(scene) and scene.is_file()
    made = scene.stat().st_mtime_ns
    assert run_view(str(run))[0] == 0 and scene.stat().st_mtime_ns == made  # up to date: left alone
    later = time.time() + 5
    os.utime(run / "journal.jsonl", (later, later))
    assert run_view(str(run))[0] == 0 and scene.stat().st_mtime_ns != made  # stale: written again

    broken = tmp_path / "broken"
    shutil.copytree(ppp_run, broken)
    (broken / "data" / "motions" / "0001.csv").write_text("q1,q2,q3,q4,q5,q6,q7\n0,0,zero,0,0,0,0\n")
    code, _, err = run_view(str(broken), "--force")
    assert code == 2 and "0001.csv:2:" in err


# -- the live view ----------------------------------------------------------------------------------------

def listening(port):
    """Local addresses (ip, family) of the LISTEN sockets on ``port`` (from /proc/net/tcp*)."""
    found = []
    for name, family in (("/proc/net/tcp", 4), ("/proc/net/tcp6", 6)):
        if not os.path.exists(name):
            continue
        for line in Path(name).read_text().splitlines()[1:]:
            fields = line.split()
            local, state = fields[1], fields[3]
            address, hex_port = local.split(":")
            if state == "0A" and int(hex_port, 16) == port:
                if family == 4:
                    ip = ".".join(str(b) for b in bytes.fromhex(address)[::-1])
                else:
                    ip = address
                found.append((ip, family))
    return found


def scene_of_server(zmq_url):
    """The meshcat server's current scene, decoded (its get_scene answer)."""
    import umsgpack
    import zmq

    sock = zmq.Context.instance().socket(zmq.REQ)
    sock.setsockopt(zmq.RCVTIMEO, 5000)
    sock.setsockopt(zmq.LINGER, 0)
    sock.connect(zmq_url)
    try:
        sock.send(b"get_scene")
        page = sock.recv().decode("utf-8")
    finally:
        sock.close(0)
    return [umsgpack.unpackb(base64.b64decode(b)) for b in
            re.findall(r'data:application/octet-binary;base64,([A-Za-z0-9+/=]+)', page)]


def test_live_view_serves_on_loopback_and_moves_the_arm():
    if not os.path.exists("/proc/net/tcp"):
        pytest.skip("no /proc/net/tcp here to read the listening sockets from")
    live = view.LiveView(load_lab(default_lab_path()), warn=lambda text: None)
    url = live.start()
    if url is None:
        pytest.skip(f"meshcat's server cannot start in this sandbox: {live.error}")
    try:
        web_port = int(re.match(r"http://127\.0\.0\.1:(\d+)/static/$", url).group(1))
        zmq_port = int(live.zmq_url.rsplit(":", 1)[1])
        for port in (web_port, zmq_port):
            sockets = listening(port)
            assert sockets and all(s == ("127.0.0.1", 4) for s in sockets), (port, sockets)
        panda = Panda()
        q = panda.q_ready + np.array([0.3, -0.2, 0.1, 0.2, 0.0, 0.1, -0.4])
        live.show(q, 12.5, gripper_width=0.02)
        live.flush()
        transforms = {c["path"]: np.array(c["matrix"]).reshape(4, 4).T
                      for c in scene_of_server(live.zmq_url) if c["type"] == "set_transform"}
        np.testing.assert_allclose(transforms["/meshcat/panda/visuals/panda_link7_0"][:3, 3],
                                   panda.frame_pose(q, "panda_link7")[:3, 3], atol=1e-6)
        assert "/meshcat/lab/flask" in transforms and live.last_time == 12.5
        pid = live.server_pid
    finally:
        live.close()
    assert not live.running
    assert not os.path.exists(f"/proc/{pid}")  # stopped and reaped
    assert listening(web_port) == []
    live.show(panda.q_ready, 13.0)  # after close: a no-op, not an error
    live.close()


def test_live_view_that_cannot_start_lets_the_run_go_on():
    messages = []
    live = view.LiveView(None, start_timeout_s=0.0, warn=messages.append)
    assert live.start() is None
    assert "could not start" in live.error and "did not start within" in live.error
    assert messages and "goes on without it" in messages[0]
    assert live.server_pid is not None and not os.path.exists(f"/proc/{live.server_pid}")
    live.show(np.zeros(7), 1.0)
    live.close()


# -- the time law and the templates ----------------------------------------------------------------------

def test_the_view_plays_a_motion_on_the_trajectory_the_simulated_arm_executes():
    from bt_lab.robot.backends.sim import SimulatedRobot
    from bt_lab.robot.timelaw import trajectory

    panda = Panda()
    arm = SimulatedRobot(panda)
    assert view.simulated_arm_defaults() == {"speed_scale": arm.speed_scale, "tool_speed": arm.tool_speed,
                                             "gripper_time_s": arm.gripper_time_s}
    path = np.linspace(panda.q_ready, panda.q_ready + np.array([0.5, 0.3, 0, -0.3, 0, 0.4, 0]), 40)
    traj = trajectory(path, speed_scale=arm.speed_scale, events=[(20, "close")], robot=panda,
                      tool_speed=arm.tool_speed)
    frames = view.motion_frames(panda, view.RunMotion(0, "a", "f", path, [(20, "close")], "pick", "x", 0.0,
                                                      None, None))
    assert frames.duration_s == pytest.approx(traj.duration + arm.gripper_time_s, abs=1e-9)
    stop = traj.time_at_row(20)
    for k in (3, 9):  # before the gripper event: the trajectory's own pose at that time
        assert k / view.FRAME_RATE < stop
        np.testing.assert_allclose(frames.q[k], traj.q_at(k / view.FRAME_RATE), atol=1e-9)
    k = int(math.ceil((stop + arm.gripper_time_s) * view.FRAME_RATE)) + 2  # after it: shifted by the grip
    np.testing.assert_allclose(frames.q[k], traj.q_at(k / view.FRAME_RATE - arm.gripper_time_s), atol=1e-9)
    # the run's own simulated arm ends each motion where the view does
    clock_motion = view.RunMotion(0, "a", "f", path, [(20, "close")], "pick", "x", 0.0,
                                  traj.duration + arm.gripper_time_s, True)
    same = view.motion_frames(panda, clock_motion)
    np.testing.assert_allclose(same.q, frames.q, atol=1e-9)


def test_the_page_is_built_from_the_package_templates(scene):
    from importlib import resources

    path, _, _ = scene
    text = path.read_text(encoding="utf-8")
    templates = resources.files("bt_lab.run").joinpath("templates")
    loader = templates.joinpath("view_loader.js").read_text(encoding="utf-8")
    assert loader.strip() in text and "btLabLoad = function" in loader
    page = templates.joinpath("view.html").read_text(encoding="utf-8")
    assert "${meshcat_js}" in page and "${" not in text.replace(loader, "")[:2000]
