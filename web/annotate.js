// The annotator's page: sign in, watch two segments in sync, choose, give a reason, next.
// Keyboard first: shortcuts act only when no control has the focus (a focused button, slider,
// checkbox or text box gets its own keys); Esc hands the focus back to the page.

import * as api from "./api.js";
import { renderChips } from "./chips.js";
import { VisibleClock } from "./clock.js";
import { openHelp, openHelpOnFirstVisit } from "./help.js";
import { Outbox, drafts } from "./outbox.js";
import { SyncedPlayer, preload } from "./player.js";
import { RationaleBox } from "./rationale.js";

const $ = (id) => document.getElementById(id);
const CHOICE_KEYS = {
  ArrowLeft: "left",
  ArrowRight: "right",
  ArrowDown: "equal",
  b: "both_bad",
  s: "skip",
};
const NAMES = { left: "Left", right: "Right", equal: "Equal", both_bad: "Both bad", skip: "Skip" };
const CONTROLS = "input, select, textarea, button, a[href], [contenteditable], dialog";
const RETRY = { first: 1000, max: 30000 };
const POLL_MS = 5000;
const state = { chips: [], last: null, editing: null, status: {} };
const clock = new VisibleClock();
let player;
let box;
let outbox;

async function main() {
  // A link may carry the token in its fragment (#token=...), which never reaches the server.
  const token = new URLSearchParams(location.hash.slice(1)).get("token");
  if (token) history.replaceState(null, "", location.pathname + location.search);
  let user;
  try {
    user = token ? await retrying(() => api.signIn(token)) : await retrying(api.me);
  } catch (e) {
    return showSignIn(e.status === 401 && !token ? "" : e.detail);
  }
  await start(user);
}

// fn() until it answers: a transient failure (server down, 5xx) is retried with backoff and
// shown as such; any other error is thrown.
async function retrying(fn, what = "Can't reach the server") {
  for (let delay = RETRY.first; ; delay = Math.min(RETRY.max, delay * 2)) {
    try {
      const result = await fn();
      setStatus("");
      return result;
    } catch (e) {
      if (!e.transient) throw e;
      setStatus(`${what}; retrying in ${Math.round(delay / 1000)} s.`);
      await new Promise((resolve) => setTimeout(resolve, delay));
    }
  }
}

// The status line has two sources: requests being retried, and answers waiting to be sent.
function setStatus(text, source = "request") {
  state.status = { ...state.status, [source]: text };
  const shown = Object.values(state.status).filter(Boolean).join(" ");
  $("status").textContent = shown;
  $("status").classList.toggle("error", Boolean(shown));
}

function showSignIn(message) {
  $("app").hidden = true;
  $("signin").hidden = false;
  $("signin-error").textContent = message;
  $("signin-form").onsubmit = async (e) => {
    e.preventDefault();
    try {
      const user = await api.signIn($("token").value.trim());
      $("signin").hidden = true;
      await start(user);
    } catch (err) {
      const text = err.transient ? "Can't reach the server; try again." : err.detail;
      $("signin-error").textContent = text;
    }
  };
}

async function start(user) {
  state.user = user;
  $("app").hidden = false;
  $("who").textContent = user.name;
  $("sign-out").onclick = async () => (await api.signOut(), location.reload());
  if (!user.project_id) {
    return showEmpty("This token is an admin token: sign in with an annotator's token to label.");
  }
  state.project = await retrying(() => api.project(user.project_id));
  $("task-text").textContent = state.project.task_text;
  player = new SyncedPlayer($("video-left"), $("video-right"), renderControls);
  box = new RationaleBox($("rationale"), $("suggestions"), state.project.id, {
    onSubmit: submit,
    onInput: saveDraft,
    chip: (n) => state.chips[n - 1],
  });
  outbox = new Outbox({
    key: `recouple.outbox.${user.id}`,
    onChange: renderOutbox,
    onAck: saved,
    onReject: refused,
  });
  bindControls();
  openHelpOnFirstVisit($("help"), $("guidelines"), state.project);
  refreshChips();
  outbox.flush();
  await advance(null);
}

function showEmpty(text) {
  $("pair").hidden = true;
  $("empty").hidden = false;
  $("empty").textContent = text;
}

// Show `next` (a prefetched reply) or, when there is none, ask for the next pair.
async function advance(next) {
  const result = next || (await retrying(() => api.nextQuery(state.project.id, outbox.queryIds)));
  await show(result);
}

async function show(result, edit = null) {
  state.result = result;
  state.current = result.query;
  if (result.progress) renderProgress(result.progress);
  if (!result.query) return showNothing(result.reason);
  const q = result.query;
  $("empty").hidden = true;
  $("pair").hidden = false;
  $("task-text").textContent = q.task_text;
  const draft = edit || drafts.get(q.query_id) || {};
  box.reset(q.rationale_prompt, draft.rationale || "");
  choose(draft.choice || null);
  state.nudged = false;
  state.key = draft.key || crypto.randomUUID();
  say(edit ? "Changing your last answer: Enter saves it, Esc goes back." : "");
  await player.load([q.left, q.right], q.fps);
  $("pair").dataset.queryId = q.query_id;
  clock.start();
  player.play().catch(() => renderControls(player));
  if (!edit) state.pending = prefetch(q.query_id);
}

function showNothing(reason) {
  const done = reason === "no open queries";
  const text = done
    ? `All done: you have labelled ${state.answered} pairs. New ones will show up here.`
    : `Nothing to label right now: ${reason}. Checking again every few seconds.`;
  showEmpty(text);
  setTimeout(() => advance(null), POLL_MS);
}

async function prefetch(currentId) {
  try {
    const next = await api.nextQuery(state.project.id, [currentId, ...outbox.queryIds]);
    if (next.query) state.warm = preload([next.query.left, next.query.right]);
    // Its progress counted the pair on screen as open; the count is refreshed after the submit.
    return { ...next, progress: null };
  } catch {
    return null;
  }
}

async function refreshProgress() {
  try {
    renderProgress(await api.progress(state.project.id));
  } catch {
    // the count catches up on the next pair
  }
}

function renderProgress({ answered, open }) {
  state.answered = answered;
  const total = answered + open;
  $("progress").textContent = `${answered} / ${total} labelled · ${open} open`;
  $("progress-bar").max = Math.max(1, total);
  $("progress-bar").value = answered;
}

async function refreshChips() {
  try {
    const data = await api.rationales(state.project.id, "", 9);
    state.chips = data.items.map((i) => i.text);
  } catch {
    return; // keep the chips we have
  }
  renderChips($("chips"), state.chips, takeChip);
}

function takeChip(n) {
  if (!state.chips[n - 1]) return;
  box.value = state.chips[n - 1];
  saveDraft();
  if (state.choice) $("rationale").focus({ preventScroll: true });
}

function choose(choice) {
  state.choice = choice;
  document.querySelectorAll("[data-choice]").forEach((b) => {
    const on = b.dataset.choice === choice;
    b.classList.toggle("selected", on);
    b.setAttribute("aria-pressed", String(on));
  });
  $("submit").disabled = !choice;
  if (choice) say("");
}

function saveDraft() {
  if (!state.current || state.editing) return;
  const draft = { choice: state.choice, rationale: $("rationale").value, key: state.key };
  drafts.set(state.current.query_id, draft);
}

function say(text) {
  $("message").textContent = text;
}

async function submit() {
  if (!state.current || state.busy) return;
  if (!state.choice) return say("Choose first: ← left, → right, ↓ equal, B both bad, S skip.");
  if (!box.value && state.choice !== "skip" && !state.nudged) {
    state.nudged = true;
    return say("No reason given: a few words (or a chip, 1–9) help. Enter again submits without.");
  }
  state.busy = true;
  try {
    focusPage();
    await (state.editing ? saveEdit() : saveNew());
  } finally {
    state.busy = false;
  }
}

async function saveNew() {
  const q = state.current;
  const body = {
    choice: state.choice,
    rationale: box.value,
    replays: player.replays,
    idempotency_key: state.key,
    seconds_on_screen: clock.seconds,
  };
  outbox.add({ queryId: q.query_id, body, revise: false, label: describe(body) });
  drafts.clear(q.query_id);
  state.last = { result: state.result, choice: body.choice, rationale: body.rationale };
  await advance(await state.pending);
}

async function saveEdit() {
  const body = { choice: state.choice, rationale: box.value };
  outbox.add({ queryId: state.current.query_id, body, revise: true, label: describe(body) });
  const back = state.editing;
  state.editing = null;
  await show(back);
}

function describe({ choice, rationale }) {
  return rationale ? `${NAMES[choice]}, '${rationale}'` : NAMES[choice];
}

// U: bring the last answered pair back with its answer, to change it.
async function undo() {
  if (!state.last || state.editing || state.busy) return;
  const { result, choice, rationale } = state.last;
  state.last = null;
  saveDraft();
  state.editing = state.result;
  await show({ ...result, progress: null }, { choice, rationale });
}

async function cancelEdit() {
  const back = state.editing;
  state.editing = null;
  await show(back);
}

function saved(entry) {
  toast(entry.revise ? `Changed: ${entry.label}` : `Saved: ${entry.label} (U to undo)`);
  refreshProgress();
  refreshChips();
}

function refused(entry, error) {
  const text =
    error.status === 409
      ? "Not saved: that pair had already been answered (in another tab?). Moving on."
      : `Not saved: ${error.detail}`;
  say(text);
  if (state.last && state.last.result.query?.query_id === entry.queryId) state.last = null;
  refreshProgress();
}

function renderOutbox({ waiting, retryIn }) {
  if (!waiting) return setStatus("", "outbox");
  const answers = waiting === 1 ? "1 answer" : `${waiting} answers`;
  const seconds = Math.round(retryIn / 1000);
  setStatus(`Not saved yet (${answers} waiting), retrying in ${seconds} s.`, "outbox");
}

function toast(text) {
  const el = $("toast");
  el.textContent = text;
  el.hidden = false;
  clearTimeout(state.toastTimer);
  state.toastTimer = setTimeout(() => (el.hidden = true), 6000);
}

function focusPage() {
  $("app").focus({ preventScroll: true });
}

function bindControls() {
  $("play").onclick = () => player.toggle();
  $("restart").onclick = () => player.restart();
  $("back").onclick = () => player.step(-1);
  $("forward").onclick = () => player.step(1);
  $("scrubber").oninput = (e) => player.scrub(Number(e.target.value));
  $("scrubber").onchange = () => player.countSeek();
  $("speed").onchange = (e) => player.setRate(Number(e.target.value));
  $("loop").onchange = (e) => (player.loop = e.target.checked);
  $("submit").onclick = submit;
  $("help-open").onclick = showHelp;
  $("help").addEventListener("close", focusPage);
  const all = (selector, f) => document.querySelectorAll(selector).forEach(f);
  all("[data-choice]", (b) => (b.onclick = () => pick(b.dataset.choice)));
  all("[data-zoom]", (b) => (b.onclick = () => zoom(b.dataset.zoom)));
  all("video", (v) => (v.onclick = () => zoom(v.id.replace("video-", ""))));
  // A mouse click on a button must not keep the focus, or the keys would stop working.
  const keepFocus = (e) => e.preventDefault();
  all(".controls button, .choices button, .zoom", (b) => (b.onmousedown = keepFocus));
  document.addEventListener("keydown", onKey);
}

function zoom(side) {
  const videos = $("videos");
  const on = videos.dataset.zoom !== side;
  if (on) videos.dataset.zoom = side;
  else delete videos.dataset.zoom;
  document.querySelectorAll("[data-zoom]").forEach((b) => {
    b.setAttribute("aria-pressed", String(on && b.dataset.zoom === side));
  });
}

function pick(choice) {
  choose(choice);
  saveDraft();
  if (choice === "skip") return submit();
  $("rationale").focus({ preventScroll: true });
}

function onKey(e) {
  if (e.ctrlKey || e.metaKey || e.altKey || e.defaultPrevented) return;
  if (e.target instanceof Element && e.target.closest(CONTROLS)) {
    if (e.key === "Escape" && !$("help").open) (e.preventDefault(), focusPage());
    return;
  }
  const action = shortcut(e.key.length === 1 ? e.key.toLowerCase() : e.key);
  if (!action) return;
  e.preventDefault();
  action();
}

function shortcut(key) {
  if (key === "?") return showHelp;
  if (key === "u") return undo;
  if (key === "Escape" && $("videos").dataset.zoom) return () => zoom($("videos").dataset.zoom);
  if (key === "Escape" && state.editing) return cancelEdit;
  if (!state.current) return null;
  if (CHOICE_KEYS[key]) return () => pick(CHOICE_KEYS[key]);
  if (/^[1-9]$/.test(key)) return () => takeChip(Number(key));
  const actions = {
    " ": () => player.toggle(),
    ",": () => player.step(-1),
    ".": () => player.step(1),
    r: () => player.restart(),
    Enter: submit,
  };
  return actions[key] || null;
}

function showHelp() {
  openHelp($("help"), $("guidelines"), state.project?.guidelines);
}

function renderControls(p) {
  if (!p.sides) return;
  const scrubber = $("scrubber");
  scrubber.max = String(p.steps - 1);
  scrubber.value = String(p.frame);
  $("frame-label").textContent = `${p.frame + 1} / ${p.steps}`;
  $("play").textContent = p.playing ? "❚❚" : "▶︎";
  $("play").setAttribute("aria-label", p.playing ? "Pause (Space)" : "Play (Space)");
}

main().catch((e) => say(e.detail || e.message));
