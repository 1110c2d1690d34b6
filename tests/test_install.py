"""A regular install works like the checkout: the wheel carries every package and the shipped configs,
which resolve from any working directory."""

import os
import pathlib
import subprocess
import sys
import tomllib
import zipfile

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]


def test_pyproject_lists_every_package():
    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    tree = {".".join(p.parent.relative_to(ROOT).parts) for p in (ROOT / "magjax").rglob("__init__.py")}
    assert listed == tree | {"magjax.configs"}


@pytest.mark.slow  # builds the wheel and installs it into a fresh target (pip in a child process)
def test_the_wheel_installed_elsewhere_finds_the_shipped_configs(tmp_path):
    wheels, site, elsewhere = tmp_path / "wheels", tmp_path / "site", tmp_path / "elsewhere"
    elsewhere.mkdir()
    pip = [sys.executable, "-m", "pip", "-q", "--disable-pip-version-check"]
    subprocess.run([*pip, "wheel", str(ROOT), "--no-deps", "--no-build-isolation", "-w", str(wheels)], check=True, capture_output=True)
    (wheel,) = wheels.glob("magjax-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    assert "magjax/configs/mtavae_beat2.py" in names and "magjax/body/assets/NOTICE.md" in names
    assert "magjax/kernels/rows_dense.cc" in names  # the chain kernel's source: built where it is installed
    subprocess.run([*pip, "install", "--no-deps", "--target", str(site), str(wheel)], check=True, capture_output=True)
    code = ("import magjax, sys\n"
            f"assert magjax.__file__.startswith({str(site)!r}), magjax.__file__\n"
            "from magjax.core.config import COMMAND_CONFIGS, load_config\n"
            "for command, (path, _) in COMMAND_CONFIGS.items():\n"
            "    load_config(path, command=command)\n"
            "print('loaded', len(COMMAND_CONFIGS))\n"
            "import shutil\n"
            "from magjax.kernels import rows_dense\n"
            "assert rows_dense.available() or not (shutil.which('c++') or shutil.which('g++'))\n")
    env = {**os.environ, "PYTHONPATH": str(site)}
    res = subprocess.run([sys.executable, "-c", code], cwd=elsewhere, env=env, capture_output=True, text=True)
    assert res.returncode == 0 and "loaded 6" in res.stdout, res.stderr[-2000:]
    res = subprocess.run([sys.executable, "-m", "magjax", "make-data", "synthetic", "--config", "configs/synthetic.py:tiny",
                          "--speakers", "1", "--out", "corpus"], cwd=elsewhere, env=env, capture_output=True, text=True)
    assert res.returncode == 0 and (elsewhere / "corpus" / "train_test_split.csv").exists(), res.stderr[-2000:]
