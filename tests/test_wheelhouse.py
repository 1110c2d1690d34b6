"""scripts/wheelhouse.py's pieces without network: what counts as the host's, markers for the target, the walk's
skipping, and the offline install's refusal of a folder without magjax. (Building a real wheelhouse needs the
network and installing it a fresh environment: docs/accelerators.md records that run.)"""

import zipfile

import pytest
from packaging.requirements import Requirement
from scripts_in_process import run_script, script_module


@pytest.fixture(scope="module")
def wh():
    return script_module("wheelhouse")


def test_the_hosts_packages_read_from_pip_list_or_freeze(wh):
    pip_list = "Package    Version\n---------- -------\njax        0.11.2\nOrbax_Checkpoint 0.12.13\npytest-xdist 3.8.0\n"
    freeze = "torch==2.9.0+cu130\nflax @ file:///wheels/flax.whl\n# a comment\nnumba>=0.60 ; python_version>'3'\n"
    assert wh.read_have(pip_list) == {"jax", "orbax-checkpoint", "pytest-xdist"}
    assert wh.read_have(freeze) == {"torch", "flax", "numba"}


def test_markers_are_the_targets_not_this_interpreters(wh):
    env312 = wh.target_environment("3.12", "manylinux_2_28_x86_64")
    env311 = wh.target_environment("3.11", "manylinux_2_28_x86_64")
    req = Requirement('tomli>=1.1; python_version < "3.12"')
    assert not req.marker.evaluate(env312) and req.marker.evaluate(env311)
    assert Requirement('pywin32; sys_platform == "win32"').marker.evaluate(env312) is False


def _wheel(path, name, requires):
    with zipfile.ZipFile(path, "w") as zf:
        meta = f"Metadata-Version: 2.1\nName: {name}\nVersion: 1.0\n" + "".join(f"Requires-Dist: {r}\n" for r in requires)
        zf.writestr(f"{name}-1.0.dist-info/METADATA", meta)
    return str(path)


def test_a_wheels_requirements_keep_the_wanted_extras_only(wh, tmp_path):
    path = _wheel(tmp_path / "etils-1.0-py3-none-any.whl", "etils",
                  ['fsspec; extra == "epath"', 'numpy; extra == "enp"', "typing-extensions", 'tomli; python_version < "3.11"'])
    env = wh.target_environment("3.12", "manylinux_2_28_x86_64")
    assert [r.name for r in wh.wheel_requirements(path, env, {"epath"})] == ["fsspec", "typing-extensions"]
    assert [r.name for r in wh.wheel_requirements(path, env, set())] == ["typing-extensions"]


def test_the_walk_skips_what_the_host_has_and_everything_below_it(wh, tmp_path, monkeypatch):
    """A fake index: magjax needs a (host) -> x, and b -> c; only b and c are fetched."""
    index = {"b": ["c>=1"], "c": [], "a": ["x"], "x": []}
    fetched = []

    def fake_download(reqs, out, python, platforms):
        for r in reqs:
            fetched.append(r.name)
            _wheel(tmp_path / "out" / f"{r.name}-1.0-py3-none-any.whl", r.name, index[r.name])

    monkeypatch.setattr(wh, "download", fake_download)
    monkeypatch.setattr(wh, "magjax_requirements", lambda extras: [Requirement("a"), Requirement("b")])
    monkeypatch.setattr(wh.subprocess, "run", lambda *a, **k: type("P", (), {"returncode": 0})())
    got = wh.build(str(tmp_path / "out"), python="3.12", platforms=wh.PLATFORMS, have={"a"}, extras=[])
    assert fetched == ["b", "c"] and got["skipped"] == ["a"] and set(got["wheels"]) == {"b", "c"}


def test_unknown_extra_and_a_folder_without_magjax_are_one_line(wh, tmp_path, capsys):
    res = run_script("wheelhouse", ["build", str(tmp_path / "w"), "--extras", "gpu", "--have-names", "jax"])
    assert res.returncode == 2 and res.stderr.strip() == "wheelhouse: error: unknown extra 'gpu': magjax has torch, text, tb, dev"
    (tmp_path / "empty").mkdir()
    res = run_script("wheelhouse", ["install", str(tmp_path / "empty")])
    assert res.returncode == 2 and "no magjax wheel in it" in res.stderr
    res = run_script("wheelhouse", ["build", str(tmp_path / "w"), "--have", str(tmp_path / "none.txt")])
    assert res.returncode == 2 and "pip list > FILE" in res.stderr
