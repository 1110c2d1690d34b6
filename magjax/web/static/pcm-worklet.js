// AudioWorklet: the microphone's samples (mono, the context's rate) as 16-bit PCM blocks of 320 samples
// (20 ms at 16 kHz), posted to the page with the audio clock's time just after the block's last sample
// (`end`, seconds of context time), which the page sends over the WebSocket as it comes.
class PcmCapture extends AudioWorkletProcessor {
  constructor() {
    super();
    this.block = new Int16Array(320);
    this.fill = 0;
  }

  process(inputs) {
    const channel = inputs[0] && inputs[0][0];
    if (!channel) return true;
    for (let i = 0; i < channel.length; i++) {
      const x = Math.max(-1, Math.min(1, channel[i]));
      this.block[this.fill++] = x < 0 ? x * 32768 : x * 32767;
      if (this.fill === this.block.length) {
        this.port.postMessage({ pcm: this.block.buffer, end: currentTime + (i + 1) / sampleRate }, [this.block.buffer]);
        this.block = new Int16Array(320);
        this.fill = 0;
      }
    }
    return true;
  }
}

registerProcessor('pcm-capture', PcmCapture);
