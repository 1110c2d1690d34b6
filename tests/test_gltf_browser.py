"""three.js's GLTFLoader (vendored with the page's three.js) in headless Chromium opens magjax's GLB: its bones, played
by three's AnimationMixer, are where magjax's forward kinematics puts the joints, and the skinned figure draws moving."""

import functools
import http.server
import json
import pathlib
import shutil
import threading

import numpy as np
import pytest

from magjax.body import default_body_model
from magjax.body.frames import joint_positions
from magjax.body.skeleton import JOINT_NAMES
from magjax.cli import main
from magjax.readers.beat2 import load_motion
from magjax.testing.browser import chromium, require_browser, wait_for

VENDOR = pathlib.Path(__file__).resolve().parents[1] / "magjax" / "web" / "static" / "vendor" / "three"
FRAMES = (0, 17, 60)

PAGE = """<!doctype html><html><head><meta charset="utf-8">
<script type="importmap">{"imports": {"three": "./three/three.module.js", "three/addons/": "./three/"}}</script>
<script type="module">
import * as THREE from "three";
import { GLTFLoader } from "three/addons/loaders/GLTFLoader.js";
try {
  const gltf = await new GLTFLoader().loadAsync("m.glb");
  const scene = gltf.scene, clip = gltf.animations[0];
  const mixer = new THREE.AnimationMixer(scene);
  mixer.clipAction(clip).play();
  const renderer = new THREE.WebGLRenderer({ preserveDrawingBuffer: true });
  renderer.setSize(160, 240);
  document.body.appendChild(renderer.domElement);
  const camera = new THREE.PerspectiveCamera(30, 160 / 240, 0.1, 20);
  camera.position.set(0, 1.0, 5.0);
  const view = new THREE.Scene();
  view.add(scene, new THREE.AmbientLight(0xffffff, 2.0));
  const gl = renderer.getContext(), pixels = [];
  const positions = [];
  for (const f of FRAMES) {
    mixer.setTime(f / 30);
    scene.updateMatrixWorld(true);
    positions.push(NAMES.map((n) => scene.getObjectByName(n).getWorldPosition(new THREE.Vector3()).toArray()));
    renderer.render(view, camera);
    const buf = new Uint8Array(160 * 240 * 4);
    gl.readPixels(0, 0, 160, 240, gl.RGBA, gl.UNSIGNED_BYTE, buf);
    pixels.push(Array.from(buf));
  }
  let skinned = 0;
  scene.traverse((o) => { if (o.isSkinnedMesh) skinned += 1; });
  const lit = pixels.map((p) => p.filter((v, i) => i % 4 === 0 && v > 0).length);
  const moved = pixels[0].filter((v, i) => v !== pixels[2][i]).length;
  window.result = { positions, skinned, clip: clip.name, duration: clip.duration, lit, moved };
} catch (e) { window.result = { error: String(e) }; }
</script></head><body></body></html>"""


@pytest.fixture(scope="module")
def site(tiny_corpus, tmp_path_factory):
    require_browser()
    root = tmp_path_factory.mktemp("gltf_site")
    shutil.copytree(VENDOR, root / "three")
    clip = tiny_corpus / "smplxflame_30" / "1_alpha_0_1_1.npz"
    assert main(["export", "--format", "glb", str(clip), "--out", str(root / "m.glb")]) == 0
    page = PAGE.replace("FRAMES", json.dumps(list(FRAMES))).replace("NAMES", json.dumps(list(JOINT_NAMES)))
    (root / "index.html").write_text(page)
    handler = functools.partial(http.server.SimpleHTTPRequestHandler, directory=str(root))
    handler.log_message = lambda *a: None
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    yield f"http://127.0.0.1:{server.server_address[1]}/index.html", load_motion(clip)
    server.shutdown()


def test_gltf_loader_plays_the_motion(site):
    url, motion = site
    driver = chromium()
    try:
        driver.get(url)
        result = wait_for(driver, "window.result", timeout=60)
    finally:
        driver.quit()
    assert "error" not in result, result
    assert result["skinned"] == 1 and result["clip"] == "motion"
    assert result["duration"] == pytest.approx((motion.num_frames - 1) / 30, abs=1e-4)
    ref = joint_positions(default_body_model(), motion.poses, motion.betas, motion.trans)[list(FRAMES)]
    np.testing.assert_allclose(np.asarray(result["positions"]), ref, atol=1e-4)  # metres, three's float32 matrices
    assert min(result["lit"]) > 50 and result["moved"] > 0  # the figure is drawn, and drawn moving
