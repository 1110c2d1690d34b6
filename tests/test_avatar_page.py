"""``magjax view --avatar``: the page moves the avatar (three.js's GLTFLoader, the server's retargeting) instead of the
skeleton; its nodes, by three's own matrices, are where the retargeting puts them, and it draws moving. A file that is
not a humanoid is one line before the server starts."""

import subprocess
import sys

import numpy as np
from browser import ServerProcess, chromium, require_browser, wait_for

from magjax.body import default_body_model
from magjax.output.avatar import load_avatar
from magjax.output.retarget import retarget
from magjax.readers.beat2 import load_motion
from magjax.testing.avatars import write_avatar

FRAMES = (0, 20, 75)

PROBE = """
const fig = window.magjax.figures[0], scene = window.magjax.scene, out = {positions: [], lit: [], pixels: []};
const gl = scene.renderer.getContext(), w = gl.drawingBufferWidth, h = gl.drawingBufferHeight;
for (const t of arguments[0]) {
  scene.pose(0, t);
  fig.avatarRoot.updateMatrixWorld(true);
  const o = fig.avatarRoot.position;
  out.positions.push(fig.avatarNodes.map((n) => { const v = n.getWorldPosition(n.position.clone()); return [v.x - o.x, v.y - o.y, v.z - o.z]; }));
  scene.render();
  const buf = new Uint8Array(w * h * 4);
  gl.readPixels(0, 0, w, h, gl.RGBA, gl.UNSIGNED_BYTE, buf);
  out.pixels.push(buf);
}
const bg = out.pixels[0][0];
out.lit = out.pixels.map((p) => { let k = 0; for (let i = 0; i < p.length; i += 4) if (Math.abs(p[i] - bg) > 8) k++; return k; });
let moved = 0;
for (let i = 0; i < out.pixels[0].length; i += 4) if (out.pixels[0][i] !== out.pixels[2][i]) moved++;
return {positions: out.positions, lit: out.lit, moved, skeleton: fig.bones.visible};
"""


def test_view_moves_the_avatar(tiny_corpus, tmp_path):
    require_browser()
    avatar = write_avatar(tmp_path / "a.vrm", "vrm1")
    clip = tiny_corpus / "smplxflame_30" / "1_alpha_0_1_1.npz"
    with ServerProcess("view", str(clip), "--avatar", str(avatar)) as server:
        driver = chromium(size=(800, 600))
        try:
            driver.get(server.url)
            wait_for(driver, "window.magjax.ready && window.magjax.figures.length && window.magjax.figures[0].avatarNodes && window.magjax.figures[0].avatarNodes.length > 0", timeout=60)
            got = driver.execute_script(PROBE, list(FRAMES))
        finally:
            driver.quit()
    assert got["skeleton"] is False  # the avatar is drawn instead
    ref = retarget(load_motion(clip), default_body_model(), load_avatar(avatar)).world[list(FRAMES)]
    np.testing.assert_allclose(np.asarray(got["positions"]), ref, atol=1e-4)  # metres, three's float32 matrices
    assert min(got["lit"]) > 100 and got["moved"] > 0


def test_not_a_humanoid_avatar_is_one_line(tiny_corpus, tmp_path):
    bad = write_avatar(tmp_path / "bad.glb", "mixamo", drop=("hips",))
    clip = tiny_corpus / "smplxflame_30" / "1_alpha_0_1_1.npz"
    res = subprocess.run([sys.executable, "-m", "magjax", "view", str(clip), "--avatar", str(bad), "--port", "0"],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and "not a humanoid (no hips)" in res.stderr and len(res.stderr.strip().splitlines()) == 1
