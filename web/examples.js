// The guidelines' example pairs: each one two small videos side by side, looping their segment
// window in step, with the intended answer and reason under them. They play only while the
// help is open (startExamples / stopExamples), so a closed dialog costs no decoding.

const ANSWERS = {
  a: "Left is better",
  b: "Right is better",
  equal: "Equal",
  both_bad: "Both bad",
};

export function renderExamples(container, items) {
  container.replaceChildren(...items.map(exampleFigure));
  container.hidden = items.length === 0;
}

function exampleFigure(item, i) {
  const figure = document.createElement("figure");
  figure.className = "example";
  const pair = document.createElement("div");
  pair.className = "example-videos";
  pair.append(exampleVideo(item.left, `Example ${i + 1}, left`, item.fps));
  pair.append(exampleVideo(item.right, `Example ${i + 1}, right`, item.fps));
  const caption = document.createElement("figcaption");
  const answer = Object.assign(document.createElement("strong"), {
    textContent: ANSWERS[item.answer] || item.answer,
  });
  caption.append(answer, `: ${item.rationale}`);
  figure.append(pair, caption);
  return figure;
}

function exampleVideo(side, name, fps) {
  const video = document.createElement("video");
  video.muted = true;
  video.playsInline = true;
  video.preload = "metadata";
  video.setAttribute("aria-label", name);
  video.dataset.start = String(side.start_time + 0.5 / fps); // mid-frame: never the neighbour
  video.dataset.end = String(side.end_time);
  video.dataset.src = side.video_url;
  return video;
}

export function startExamples(container) {
  container.querySelectorAll("video").forEach((video) => {
    if (!video.src) {
      video.src = video.dataset.src;
      video.addEventListener("loadedmetadata", () => rewind(video), { once: true });
    }
    video.dataset.playing = "1";
    loopWithin(video);
    video.play().catch(() => {}); // not loaded yet: loadedmetadata starts it
  });
}

export function stopExamples(container) {
  container.querySelectorAll("video").forEach((video) => {
    delete video.dataset.playing;
    video.pause();
  });
}

function rewind(video) {
  video.currentTime = Number(video.dataset.start);
  if (video.dataset.playing) video.play().catch(() => {});
}

// Back to the window's start once a frame past its end is shown (per decoded frame where the
// browser tells us, else on timeupdate).
function loopWithin(video) {
  const check = () => {
    if (video.currentTime >= Number(video.dataset.end) || video.ended) rewind(video);
  };
  if ("requestVideoFrameCallback" in video) {
    const onFrame = () => {
      if (!video.dataset.playing) return;
      check();
      video.requestVideoFrameCallback(onFrame);
    };
    video.requestVideoFrameCallback(onFrame);
  } else {
    video.ontimeupdate = check;
  }
  video.onended = () => rewind(video);
}
