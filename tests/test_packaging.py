"""`pip install` from a built wheel works away from the checkout (issue 9).

The wheel is built from a copy of the sources and installed, without its dependencies, into a
fresh venv; the dependencies come from this venv's site-packages through a ``.pth`` line, which
adds the folder to ``sys.path`` without running the ``.pth`` files in it, so the editable
install of the checkout stays out and ``import deepnoma`` can only find the wheel's copy.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

import deepnoma
from deepnoma.config import available_presets, config_dir

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = {
    "deepnoma-train": "deepnoma.commands.train:cli",
    "deepnoma-evaluate": "deepnoma.commands.evaluate:cli",
    "deepnoma-reproduce": "deepnoma.commands.reproduce:cli",
}


def _run(*args: str | Path, cwd: Path, timeout: float = 120) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "DEEPNOMA_CONFIG_DIR")}
    return subprocess.run(
        [str(a) for a in args], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout
    )


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> dict[str, Path]:
    """Build the wheel from a copy of the sources and install it into a fresh venv."""
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md", "LICENSE"):
        shutil.copy2(ROOT / name, src / name)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    for folder in ("deepnoma", "configs"):
        shutil.copytree(ROOT / folder, src / folder, ignore=ignore)
    pip = (sys.executable, "-m", "pip", "--disable-pip-version-check")
    out = _run(
        *pip,
        "wheel",
        "--no-deps",
        "--no-build-isolation",
        "--no-index",
        "-w",
        "dist",
        "./src",
        cwd=tmp,
    )
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    (wheel,) = (tmp / "dist").glob("deepnoma-*.whl")

    venv = tmp / "venv"
    out = _run(sys.executable, "-m", "venv", "--without-pip", venv, cwd=tmp)
    assert out.returncode == 0, out.stderr
    python = venv / "bin" / "python"
    purelib = _run(
        python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])", cwd=tmp
    )
    site = Path(purelib.stdout.strip())
    (site / "deepnoma-test-deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    out = _run(*pip, "--python", python, "install", "--no-deps", "--no-index", wheel, cwd=tmp)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    work = tmp / "elsewhere"  # a working directory outside the checkout
    work.mkdir()
    return {"wheel": wheel, "venv": venv, "python": python, "site": site, "work": work}


def test_presets_live_at_the_root_of_the_checkout(monkeypatch):
    monkeypatch.delenv("DEEPNOMA_CONFIG_DIR", raising=False)
    assert config_dir() == ROOT / "configs"
    assert Path(deepnoma.__file__).resolve().parent.parent == ROOT
    assert not (ROOT / "deepnoma" / "configs").exists()
    assert {"paper_2uav", "tiny_1uav", "n8_uav"} <= set(available_presets())


def test_the_wheel_holds_the_presets_the_scripts_and_the_license(installed):
    with zipfile.ZipFile(installed["wheel"]) as whl:
        names = set(whl.namelist())
        info = next(n.split("/")[0] for n in names if n.endswith(".dist-info/METADATA"))
        entry_points = whl.read(f"{info}/entry_points.txt").decode()
        metadata = whl.read(f"{info}/METADATA").decode()
        license_text = whl.read(f"{info}/licenses/LICENSE").decode()
    presets = sorted(p.name for p in (ROOT / "configs").glob("*.yaml"))
    assert len(presets) >= 8
    assert {f"deepnoma/configs/{p}" for p in presets} <= names  # configs/ ships as package data
    # Every module and YAML file of the package (pyproject.toml lists the packages by hand).
    files = {
        p.relative_to(ROOT).as_posix()
        for pattern in ("*.py", "*.yaml")
        for p in (ROOT / "deepnoma").rglob(pattern)
    }
    assert files <= names, files - names
    assert "[console_scripts]" in entry_points
    for script, target in SCRIPTS.items():
        assert f"{script} = {target}" in entry_points
    assert "License-Expression: MIT" in metadata and "License-File: LICENSE" in metadata
    # The version is written once, in deepnoma/__init__.py: the wheel's is read from there.
    assert f"\nVersion: {deepnoma.__version__}\n" in metadata
    assert info == f"deepnoma-{deepnoma.__version__}.dist-info"
    assert license_text == (ROOT / "LICENSE").read_text()
    assert license_text.startswith("MIT License\n\nCopyright (c) 2026 the deepnoma authors\n")


def test_the_installed_wheel_is_what_runs(installed):
    out = _run(
        installed["python"],
        "-c",
        "import deepnoma, deepnoma.config as c; print(deepnoma.__file__); print(c.config_dir())",
        cwd=installed["work"],
    )
    assert out.returncode == 0, out.stderr
    module, presets = out.stdout.split()
    assert Path(module).is_relative_to(installed["site"]), module
    assert Path(presets) == installed["site"] / "deepnoma" / "configs"
    for script in SCRIPTS:
        assert (installed["venv"] / "bin" / script).is_file(), script


def test_deepnoma_train_from_the_wheel_trains_outside_the_checkout(installed):
    run_dir = installed["work"] / "run"
    out = _run(
        installed["venv"] / "bin" / "deepnoma-train",
        "config=tiny_1uav",
        "agent=central_q",
        "train.total_frames=2000",
        "train.envs=16",
        "train.progress=false",
        "eval.draws=4",
        f"run_dir={run_dir}",
        cwd=installed["work"],
    )
    assert out.returncode == 0, out.stderr[-3000:]
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert (metrics["scenario"], metrics["agent"]) == ("tiny_1uav", "central_q")
    assert metrics["env_steps"] >= 2000
    assert not (installed["work"] / "runs").exists()


def test_deepnoma_train_from_the_wheel_names_the_presets(installed):
    out = _run(
        installed["venv"] / "bin" / "deepnoma-train", "config=nonexistent", cwd=installed["work"]
    )
    assert out.returncode == 2 and "Traceback" not in out.stderr
    folder = installed["site"] / "deepnoma" / "configs"
    assert f"error: config='nonexistent': no preset nonexistent.yaml in {folder}; " in out.stderr
    assert f"available: {', '.join(available_presets())};" in out.stderr
