"""The Khronos glTF validator for the tests: npm's ``gltf-validator`` installed once into a cache folder (npm
reaches the registry here and in CI), run by ``gltf_validate.mjs`` under node. Without node and npm the tests that
need it skip, unless ``MAGJAX_REQUIRE_BROWSER`` is set (CI), where they fail."""

from __future__ import annotations

import fcntl
import json
import os
import pathlib
import shutil
import subprocess

import pytest

VALIDATOR = "gltf-validator@2.0.0-dev.3.10"
CACHE = pathlib.Path(os.environ.get("MAGJAX_NODE_CACHE", pathlib.Path.home() / ".cache" / "magjax-tests" / "node"))


def validator_modules() -> pathlib.Path:
    """The node_modules folder holding gltf-validator (installed on first use)."""
    modules = CACHE / "node_modules"
    if (modules / "gltf-validator" / "package.json").exists():
        return modules
    if not (shutil.which("node") and shutil.which("npm")):
        if os.environ.get("MAGJAX_REQUIRE_BROWSER"):
            pytest.fail("node and npm are needed for the glTF validator (Debian: apt-get install nodejs npm)")
        pytest.skip("no node/npm here for the glTF validator")
    CACHE.mkdir(parents=True, exist_ok=True)
    with open(CACHE / ".lock", "w") as lock:  # the suite's workers install it once between them
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not (modules / "gltf-validator" / "package.json").exists():
            res = subprocess.run(["npm", "install", "--silent", "--no-audit", "--no-fund", "--prefix", str(CACHE), VALIDATOR],
                                 capture_output=True, text=True, timeout=300)
            assert res.returncode == 0, res.stderr[-2000:]
    return modules


def validate(path) -> dict:
    """The validator's report of the file at ``path``: {errors, warnings, messages, info}."""
    script = pathlib.Path(__file__).with_name("gltf_validate.mjs")
    res = subprocess.run(["node", str(script), str(validator_modules()), str(path)], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr[-2000:]
    return json.loads(res.stdout)
