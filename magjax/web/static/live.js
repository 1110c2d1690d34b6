// Live gestures: the microphone (getUserMedia, an AudioWorklet at 16 kHz) as 16-bit PCM over a WebSocket to
// the server's GestureStream; frames come back in bursts (one per hop) and are drawn at 30 fps as they
// arrive. Latency of a frame: from when the block holding the end of its audio left the microphone's
// worklet to when the frame was drawn (the page's clock; the worklet's own 20-ms block is not counted).
const RATE = 16000;
const FPS = 30;

function percentile(xs, q) {
  if (!xs.length) return NaN;
  const s = [...xs].sort((a, b) => a - b);
  return s[Math.min(s.length - 1, Math.floor(q * (s.length - 1) + 0.5))];
}

export class LiveClient {
  constructor(scene, skeleton, { speaker, onError, onStatus, draw }) {
    this.scene = scene;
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
    this.marks = []; // [samples sent after the block, when it was sent (ms)]
    this.sent = 0;
    this.ticks = 0; // screen refreshes drawn while live
    this.latencies = []; // ms, mic -> drawn, per frame drawn
    this.serverLatencies = []; // s, the server's push -> frames out, per frame
  }

  async start() {
    const proto = location.protocol === 'https:' ? 'wss' : 'ws';
    this.ws = new WebSocket(`${proto}://${location.host}/ws/live`);
    this.ws.binaryType = 'arraybuffer';
    const ready = new Promise((resolve, reject) => {
      this.ws.onmessage = (e) => {
        const msg = JSON.parse(e.data);
        if (msg.type === 'ready') resolve(msg);
        else if (msg.type === 'error') reject(new Error(msg.message));
        else this.message(msg);
      };
      this.ws.onerror = () => reject(new Error('magjax: error: the live connection failed (is magjax serve running?)'));
      this.ws.onclose = () => { if (this.active) this.onError('magjax: error: the server closed the live connection'); };
    });
    await new Promise((resolve, reject) => {
      this.ws.onopen = resolve;
      this.ws.onerror = () => reject(new Error('magjax: error: cannot open the live connection'));
    });
    this.ws.send(JSON.stringify({ type: 'start', speaker: this.speaker, rate: RATE }));
    this.settings = await ready;
    this.ws.onmessage = (e) => {
      const msg = JSON.parse(e.data);
      if (msg.type === 'error') this.onError(msg.message);
      else this.message(msg);
    };
    this.media = await navigator.mediaDevices.getUserMedia({
      audio: { channelCount: 1, echoCancellation: false, noiseSuppression: false, autoGainControl: false },
    });
    this.ctx = new AudioContext({ sampleRate: RATE });
    await this.ctx.audioWorklet.addModule('/static/pcm-worklet.js');
    this.node = new AudioWorkletNode(this.ctx, 'pcm-capture');
    this.node.port.onmessage = (e) => this.send(e.data);
    this.ctx.createMediaStreamSource(this.media).connect(this.node);
    this.active = true;
    this.figure = { name: 'live', joints: this.joints, frames: 0 };
    return this.scene.setFigures([this.figure]);
  }

  send(buffer) {
    if (!this.active || this.ws.readyState !== WebSocket.OPEN) return;
    this.ws.send(buffer);
    this.sent += buffer.byteLength / 2;
    this.marks.push([this.sent, performance.now()]);
  }

  message(msg) {
    if (msg.type !== 'frames') return;
    const need = (msg.first + msg.n) * this.stride;
    if (need > this.joints.length) {
      const grown = new Float32Array(Math.max(need, 2 * this.joints.length));
      grown.set(this.joints);
      this.joints = grown;
    }
    this.joints.set(msg.joints, msg.first * this.stride);
    this.received = msg.first + msg.n;
    this.serverLatencies.push(...msg.server_latency);
    const fig = this.scene.figures[0];
    if (fig) {
      fig.joints = this.joints;
      fig.frames = this.received;
      if (msg.first === 0) fig.offset = [-this.joints[0], -Math.min(...Array.from(msg.joints).filter((_, k) => k % 3 === 1)), -this.joints[2]];
    }
    this.onStatus(this.received, null);
  }

  // when the block holding the end of frame t's audio was sent (ms), or null if not yet
  sentAt(t) {
    const need = Math.ceil(((t + 1) * RATE) / FPS);
    let lo = 0, hi = this.marks.length - 1;
    if (hi < 0 || this.marks[hi][0] < need) return null;
    while (lo < hi) {
      const mid = (lo + hi) >> 1;
      if (this.marks[mid][0] >= need) hi = mid; else lo = mid + 1;
    }
    return this.marks[lo][1];
  }

  tick(dt, now) {
    this.ticks++;
    this.credit = Math.min(this.credit + dt * FPS, FPS / 4); // a slow screen (or a busy CPU) still plays 30 frames a second
    if (this.received - this.next > FPS) this.next = this.received - 1; // a second behind: jump to the newest
    let drew = false;
    while (this.credit >= 1 && this.next < this.received) {
      const at = this.sentAt(this.next);
      if (at !== null) this.latencies.push(now - at);
      this.next++;
      this.credit -= 1;
      drew = true;
    }
    if (this.next > 0) this.draw(this.next - 1);
    if (drew) {
      const recent = this.latencies.slice(-150);
      this.onStatus(this.received, `latency (mic to drawn) p50 ${percentile(recent, 0.5).toFixed(0)} ms, ` +
        `p95 ${percentile(recent, 0.95).toFixed(0)} ms; server ${(1000 * percentile(this.serverLatencies.slice(-150), 0.5)).toFixed(0)} ms`);
    }
  }

  stop() {
    if (!this.active) return;
    this.active = false;
    if (this.ws && this.ws.readyState === WebSocket.OPEN) this.ws.send(JSON.stringify({ type: 'stop' }));
    if (this.media) this.media.getTracks().forEach((t) => t.stop());
    if (this.ctx) this.ctx.close();
  }
}
