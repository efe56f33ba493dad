// Two <video> elements on one clock: the left one leads, the right one follows it.
// Each side plays its own window [start, end) of its trajectory's video. `replays` counts what
// the annotator did to see a pair again (from the start, play after the end, a scrubber seek),
// never the automatic loop.

const DRIFT = 0.04; // seconds of disagreement tolerated before the follower is re-seeked

export class SyncedPlayer {
  constructor(left, right, onTick) {
    this.videos = [left, right];
    this.onTick = onTick;
    this.loop = true;
    this.rate = 1;
    this.replays = 0;
    this.raf = 0;
  }

  // Load a pair: sides = [{video_url, start_time, end_time, steps}, ...]; resolves when both
  // videos have data at their start frame.
  async load(sides, fps) {
    this.pause();
    this.sides = sides;
    this.fps = fps;
    this.steps = Math.min(sides[0].steps, sides[1].steps);
    this.duration = this.steps / fps;
    this.replays = 0;
    await Promise.all(this.videos.map((v, i) => loadVideo(v, sides[i].video_url)));
    await this.seekFrame(0);
  }

  get playing() {
    return !this.videos[0].paused;
  }

  // Seconds into the segment, from the leading video.
  get time() {
    return clamp(this.videos[0].currentTime - this.sides[0].start_time, 0, this.duration);
  }

  get frame() {
    return Math.min(this.steps - 1, Math.floor(this.time * this.fps + 1e-6));
  }

  async play() {
    if (this.time >= this.duration - 0.5 / this.fps) await this.restart();
    this.videos.forEach((v) => (v.playbackRate = this.rate));
    await Promise.all(this.videos.map((v) => v.play()));
    this.tick();
  }

  pause() {
    cancelAnimationFrame(this.raf);
    this.videos.forEach((v) => v.pause());
    this.onTick?.(this);
  }

  toggle() {
    return this.playing ? this.pause() : this.play();
  }

  setRate(rate) {
    this.rate = rate;
    this.videos.forEach((v) => (v.playbackRate = rate));
  }

  // Show frame i on both sides (mid-frame time, so rounding never shows the neighbour).
  async seekFrame(i) {
    const frame = clamp(i, 0, this.steps - 1);
    const offset = (frame + 0.5) / this.fps;
    await Promise.all(this.videos.map((v, k) => seek(v, this.sides[k].start_time + offset)));
    this.onTick?.(this);
  }

  async step(delta) {
    this.pause();
    await this.seekFrame(this.frame + delta);
  }

  async restart() {
    this.replays += 1;
    await this.seekFrame(0);
  }

  // The scrubber is at frame i: pause without redrawing the controls (that would move the
  // scrubber back before its value is read), then show the frame.
  async scrub(i) {
    if (this.playing) {
      cancelAnimationFrame(this.raf);
      this.videos.forEach((v) => v.pause());
    }
    await this.seekFrame(i);
  }

  // A scrubber move ended: one seek of the annotator's own.
  countSeek() {
    this.replays += 1;
  }

  tick() {
    const [lead, follow] = this.videos;
    const t = lead.currentTime - this.sides[0].start_time;
    if (t >= this.duration) {
      if (this.loop) {
        this.videos.forEach((v, k) => (v.currentTime = this.sides[k].start_time));
      } else {
        this.pause();
        return;
      }
    } else {
      const want = this.sides[1].start_time + t;
      if (Math.abs(follow.currentTime - want) > DRIFT) follow.currentTime = want;
      if (follow.paused && !lead.paused) follow.play();
    }
    this.onTick?.(this);
    if (!lead.paused) this.raf = requestAnimationFrame(() => this.tick());
  }
}

function clamp(x, lo, hi) {
  return Math.max(lo, Math.min(hi, x));
}

function loadVideo(video, url) {
  return new Promise((resolve, reject) => {
    if (video.dataset.src === url && video.readyState >= 2) return resolve();
    const ok = () => (cleanup(), resolve());
    const fail = () => (cleanup(), reject(new Error(`video failed to load: ${url}`)));
    const cleanup = () => {
      video.removeEventListener("loadeddata", ok);
      video.removeEventListener("error", fail);
    };
    video.addEventListener("loadeddata", ok);
    video.addEventListener("error", fail);
    video.dataset.src = url;
    video.src = url;
    video.load();
  });
}

function seek(video, time) {
  return new Promise((resolve) => {
    if (Math.abs(video.currentTime - time) < 1e-3) return resolve();
    video.addEventListener("seeked", () => resolve(), { once: true });
    video.currentTime = time;
  });
}

// Warm the browser cache for a pair that comes next.
export function preload(sides) {
  return sides.map((side) => {
    const v = document.createElement("video");
    v.preload = "auto";
    v.muted = true;
    v.src = side.video_url;
    return v;
  });
}
