// Time a pair is on screen, leaving out time with the tab hidden (honest timing data).

export class VisibleClock {
  constructor() {
    this.start();
    document.addEventListener("visibilitychange", () => this.onVisibility());
  }

  start() {
    const now = performance.now();
    this.shownAt = now;
    this.hiddenMs = 0;
    this.hiddenAt = document.hidden ? now : null;
  }

  get seconds() {
    const now = performance.now();
    const hidden = this.hiddenMs + (this.hiddenAt === null ? 0 : now - this.hiddenAt);
    return Math.max(0, now - this.shownAt - hidden) / 1000;
  }

  onVisibility() {
    if (document.hidden) this.hiddenAt = performance.now();
    else if (this.hiddenAt !== null) {
      this.hiddenMs += performance.now() - this.hiddenAt;
      this.hiddenAt = null;
    }
  }
}
