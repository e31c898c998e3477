"""The wheel is a working peglab: built, installed into a fresh venv, run from an empty folder as `peglab`."""

from __future__ import annotations

import json
import os
import site
import subprocess
import sys
import venv
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
FAST = ["env.train_horizon=256", "env.test_horizon=512", "scale.episodes=16", "scale.checkpoint_marks=[16]",
        "scale.eval_marks=[16]", "scale.eval_trajectories=16", "audit.samples=500", "progress=none"]


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    """A fresh venv holding only the built wheel; the pinned dependencies (torch, torchrl, hydra, ...) come from
    this interpreter's site-packages through a .pth file, as 'already present' (nothing is downloaded)."""
    tmp = tmp_path_factory.mktemp("install")
    wheels = tmp / "wheels"
    build = subprocess.run([sys.executable, "-m", "pip", "wheel", str(ROOT), "--no-deps", "--no-build-isolation",
                            "-w", str(wheels), "-q"], capture_output=True, text=True, timeout=600)
    assert build.returncode == 0, build.stderr[-3000:]
    assert "absent from the `packages` configuration" not in build.stderr  # a silent install
    (wheel,) = wheels.glob("peglab-*.whl")
    env_dir = tmp / "venv"
    venv.EnvBuilder(with_pip=False).create(env_dir)
    python = env_dir / "bin" / "python"
    purelib = subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                             capture_output=True, text=True, check=True).stdout.strip()
    deps = [p for p in site.getsitepackages() if Path(p).is_dir()]
    Path(purelib, "peglab_test_deps.pth").write_text("\n".join(deps) + "\n")
    inst = subprocess.run([sys.executable, "-m", "pip", "--python", str(python), "install", "--no-deps",
                           "--no-index", "-q", str(wheel)], capture_output=True, text=True, timeout=600)
    assert inst.returncode == 0, inst.stderr[-3000:]
    return env_dir


def run(env_dir: Path, cwd: Path, *args: str) -> subprocess.CompletedProcess:
    clean = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    return subprocess.run([str(env_dir / "bin" / "peglab"), *args], cwd=cwd, capture_output=True, text=True,
                          timeout=600, env=clean)


def test_the_installed_wheel_composes_and_runs_a_cell_from_an_empty_folder(installed, tmp_path):
    where = subprocess.run([str(installed / "bin" / "python"), "-c", "import peglab; print(peglab.__file__, "
                            "peglab.conf_dir())"], cwd=tmp_path, capture_output=True, text=True, check=True)
    module, conf = where.stdout.split()
    assert Path(module).is_relative_to(installed) and Path(conf).is_relative_to(installed)  # not the checkout

    shipped = sorted(str(p.relative_to(conf)) for p in Path(conf).rglob("*.yaml"))
    assert shipped == sorted(str(p.relative_to(ROOT / "conf")) for p in (ROOT / "conf").rglob("*.yaml"))
    shown = run(installed, tmp_path, "--cfg", "job", "net=64")
    assert shown.returncode == 0, shown.stderr
    cfg = yaml.safe_load(shown.stdout)
    assert cfg["algo"]["name"] == "ppo_tc" and cfg["net"]["actor"] == 64 and cfg["env"]["train_horizon"] == 4000

    cell = run(installed, tmp_path, *FAST)
    assert cell.returncode == 0, cell.stderr[-3000:]
    (done,) = tmp_path.glob("outputs/default/tiny/*/DONE")
    prov = json.loads((done.parent / "provenance.json").read_text())
    assert prov["status"] == "done" and prov["packages"]["peglab"] == "0.1.0"

    status = run(installed, tmp_path, "aggregate", "outputs/default/tiny")
    assert status.returncode == 0, status.stderr[-3000:]
    assert (tmp_path / "outputs" / "default" / "tiny" / "report" / "report.md").exists()


def test_the_troubleshooting_case_of_a_folder_named_peglab_beside_the_notebook(tmp_path):
    """README, Troubleshooting: started beside a folder named `peglab` (the clone, seen from its parent), `import
    peglab` finds that folder as a namespace package (no `run`); started inside the clone it finds the package."""
    (tmp_path / "peglab").mkdir()
    probe = "import peglab; print(getattr(peglab, '__file__', None), hasattr(peglab, 'run'))"
    clean = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    beside = subprocess.run([sys.executable, "-c", probe], cwd=tmp_path, capture_output=True, text=True, env=clean)
    inside = subprocess.run([sys.executable, "-c", probe], cwd=ROOT, capture_output=True, text=True, env=clean)
    assert beside.stdout.split() == ["None", "False"], beside.stderr
    assert inside.stdout.split() == [str(ROOT / "peglab" / "__init__.py"), "True"], inside.stderr
    assert "Start Jupyter or the script inside the clone" in (ROOT / "README.md").read_text()
