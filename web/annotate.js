// The annotator's page: sign in, watch two segments in sync, choose, give a reason, next.

import * as api from "./api.js";
import { SyncedPlayer, preload } from "./player.js";
import { RationaleBox } from "./rationale.js";

const $ = (id) => document.getElementById(id);
const KEY_CHOICES = { ArrowLeft: "left", ArrowRight: "right", ArrowDown: "equal", b: "both_bad" };
const state = { user: null, project: null, current: null, pending: null, choice: null };
let player;
let box;

async function main() {
  // A link may carry the token in its fragment (#token=...), which never reaches the server.
  const token = new URLSearchParams(location.hash.slice(1)).get("token");
  if (token) {
    history.replaceState(null, "", location.pathname + location.search);
    try {
      await api.signIn(token);
    } catch (e) {
      return showSignIn(e.detail);
    }
  }
  try {
    state.user = await api.me();
  } catch (e) {
    return showSignIn(e.status === 401 ? "" : e.message);
  }
  await start();
}

function showSignIn(message = "") {
  $("app").hidden = true;
  $("signin").hidden = false;
  $("signin-error").textContent = message;
  $("signin-form").onsubmit = async (e) => {
    e.preventDefault();
    try {
      state.user = await api.signIn($("token").value.trim());
      $("signin").hidden = true;
      await start();
    } catch (err) {
      $("signin-error").textContent = err.detail || err.message;
    }
  };
}

async function start() {
  $("app").hidden = false;
  $("who").textContent = state.user.name;
  $("sign-out").onclick = async () => (await api.signOut(), location.reload());
  if (!state.user.project_id) {
    return showEmpty("This token is an admin token: sign in with an annotator's token to label.");
  }
  state.project = await api.project(state.user.project_id);
  $("task-text").textContent = state.project.task_text;
  player = new SyncedPlayer($("video-left"), $("video-right"), renderControls);
  box = new RationaleBox($("rationale"), $("suggestions"), state.project.id, submit);
  bindControls();
  await show(await api.nextQuery(state.project.id, []));
}

function showEmpty(text) {
  $("pair").hidden = true;
  $("empty").hidden = false;
  $("empty").textContent = text;
}

async function show(result) {
  state.current = result.query;
  renderProgress(result.progress);
  if (!result.query) {
    showEmpty(`Nothing to label right now: ${result.reason}.`);
    setTimeout(async () => show(await api.nextQuery(state.project.id, [])), 5000);
    return;
  }
  const q = result.query;
  $("empty").hidden = true;
  $("pair").hidden = false;
  $("task-text").textContent = q.task_text;
  box.reset(q.rationale_prompt);
  choose(null);
  state.key = crypto.randomUUID();
  await player.load([q.left, q.right], q.fps);
  $("pair").dataset.queryId = q.query_id;
  state.shownAt = performance.now();
  player.play().catch(() => renderControls(player));
  state.pending = prefetch(q.query_id);
}

async function prefetch(currentId) {
  try {
    const next = await api.nextQuery(state.project.id, [currentId]);
    if (next.query) state.warm = preload([next.query.left, next.query.right]);
    return next;
  } catch {
    return null;
  }
}

function renderProgress(progress) {
  state.answered = progress.answered;
  $("progress").textContent = `${progress.answered} labelled · ${progress.open} open`;
}

function choose(choice) {
  state.choice = choice;
  document.querySelectorAll("[data-choice]").forEach((b) => {
    b.classList.toggle("selected", b.dataset.choice === choice);
  });
  $("submit").disabled = !choice;
  if (choice) $("message").textContent = "";
}

async function submit() {
  if (!state.current || state.busy) return;
  if (!state.choice) {
    $("message").textContent = "Choose first: ← left, → right, ↓ equal, or S to skip.";
    return;
  }
  state.busy = true;
  const body = {
    choice: state.choice,
    rationale: box.value,
    replays: player.replays,
    idempotency_key: state.key,
    seconds_on_screen: (performance.now() - state.shownAt) / 1000,
  };
  try {
    await sendWithRetry(state.current.query_id, body);
    const next = (await state.pending) || (await api.nextQuery(state.project.id, []));
    next.progress.answered = Math.max(next.progress.answered, state.answered + 1);
    await show(next);
  } catch (e) {
    $("message").textContent = e.detail || e.message;
  } finally {
    state.busy = false;
  }
}

async function sendWithRetry(queryId, body) {
  try {
    return await api.submitAnnotation(queryId, body);
  } catch (e) {
    if (e instanceof api.ApiError) throw e;
    return api.submitAnnotation(queryId, body); // network hiccup: same key, so no duplicate
  }
}

function bindControls() {
  $("play").onclick = () => player.toggle();
  $("restart").onclick = () => player.restart();
  $("back").onclick = () => player.step(-1);
  $("forward").onclick = () => player.step(1);
  $("scrubber").oninput = (e) => (player.pause(), player.seekFrame(Number(e.target.value)));
  $("speed").onchange = (e) => player.setRate(Number(e.target.value));
  $("loop").onchange = (e) => (player.loop = e.target.checked);
  $("submit").onclick = submit;
  document.querySelectorAll("[data-choice]").forEach((b) => {
    b.onclick = () => pick(b.dataset.choice);
  });
  document.addEventListener("keydown", onKey);
}

function pick(choice) {
  choose(choice);
  if (choice === "skip") return submit();
  $("rationale").focus();
}

function onKey(e) {
  const t = e.target;
  const typing = t instanceof HTMLInputElement && t.type === "text";
  if (typing || t instanceof HTMLSelectElement || e.ctrlKey || e.metaKey || e.altKey) return;
  const key = e.key.length === 1 ? e.key.toLowerCase() : e.key;
  const actions = {
    " ": () => player.toggle(),
    ",": () => player.step(-1),
    ".": () => player.step(1),
    r: () => player.restart(),
    s: () => pick("skip"),
    Enter: () => submit(),
  };
  const action = KEY_CHOICES[key] ? () => pick(KEY_CHOICES[key]) : actions[key];
  if (!action || !state.current) return;
  e.preventDefault();
  action();
}

function renderControls(p) {
  if (!p.sides) return;
  const scrubber = $("scrubber");
  scrubber.max = String(p.steps - 1);
  scrubber.value = String(p.frame);
  $("frame-label").textContent = `${p.frame + 1} / ${p.steps}`;
  $("play").textContent = p.playing ? "❚❚" : "▶︎";
}

main().catch((e) => {
  $("message").textContent = e.detail || e.message;
});
