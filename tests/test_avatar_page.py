"""``magjax view --avatar``: the page moves the avatar (three.js's GLTFLoader, the server's retargeting) instead of the
skeleton; its nodes, by three's own matrices, are where the retargeting puts them, and it draws moving. A file that is
not a humanoid is one line before the server starts."""

import subprocess
import sys

import numpy as np
import pytest

from magjax.body import default_body_model
from magjax.output.avatar import load_avatar
from magjax.output.expressions import JAW_OPEN
from magjax.output.retarget import retarget
from magjax.readers.beat2 import load_motion
from magjax.testing.avatars import write_avatar
from magjax.testing.browser import ServerProcess, chromium, require_browser, wait_for

FRAMES = (0, 20, 75)

PROBE = """
const fig = window.magjax.figures[0], scene = window.magjax.scene, out = {positions: [], lit: [], pixels: [], aa: [], morph: []};
let mesh = null;
fig.avatarRoot.traverse((o) => { if (o.isMesh && o.morphTargetInfluences && !mesh) mesh = o; });
const gl = scene.renderer.getContext(), w = gl.drawingBufferWidth, h = gl.drawingBufferHeight;
for (const t of arguments[0]) {
  scene.pose(0, t);
  fig.avatarRoot.updateMatrixWorld(true);
  const o = fig.avatarRoot.position;
  out.positions.push(fig.avatarNodes.map((n) => {
    const v = n.getWorldPosition(n.position.clone());
    return [v.x - o.x, v.y - o.y, v.z - o.z];
  }));
  out.aa.push(fig.vrm ? fig.vrm.expressionManager.getValue('aa') : null);
  out.morph.push(mesh ? mesh.morphTargetInfluences[0] : null);
  scene.render();
  const buf = new Uint8Array(w * h * 4);
  gl.readPixels(0, 0, w, h, gl.RGBA, gl.UNSIGNED_BYTE, buf);
  out.pixels.push(buf);
}
const bg = out.pixels[0][0];
out.lit = out.pixels.map((p) => { let k = 0; for (let i = 0; i < p.length; i += 4) if (Math.abs(p[i] - bg) > 8) k++; return k; });
let moved = 0;
for (let i = 0; i < out.pixels[0].length; i += 4) if (out.pixels[0][i] !== out.pixels[2][i]) moved++;
return {positions: out.positions, lit: out.lit, moved, skeleton: fig.bones.visible, aa: out.aa, morph: out.morph, vrm: !!fig.vrm};
"""


@pytest.mark.parametrize("kind", ["vrm1", pytest.param("vrm0", marks=pytest.mark.slow), pytest.param("mixamo", marks=pytest.mark.slow)])
def test_view_moves_the_avatar(kind, tiny_corpus, tmp_path):
    require_browser()
    avatar = write_avatar(tmp_path / ("a.glb" if kind == "mixamo" else "a.vrm"), kind)
    clip = tiny_corpus / "smplxflame_30" / "1_alpha_0_1_1.npz"
    with ServerProcess("view", str(clip), "--avatar", str(avatar)) as server:
        driver = chromium(size=(800, 600))
        try:
            driver.get(server.url)
            wait_for(driver, "window.magjax.ready && window.magjax.figures.length && window.magjax.figures[0].avatarNodes && "
                             "window.magjax.figures[0].avatarNodes.length > 0", timeout=60)
            got = driver.execute_script(PROBE, list(FRAMES))
        finally:
            driver.quit()
    assert got["skeleton"] is False  # the avatar is drawn instead
    moved = retarget(load_motion(clip), default_body_model(), load_avatar(avatar))
    # metres, three's float32 matrices: every node the retargeting places (the mapped bones and the nodes above them)
    np.testing.assert_allclose(np.asarray(got["positions"])[:, list(moved.chain)], moved.world[list(FRAMES)], atol=1e-4)
    assert min(got["lit"]) > 100 and got["moved"] > 0
    # a VRM (three-vrm): its "aa" expression opens with the generated jaw, through the expression's bound morph target
    assert got["vrm"] == (kind != "mixamo")
    if kind != "mixamo":
        jaw = np.linalg.norm(load_motion(clip).poses[list(FRAMES), 66:69], axis=-1)
        np.testing.assert_allclose(got["aa"], np.clip(jaw / JAW_OPEN, 0, 1), atol=1e-5)
        np.testing.assert_allclose(got["morph"], got["aa"], atol=1e-6)
        assert max(got["aa"]) > 0


@pytest.mark.slow
def test_not_a_humanoid_avatar_is_one_line(tiny_corpus, tmp_path):
    bad = write_avatar(tmp_path / "bad.glb", "mixamo", drop=("hips",))
    clip = tiny_corpus / "smplxflame_30" / "1_alpha_0_1_1.npz"
    res = subprocess.run([sys.executable, "-m", "magjax", "view", str(clip), "--avatar", str(bad), "--port", "0"],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and "not a humanoid (no hips)" in res.stderr and len(res.stderr.strip().splitlines()) == 1


DROP = """
const [b64, name, done] = [arguments[0], arguments[1], arguments[arguments.length - 1]];
const bytes = Uint8Array.from(atob(b64), (c) => c.charCodeAt(0));
const dt = new DataTransfer();
dt.items.add(new File([bytes], name));
document.getElementById('view').dispatchEvent(new DragEvent('drop', { dataTransfer: dt, bubbles: true, cancelable: true }));
done(true);
"""


@pytest.mark.slow
def test_an_avatar_dropped_on_the_page(tiny_corpus, tmp_path):
    """magjax view without --avatar: a VRM dropped on the view moves the motion; a non-humanoid, a truncated file or
    another file type dropped after it is the page's one error line, and the avatar before it stays."""
    import base64

    require_browser()
    clip = tiny_corpus / "smplxflame_30" / "1_alpha_0_1_1.npz"
    good = write_avatar(tmp_path / "mine.vrm", "vrm0")
    bad = write_avatar(tmp_path / "broken.glb", "mixamo", drop=("leftLowerArm",))
    with ServerProcess("view", str(clip)) as server:
        driver = chromium(size=(800, 600))
        try:
            driver.get(server.url)
            wait_for(driver, "window.magjax.ready && window.magjax.figures.length")
            assert driver.execute_script("return window.magjax.figures[0].avatarNodes === undefined")
            drop = lambda path, name: driver.execute_async_script(DROP, base64.b64encode(path.read_bytes()).decode(), name)
            drop(good, "mine.vrm")
            wait_for(driver, "window.magjax.figures[0].avatarNodes && window.magjax.figures[0].avatarNodes.length > 0", timeout=60)
            assert driver.execute_script("return window.magjax.info.avatar.kind") == "vrm0"
            drop(bad, "broken.glb")
            err = wait_for(driver, "!document.getElementById('error').hidden && document.getElementById('error').textContent")
            assert "broken.glb: not a humanoid (missing leftLowerArm)" in err and "\n" not in err
            cut = tmp_path / "cut.vrm"
            cut.write_bytes(good.read_bytes()[:5000])
            drop(cut, "cut.vrm")
            wait_for(driver, "document.getElementById('error').textContent.includes('cut.vrm: truncated')")
            drop(tmp_path / "mine.vrm", "notes.txt")
            wait_for(driver, "document.getElementById('error').textContent.includes('notes.txt')")
            assert driver.execute_script("return window.magjax.info.avatar.kind") == "vrm0"  # the good one stays
        finally:
            driver.quit()


LIVE_PROBE = """
const [pairs] = arguments, fig = window.magjax.figures[0], scene = window.magjax.scene;
const t = fig.frames - 1, j = fig.joints, base = t * 56 * 3;
scene.pose(0, t);
fig.avatarRoot.updateMatrixWorld(true);
const at = (k) => fig.avatarNodes[k].getWorldPosition(fig.avatarNodes[k].position.clone());
return pairs.map(([na, nb, ja, jb]) => {
  const a = at(na), b = at(nb);
  return [[b.x - a.x, b.y - a.y, b.z - a.z],
          [0, 1, 2].map((d) => j[base + 3 * jb + d] - j[base + 3 * ja + d])];
});
"""


def test_serve_live_moves_the_avatar(stage2, tiny_corpus, tmp_path):
    """magjax serve --avatar, the page's microphone (Chromium's fake device playing a clip): the live figure is the
    avatar, each of its limbs pointing as the streamed frame's SMPL-X limb (the frame's joints sent beside it)."""
    from magjax.body.humanoid import SMPLX_BONES, bone_children
    from magjax.body.skeleton import JOINT_NAMES

    require_browser()
    avatar_path = write_avatar(tmp_path / "live.vrm", "vrm1")
    avatar = load_avatar(avatar_path)
    joint = {b: JOINT_NAMES.index(j) for j, b in SMPLX_BONES.items()}
    pairs = [(avatar.bones[b], avatar.bones[k], joint[b], joint[k]) for b, k in bone_children(avatar.bones).items()
             if not any(f in b for f in ("Thumb", "Index", "Middle", "Ring", "Little", "Hand"))]  # limbs, not fingers
    wav = tiny_corpus / "wave16k" / "1_alpha_0_1_1.wav"
    with ServerProcess("serve", "--checkpoint", str(stage2 / "mmag"), "--avatar", str(avatar_path)) as server:
        driver = chromium(fake_audio=str(wav), size=(800, 600))
        try:
            driver.get(server.url)
            wait_for(driver, "window.magjax && window.magjax.ready")
            driver.find_element("id", "live-start").click()
            wait_for(driver, "window.magjax.live && window.magjax.live.received > 30 && window.magjax.figures[0].avatarNodes && "
                             "window.magjax.figures[0].avatarNodes.length > 0", timeout=120)
            got = driver.execute_script(LIVE_PROBE, pairs)
            driver.find_element("id", "live-stop").click()
        finally:
            driver.quit()
    a, b = np.asarray(got)[:, 0], np.asarray(got)[:, 1]
    cos = np.sum(a * b, -1) / np.linalg.norm(a, axis=-1) / np.linalg.norm(b, axis=-1)
    assert len(pairs) >= 14 and np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < 0.5


EXPRESSIONS_PROBE = """
const fig = window.magjax.figures[0], scene = window.magjax.scene, names = window.magjax.info.avatar.expressions;
let mesh = null;
fig.avatarRoot.traverse((o) => { if (o.isMesh && o.morphTargetInfluences && !mesh) mesh = o; });
return arguments[0].map((t) => {
  scene.pose(0, t);
  return {values: names.map((n) => fig.vrm.expressionManager.getValue(n)), morphs: Array.from(mesh.morphTargetInfluences)};
}).concat([names]);
"""


@pytest.mark.slow
def test_the_vrm_expressions_follow_the_generated_face(tiny_corpus, smplx_model_file, tmp_path):
    """With the server's SMPL-X head mesh the avatar's aa / ih / ou / ee / oh / blink come from the motion's face
    (magjax.output.expressions), each through the VRM's bound morph target (the test avatar binds preset k to target k)."""
    from magjax.output.expressions import VRM_EXPRESSIONS, vrm_expressions
    from magjax.web.face_mesh import head_mesh

    require_browser()
    avatar = write_avatar(tmp_path / "face.vrm", "vrm1")
    clip = tiny_corpus / "smplxflame_30" / "1_alpha_0_1_1.npz"
    with ServerProcess("view", str(clip), "--avatar", str(avatar), "--smplx-model", str(smplx_model_file)) as server:
        driver = chromium(size=(640, 480))
        try:
            driver.get(server.url)
            wait_for(driver, "window.magjax.ready && window.magjax.figures.length && window.magjax.figures[0].avatarNodes "
                     "&& window.magjax.figures[0].avatarNodes.length > 0", timeout=60)
            *frames, names = driver.execute_script(EXPRESSIONS_PROBE, list(FRAMES))
        finally:
            driver.quit()
    assert tuple(names) == VRM_EXPRESSIONS
    motion = load_motion(clip)
    _, want = vrm_expressions(motion.poses, motion.expressions, head_mesh(smplx_model_file))
    got = np.asarray([f["values"] for f in frames])
    np.testing.assert_allclose(got, want[list(FRAMES)], atol=1e-5)
    np.testing.assert_allclose(np.asarray([f["morphs"] for f in frames])[:, :6], got, atol=1e-6)
    assert got.max() > 0
