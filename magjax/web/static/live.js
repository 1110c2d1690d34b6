// Live gestures: the microphone (getUserMedia, an AudioWorklet at the AudioContext's rate, sent to the server
// as that rate: it resamples) as 16-bit PCM over a WebSocket to the server's GestureStream; frames come back in bursts (one per hop) and are drawn at 30 fps as they
// arrive (with the server's head mesh, the face on it too). Latency of a frame: from when the last sample of its audio reached the microphone's worklet (the
// audio clock's stamp, mapped onto the page's clock) to when the frame was drawn, so the wait for the rest of
// the worklet's 20-ms block, the hand-over to the page and the WebSocket are all in it; what the browser and
// the sound card hold before the worklet is not visible to a page. Frames the page jumps over when it falls a
// second behind are counted in `skipped`, never drawn and never in the latencies.
const FPS = 30;

function percentile(xs, q) {
  if (!xs.length) return NaN;
  const s = [...xs].sort((a, b) => a - b);
  return s[Math.min(s.length - 1, Math.floor(q * (s.length - 1) + 0.5))];
}

// `values` written into `buffer` at `at`, the buffer grown (doubled at least) when they do not fit: the buffer
function written(buffer, values, at) {
  if (at + values.length > buffer.length) {
    const grown = new Float32Array(Math.max(at + values.length, 2 * buffer.length));
    grown.set(buffer);
    buffer = grown;
  }
  buffer.set(values, at);
  return buffer;
}

export class LiveClient {
  // sampleRate: the AudioContext's (default: the device's); the server is told the rate the context really has
  constructor(scene, skeleton, { speaker, onError, onStatus, draw, sampleRate }) {
    this.scene = scene;
    this.sampleRate = sampleRate;
    this.rate = null; // the capture rate, once the AudioContext exists
    this.stride = skeleton.parents.length * 3;
    this.speaker = speaker;
    this.onError = onError;
    this.onStatus = onStatus;
    this.draw = draw;
    this.active = false;
    this.joints = new Float32Array(this.stride * 256);
    this.received = 0; // frames that have arrived
    this.next = 0; // the next frame to draw
    this.credit = 0; // frames the 30-fps clock allows now
    this.marks = []; // [samples sent after the block, audio-clock time just after its last sample (s)]
    this.sent = 0;
    this.clockOffset = Infinity; // page clock (ms) minus audio clock (ms): the least seen at a block's arrival
    this.skipped = 0; // frames jumped over (a second behind), never drawn
    this.ticks = 0; // screen refreshes drawn while live
    this.latencies = []; // ms, mic -> drawn, per frame drawn
    this.latencyFrames = []; // the frame each of those is of
    this.serverLatencies = []; // s, the server's push -> frames out, per frame
  }

  async start() {
    this.media = await navigator.mediaDevices.getUserMedia({
      audio: { channelCount: 1, echoCancellation: false, noiseSuppression: false, autoGainControl: false },
    });
    this.ctx = new AudioContext(this.sampleRate ? { sampleRate: this.sampleRate } : {});
    this.rate = this.ctx.sampleRate;
    await this.ctx.audioWorklet.addModule('/static/pcm-worklet.js');
    const proto = location.protocol === 'https:' ? 'wss' : 'ws';
    this.ws = new WebSocket(`${proto}://${location.host}/ws/live`);
    this.ws.binaryType = 'arraybuffer';
    // until `ready`: an error message, a failed handshake or a close all reject (none is left to hang)
    this.settings = await new Promise((resolve, reject) => {
      let settled = false;
      const fail = (message) => { if (!settled) { settled = true; reject(new Error(message)); } };
      this.ws.onopen = () => this.ws.send(JSON.stringify({ type: 'start', speaker: this.speaker, rate: this.rate }));
      this.ws.onerror = () => fail('magjax: error: the live connection failed (is magjax serve running?)');
      this.ws.onclose = (e) => fail(e.reason.startsWith('magjax: ') ? e.reason
        : e.reason ? `magjax: error: the live connection closed: ${e.reason}`
        : 'magjax: error: the server closed the live connection before the stream was ready');
      this.ws.onmessage = (e) => {
        const msg = JSON.parse(e.data);
        if (msg.type === 'ready') { settled = true; resolve(msg); }
        else if (msg.type === 'error') fail(msg.message);
      };
    });
    this.ws.onmessage = (e) => {
      const msg = JSON.parse(e.data);
      if (msg.type === 'error') this.onError(msg.message);
      else this.message(msg);
    };
    this.ws.onerror = () => { if (this.active) this.onError('magjax: error: the live connection failed'); };
    this.ws.onclose = (e) => { // the server's reason is its line (a message too big: code 1009)
      if (this.active) this.onError(e.reason || 'magjax: error: the server closed the live connection');
    };
    this.node = new AudioWorkletNode(this.ctx, 'pcm-capture');
    this.node.port.onmessage = (e) => this.send(e.data.pcm, e.data.end);
    this.ctx.createMediaStreamSource(this.media).connect(this.node);
    this.active = true;
    // with the server's head mesh (--smplx-model) each frame also brings its face track: [8 + E] per frame
    this.faceStride = this.settings.face ? 8 + this.settings.face : 0;
    this.face = this.faceStride ? new Float32Array(this.faceStride * 256) : null;
    // with the server's avatar each frame also brings the avatar's track: [4 M + 3 + X] per frame (M moving nodes, X expressions)
    this.avatarStride = this.settings.avatar ? 4 * this.settings.avatar + 3 + this.settings.avatar_expressions : 0;
    this.avatar = this.avatarStride ? new Float32Array(this.avatarStride * 256) : null;
    this.figure = { name: 'live', joints: this.joints, frames: 0, face: this.face, avatar: this.avatar };
    const figures = this.scene.setFigures([this.figure]);
    if (this.avatar) await this.scene.attachAvatars();
    return figures;
  }

  // a block from the worklet: `end` is the audio clock just after its last sample (s). The audio clock is
  // mapped onto the page's by the smallest (page time at arrival - end) seen so far: a block cannot arrive
  // before it was captured, so this mapping counts no time that was not spent.
  send(buffer, end) {
    if (!this.active || this.ws.readyState !== WebSocket.OPEN) return;
    this.clockOffset = Math.min(this.clockOffset, performance.now() - 1000 * end);
    this.ws.send(buffer);
    this.sent += buffer.byteLength / 2;
    this.marks.push([this.sent, end]);
  }

  message(msg) {
    if (msg.type !== 'frames') return;
    this.joints = written(this.joints, msg.joints, msg.first * this.stride);
    if (this.face && msg.face) this.face = written(this.face, msg.face, msg.first * this.faceStride);
    if (this.avatar && msg.avatar) this.avatar = written(this.avatar, msg.avatar, msg.first * this.avatarStride);
    this.received = msg.first + msg.n;
    this.serverLatencies.push(...msg.server_latency);
    const fig = this.scene.figures[0];
    if (fig) {
      fig.joints = this.joints;
      fig.face = this.face;
      fig.avatar = this.avatar;
      fig.frames = this.received;
      if (msg.first === 0) fig.offset = [-this.joints[0], -Math.min(...Array.from(msg.joints).filter((_, k) => k % 3 === 1)), -this.joints[2]];
    }
    this.onStatus(this.received, null);
  }

  // when the last sample of frame t's audio reached the worklet, on the page's clock (ms), or null if not yet sent
  capturedAt(t) {
    const need = Math.ceil(((t + 1) * this.rate) / FPS); // samples up to the end of frame t
    let lo = 0, hi = this.marks.length - 1;
    if (hi < 0 || this.marks[hi][0] < need) return null;
    while (lo < hi) {
      const mid = (lo + hi) >> 1;
      if (this.marks[mid][0] >= need) hi = mid; else lo = mid + 1;
    }
    const [after, end] = this.marks[lo]; // the block holding sample `need`: `after` samples sent with it, ending at `end`
    return 1000 * (end - (after - need) / this.rate) + this.clockOffset;
  }

  tick(dt, now) {
    this.ticks++;
    this.credit = Math.min(this.credit + dt * FPS, FPS / 4); // a slow screen (or a busy CPU) still plays 30 frames a second
    if (this.received - this.next > FPS) { // a second behind: jump to the newest, counting what is jumped over
      this.skipped += this.received - 1 - this.next;
      this.next = this.received - 1;
    }
    let drew = false;
    while (this.credit >= 1 && this.next < this.received) {
      const at = this.capturedAt(this.next);
      if (at !== null) {
        this.latencies.push(now - at);
        this.latencyFrames.push(this.next);
      }
      this.next++;
      this.credit -= 1;
      drew = true;
    }
    if (this.next > 0) this.draw(this.next - 1);
    if (drew) {
      const recent = this.latencies.slice(-150);
      this.onStatus(this.received, `latency (mic to drawn) p50 ${percentile(recent, 0.5).toFixed(0)} ms, ` +
        `p95 ${percentile(recent, 0.95).toFixed(0)} ms; server ${(1000 * percentile(this.serverLatencies.slice(-150), 0.5)).toFixed(0)} ms` +
        (this.skipped ? `; ${this.skipped} frames skipped` : ''));
    }
  }

  stop() { // whatever start() got to: the socket told (or closed), the microphone and the context released
    const was = this.active;
    this.active = false;
    if (this.ws && this.ws.readyState === WebSocket.OPEN && was) this.ws.send(JSON.stringify({ type: 'stop' }));
    else if (this.ws && this.ws.readyState <= WebSocket.OPEN) this.ws.close();
    if (this.media) this.media.getTracks().forEach((t) => t.stop());
    if (this.ctx && this.ctx.state !== 'closed') this.ctx.close();
  }
}
