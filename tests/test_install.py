"""An install that works anywhere: the wheel carries skills/, devices/ and trees/ as package data.

The wheel is built from a copy of this checkout, installed with --no-deps into a fresh venv that sees this
environment's packages (a .pth line: offline and fast), and run from the repository and, after
``bt-lab init``, from a temporary folder, and from a folder that holds nothing of bt-lab's at all.
"""

import json
import shutil
import subprocess
import sys
import sysconfig
import venv
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SKIP = shutil.ignore_patterns(".git", "runs", "build", "dist", "*.egg-info", "__pycache__", "*.pyc", ".hypothesis",
                              ".pytest_cache", "_shipped")


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(bt-lab script, python) of a fresh venv holding the wheel built from this checkout."""
    base = tmp_path_factory.mktemp("install")
    source = base / "source"
    shutil.copytree(ROOT, source, ignore=SKIP)
    build = subprocess.run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "-w", str(base / "dist"),
                            str(source)], capture_output=True, text=True, timeout=900)
    assert build.returncode == 0, build.stderr[-3000:]
    wheel, = (base / "dist").glob("bt_lab-*.whl")
    env = base / "venv"
    venv.EnvBuilder(with_pip=False).create(env)
    python = env / "bin" / "python"
    site = subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                          capture_output=True, text=True, check=True).stdout.strip()
    # this environment's packages (numpy, pinocchio through its own .pth, ...) after the venv's own: the
    # wheel's bt_lab comes first (an editable install's finder there runs after the path's, asserted below)
    Path(site, "zz_outer.pth").write_text(f"import site; site.addsitedir({sysconfig.get_paths()['purelib']!r})\n")
    pip = subprocess.run([sys.executable, "-m", "pip", "--python", str(python), "install", "--quiet", "--no-deps",
                          "--no-index", str(wheel)], capture_output=True, text=True, timeout=300)
    if pip.returncode != 0 and "no such option: --python" in pip.stderr:  # pip < 22.3
        pip = subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-index",
                              "--prefix", str(env), str(wheel)], capture_output=True, text=True, timeout=300)
    assert pip.returncode == 0, pip.stderr[-3000:]
    where = subprocess.run([str(python), "-c", "import bt_lab; print(bt_lab.__file__)"], cwd=base,
                           capture_output=True, text=True, check=True).stdout.strip()
    assert where.startswith(site), where  # the wheel's bt_lab, not this checkout's
    return env / "bin" / "bt-lab", python


def test_the_wheel_carries_the_shipped_folders(installed):
    _, python = installed
    r = subprocess.run([str(python), "-c", "from bt_lab.shipped import shipped_path, checkout_root; "
                        "print(checkout_root()); print(shipped_path('skills')); print(shipped_path('devices'))"],
                       capture_output=True, text=True, check=True, cwd="/")
    root, skills, devices = r.stdout.split()
    assert root == "None" and "_shipped" in skills
    assert sorted(p.name for p in Path(skills).iterdir()) == sorted(p.name for p in (ROOT / "skills").iterdir()
                                                                    if p.is_dir())
    assert (Path(devices) / "sim_lab.yaml").read_bytes() == (ROOT / "devices" / "sim_lab.yaml").read_bytes()
    assert (Path(devices) / "arduino" / "bt_lab_io" / "btio_protocol.cpp").is_file()


def _run(script, *args, cwd):
    return subprocess.run([str(script), *args], cwd=cwd, capture_output=True, text=True, timeout=600)


def test_magnetite_runs_from_the_repository(installed, tmp_path):
    script, _ = installed
    r = _run(script, "run", "trees/magnetite.yaml", "--quiet", "--out", str(tmp_path / "run"), cwd=ROOT)
    assert r.returncode == 0, r.stderr
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["status"] == "success"


def test_init_and_run_from_a_temporary_folder(installed, tmp_path):
    script, _ = installed
    r = _run(script, "init", "proj", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    project = tmp_path / "proj"
    r = _run(script, "run", "trees/magnetite.yaml", "--quiet", cwd=project)
    assert r.returncode == 0, r.stderr
    folder, = (project / "runs").iterdir()
    assert json.loads((folder / "summary.json").read_text())["status"] == "success"
    started = json.loads((folder / "journal.jsonl").read_text().splitlines()[0])
    assert started["lab"] == str(project / "devices" / "sim_lab.yaml")
    # a folder with nothing of bt-lab's: the package data are the default lab and skills
    empty = tmp_path / "elsewhere"
    empty.mkdir()
    r = _run(script, "run", str(project / "trees" / "pick_pour_place.yaml"), "--quiet", "--out", "run", cwd=empty)
    assert r.returncode == 0, r.stderr
    started = json.loads((empty / "run" / "journal.jsonl").read_text().splitlines()[0])
    assert "_shipped" in started["lab"]
    assert _run(script, "init", "proj", cwd=tmp_path).returncode == 2  # not empty any more
