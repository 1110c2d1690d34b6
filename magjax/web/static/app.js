// The viewer page: loads the server's motions, plays them side by side with the audio, shows the per-frame
// metrics; on `magjax serve`, also generates from an upload and streams live gestures from the microphone.
// window.magjax holds the page's state for scripts and tests (frame drawn, live frames, latencies).
import { SkeletonScene, colourCss } from './scene.js';
import { LiveClient } from './live.js';

const $ = (id) => document.getElementById(id);
const state = { info: null, scene: null, figures: [], fps: 30, playing: false, time: 0, speed: 1, frame: 0,
                framesDrawn: 0, live: null, ready: false };
window.magjax = state;

function showError(message) {
  const el = $('error');
  el.textContent = message || '';
  el.hidden = !message;
}

async function getJson(url, options) {
  const res = await fetch(url, options);
  const body = await res.json().catch(() => ({ error: `magjax: error: ${url} answered ${res.status}` }));
  if (!res.ok || body.error) throw new Error(body.error || `magjax: error: ${url} answered ${res.status}`);
  return body;
}

async function binary(url) {
  const res = await fetch(url);
  if (!res.ok) throw new Error((await res.json()).error);
  return res.arrayBuffer();
}

async function loadMotion(m) {
  const joints = new Float32Array(await binary(`/api/motions/${m.id}/joints`));
  const face = m.face ? new Float32Array(await binary(m.face)) : null; // [T * (8 + E)]: head and jaw quaternions, coefficients
  const avatar = m.avatar ? new Float32Array(await binary(m.avatar)) : null; // [T * (4 M + 3 + X)]: the moving nodes' rotations, hips, expressions
  return { name: m.name, frames: m.frames, fps: m.fps, audio: m.audio, joints, face, avatar };
}

// the SMPL-X head mesh (magjax.web.face_mesh's bytes): rest [V, 3], jaw weight [V], morphs [E, V, 3], triangles [F, 3]
async function loadHeadMesh(info) {
  const buf = await binary('/api/face_mesh');
  const v = info.vertices, e = info.expressions, f = info.triangles;
  let at = 0;
  const take = (Type, n) => { const a = new Type(buf, at, n); at += n * 4; return a; };
  return { rest: take(Float32Array, 3 * v), jawWeight: take(Float32Array, v), morphs: take(Float32Array, 3 * e * v),
           triangles: take(Uint32Array, 3 * f), vertices: v, expressions: e, jawOffset: info.jaw_offset };
}

// an avatar dropped on the view (a .vrm or Mixamo-named .glb): sent to the server, which retargets every motion onto it
async function dropAvatar(file) {
  try {
    await getJson('/api/avatar', { method: 'POST', body: file, headers: { 'X-Filename': file.name } });
    state.info = await getJson('/api/info');
    state.scene.setAvatar(await binary(state.info.avatar.url), state.info.avatar);
    await show(state.info.motions);
    showError('');
  } catch (err) {
    showError(err.message);
  }
}

function avatarDrop() {
  const view = $('view');
  view.addEventListener('dragover', (e) => e.preventDefault());
  view.addEventListener('drop', (e) => {
    e.preventDefault();
    const file = e.dataTransfer && e.dataTransfer.files[0];
    if (file) dropAvatar(file);
  });
}

function frames() {
  return Math.max(0, ...state.figures.map((f) => f.frames));
}

async function show(motions) {
  const figs = await Promise.all(motions.map(loadMotion));
  state.figures = state.scene.setFigures(figs);
  await state.scene.attachAvatars();
  state.fps = figs.length ? figs[0].fps : 30;
  const audio = $('audio');
  const withAudio = figs.find((f) => f.audio);
  audio.pause();
  if (withAudio) audio.src = withAudio.audio; else audio.removeAttribute('src');
  state.hasAudio = Boolean(withAudio);
  $('scrub').max = Math.max(0, frames() - 1);
  seek(0);
  $('labels').replaceChildren();
  const tbody = $('metrics').querySelector('tbody');
  tbody.replaceChildren();
  for (const f of state.figures) {
    const label = document.createElement('span');
    label.textContent = f.name;
    label.style.background = colourCss(f.colour);
    $('labels').appendChild(label);
    const row = document.createElement('tr');
    for (let k = 0; k < 4; k++) row.appendChild(document.createElement('td'));
    row.cells[0].textContent = f.name; // text, never markup: a name is whatever --names or an upload said
    row.cells[0].style.color = colourCss(f.colour);
    tbody.appendChild(row);
    f.row = row;
  }
}

function seek(t) {
  state.time = Math.max(0, t);
  if (state.hasAudio) $('audio').currentTime = state.time;
}

function wristSpeed(f, t, k) {
  if (t < 1 || t >= f.frames) return 0;
  const w = state.info.skeleton.wrists[k], stride = state.info.skeleton.parents.length * 3;
  let s = 0;
  for (let d = 0; d < 3; d++) {
    const v = f.joints[t * stride + 3 * w + d] - f.joints[(t - 1) * stride + 3 * w + d];
    s += v * v;
  }
  return Math.sqrt(s) * f.fps;
}

function drawFrame(t) {
  state.frame = t;
  state.figures.forEach((f, i) => {
    state.scene.pose(i, t);
    if (f.row) {
      const c = f.row.children, ft = Math.min(t, f.frames - 1);
      c[1].textContent = ft;
      c[2].textContent = wristSpeed(f, ft, 0).toFixed(2);
      c[3].textContent = wristSpeed(f, ft, 1).toFixed(2);
    }
  });
  $('clock').textContent = `frame ${t}, ${(t / state.fps).toFixed(2)} s`;
  $('scrub').value = t;
}

let last = performance.now();
function tick(now) {
  const dt = (now - last) / 1000;
  last = now;
  if (state.live && state.live.active) {
    state.live.tick(dt, now);
  } else {
    const n = frames();
    if (state.playing && n) {
      if (state.hasAudio && !$('audio').paused) state.time = $('audio').currentTime;
      else state.time += dt * state.speed;
      if (state.time * state.fps >= n - 1) { // the end: stop there
        state.time = (n - 1) / state.fps;
        setPlaying(false);
      }
    }
    if (n) drawFrame(Math.min(n - 1, Math.floor(state.time * state.fps + 1e-6)));
  }
  state.scene.render();
  state.framesDrawn++;
  requestAnimationFrame(tick);
}

function setPlaying(on) {
  state.playing = on;
  $('play').textContent = on ? 'Pause' : 'Play';
  const audio = $('audio');
  if (!state.hasAudio) return;
  if (on) {
    audio.currentTime = state.time;
    audio.playbackRate = state.speed;
    audio.play().catch(() => {}); // a page without a user gesture yet plays without sound
  } else {
    audio.pause();
  }
}

function playerControls() {
  $('play').onclick = () => {
    if (!state.playing && state.time * state.fps >= frames() - 1) seek(0);
    setPlaying(!state.playing);
  };
  $('speed').onchange = (e) => {
    state.speed = Number(e.target.value);
    $('audio').playbackRate = state.speed;
  };
  $('scrub').oninput = (e) => {
    seek(Number(e.target.value) / state.fps);
  };
}

// ------------------------------------------------------------------------------------------- serve
function uploadForm() {
  const sel = $('speaker');
  for (const s of state.info.speakers) {
    const o = document.createElement('option');
    o.value = String(s.id);
    o.textContent = `${s.id} (${s.name})`;
    sel.appendChild(o);
  }
  $('upload').onsubmit = async (e) => {
    e.preventDefault();
    showError('');
    $('downloads').replaceChildren();
    $('submit').disabled = true;
    try {
      const job = await getJson('/api/jobs', { method: 'POST', body: new FormData($('upload')) });
      await follow(job.id);
    } catch (err) {
      showError(err.message);
      $('job').textContent = '';
    } finally {
      $('submit').disabled = false;
      $('progress').hidden = true;
    }
  };
}

async function follow(id) {
  const bar = $('progress');
  bar.hidden = false;
  for (;;) {
    const job = await getJson(`/api/jobs/${id}`);
    bar.value = job.progress;
    $('job').textContent = job.state === 'queued' ? `${job.name}: waiting (${job.position} ahead)`
      : `${job.name}: ${job.state}${job.state === 'running' ? ` ${Math.round(100 * job.progress)}%` : ''}`;
    if (job.state === 'failed') throw new Error(job.error);
    if (job.state === 'done') {
      $('job').textContent = `${job.name}: done in ${job.seconds.toFixed(1)} s`;
      for (const [kind, url] of Object.entries(job.downloads)) {
        const a = document.createElement('a');
        a.href = url;
        a.textContent = kind;
        a.download = '';
        $('downloads').appendChild(a);
      }
      const info = await getJson('/api/info');
      await show(info.motions.filter((m) => m.id === job.motion));
      setPlaying(true);
      return;
    }
    await new Promise((r) => setTimeout(r, 300));
  }
}

function liveControls() {
  $('live-start').onclick = async () => {
    showError('');
    setPlaying(false);
    state.live = new LiveClient(state.scene, state.info.skeleton, {
      speaker: $('speaker').value,
      onError: (m) => { showError(m); stopLive(); },
      onStatus: (frames, text) => {
        $('live-frames').textContent = `${frames} frames`;
        if (text) $('latency').textContent = text;
      },
      draw: (t) => drawFrame(t),
      sampleRate: state.liveRate, // undefined: the device's rate (scripts and tests may set window.magjax.liveRate)
    });
    $('live-start').disabled = true;
    $('live-stop').disabled = false;
    try {
      const figs = await state.live.start();
      state.figures = figs;
      const live = document.createElement('span');
      live.textContent = 'live';
      live.style.background = '#2870c8';
      $('labels').replaceChildren(live);
      $('metrics').querySelector('tbody').replaceChildren();
    } catch (err) {
      showError(err.message.startsWith('magjax') ? err.message : `magjax: error: the microphone: ${err.message}`);
      stopLive();
    }
  };
  $('live-stop').onclick = () => stopLive();
}

function stopLive() {
  if (state.live) state.live.stop();
  $('live-start').disabled = false;
  $('live-stop').disabled = true;
}

async function main() {
  try {
    state.info = await getJson('/api/info');
  } catch (err) {
    showError(err.message);
    return;
  }
  $('mode').textContent = state.info.mode === 'serve' ? 'serve: view, generate, live' : 'view';
  try {
    state.scene = new SkeletonScene($('view'), state.info.skeleton);
  } catch (err) {
    $('webgl-error').hidden = false;
    showError(`magjax: error: WebGL is not available in this browser (${err.message})`);
    return;
  }
  if (state.info.face_mesh) {
    try {
      state.scene.setHeadMesh(await loadHeadMesh(state.info.face_mesh));
    } catch (err) {
      showError(err.message);
    }
  }
  if (state.info.avatar) {
    try {
      state.scene.setAvatar(await binary(state.info.avatar.url), state.info.avatar);
    } catch (err) {
      showError(err.message);
    }
  }
  playerControls();
  avatarDrop();
  if (state.info.mode === 'serve') {
    $('generate').hidden = false;
    $('live').hidden = false;
    uploadForm();
    liveControls();
  }
  try {
    await show(state.info.motions);
  } catch (err) {
    showError(err.message);
  }
  state.ready = true;
  requestAnimationFrame(tick);
}

main();
