"""The annotator's page in Chromium: submit → next pair playable, and key presses per label.

Starts the service in its own process (uvicorn on 127.0.0.1, SQLite in a temporary folder),
seeds a project with 64x64 uploaded frames (random pixels, or with ``--frames scene`` a square
sliding over a floor; shown at the default render size, 256, after the server's 4x
enlargement) and enough 40-step pairs, then drives Debian's
Chromium through Playwright with the keyboard alone over ``--pairs`` pairs: a choice key, a
reason (a chip's digit when the reason is one of the chips, typed otherwise), Enter; every
tenth pair is skipped with S. It prints, in milliseconds, the time from the Enter key to both
videos of the next pair playing (the ``playing`` event of each), and the key presses per label.
Seconds of input are the key presses at an assumed pace (``--key-ms``), not a measurement.

    .venv/bin/python bench/annotator_page.py [--pairs 50] [--key-ms 200] [--frames noise|scene]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from api_latency import free_port, seed, start_server
from playwright.sync_api import Page, sync_playwright

from server.config import Settings

CHROMIUM = "/usr/bin/chromium"
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--no-first-run"]
REASONS = ["avoids the wall", "faster to the goal", "smoother path", "hits the wall", "stops short"]
CHOICE_KEYS = ["ArrowLeft", "ArrowRight", "ArrowDown"]
# Page-side timestamps: the last Enter, and every video's playing events.
PROBE = """
window.__enter = 0; window.__playing = {left: [], right: []};
document.addEventListener('keydown', e => {
  if (e.key === 'Enter') window.__enter = performance.now();
}, true);
document.addEventListener('playing', e => {
  const side = e.target.id === 'video-left' ? 'left' : 'right';
  window.__playing[side].push(performance.now());
}, true);
"""
PLAYABLE_AFTER_ENTER = """(before) => {
  const id = document.getElementById('pair').dataset.queryId;
  const t = window.__enter, p = window.__playing;
  const left = p.left.find(x => x > t), right = p.right.find(x => x > t);
  return id !== before && left !== undefined && right !== undefined
    ? Math.max(left, right) - t : null;
}"""


@dataclass
class Session:
    """What the scripted annotator did."""

    latencies_ms: list[float] = field(default_factory=list)
    keys: list[int] = field(default_factory=list)
    typed_keys: list[int] = field(default_factory=list)  # the same labels, every reason typed
    chips_used: int = 0


def chip_for(page: Page, reason: str) -> str | None:
    """The digit of the chip showing ``reason``, if there is one."""
    digit: str | None = page.evaluate(
        """(reason) => {
             const b = [...document.querySelectorAll('[data-chip]')]
               .find(b => b.textContent.trim().endsWith(reason));
             return b ? b.dataset.chip : null; }""",
        reason,
    )
    return digit


def answer(page: Page, i: int, session: Session) -> None:
    """Answer pair ``i`` with the keyboard, counting the key presses."""
    if i % 10 == 9:
        page.keyboard.press("s")
        session.keys.append(1)
        session.typed_keys.append(1)
        return
    reason = REASONS[i % len(REASONS)]
    page.keyboard.press(CHOICE_KEYS[i % len(CHOICE_KEYS)])
    digit = chip_for(page, reason)
    if digit is not None:
        page.keyboard.press(digit)
        session.chips_used += 1
    else:
        page.keyboard.type(reason)
    page.keyboard.press("Enter")
    session.keys.append(2 + (1 if digit is not None else len(reason)))
    session.typed_keys.append(2 + len(reason))


def run(base: str, token: str, pairs: int) -> Session:
    """Label ``pairs`` pairs in Chromium; the latency of each submit → next pair playable."""
    session = Session()
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
        page = browser.new_page(viewport={"width": 1280, "height": 720})
        page.add_init_script(PROBE)
        page.goto(f"{base}/web/#token={token}")
        page.wait_for_selector("#pair[data-query-id]", timeout=30_000)
        for i in range(pairs):
            before = page.get_attribute("#pair", "data-query-id")
            answer(page, i, session)
            handle = page.wait_for_function(PLAYABLE_AFTER_ENTER, arg=before, timeout=30_000)
            if i % 10 != 9:  # a skip has no Enter: its latency is not comparable
                session.latencies_ms.append(float(handle.json_value()))
        page.wait_for_function(
            f"() => document.getElementById('progress').textContent.startsWith('{pairs} / ')",
            timeout=30_000,
        )
        browser.close()
    return session


def report(session: Session, key_ms: float) -> None:
    """Print the table."""
    ms = np.array(session.latencies_ms)
    keys, typed = np.array(session.keys), np.array(session.typed_keys)
    print(f"{len(keys)} labels, {session.chips_used} reasons taken from a chip")
    print("| measure | value |")
    print("|---|---|")
    print(f"| submit → next pair playable, p50 (ms, n={len(ms)}) | {np.percentile(ms, 50):.0f} |")
    print(f"| submit → next pair playable, p95 (ms) | {np.percentile(ms, 95):.0f} |")
    print(f"| key presses per label (chips) | {keys.mean():.2f} |")
    print(f"| key presses per label (every reason typed) | {typed.mean():.2f} |")
    for name, counts in (("chips", keys), ("typed", typed)):
        seconds = counts.mean() * key_ms / 1000
        print(f"| seconds of input per label at {key_ms:.0f} ms/key ({name}) | {seconds:.2f} |")


def main() -> int:
    """Seed, serve, label, print."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=50)
    parser.add_argument("--key-ms", type=float, default=200.0, help="assumed time per key press")
    parser.add_argument(
        "--frames",
        choices=["noise", "scene"],
        default="noise",
        help="64x64 random pixels (the encoder's worst case) or a square on a floor",
    )
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        settings = Settings(data_dir=Path(tmp))
        _, tokens, _ = seed(settings, args.pairs + 5, 1, args.frames)
        port = free_port()
        server = start_server(settings, port)
        try:
            session = run(f"http://127.0.0.1:{port}", tokens[0], args.pairs)
        finally:
            server.terminate()
            server.wait(timeout=20)
    report(session, args.key_ms)
    return 0


if __name__ == "__main__":
    sys.exit(main())
