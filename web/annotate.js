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
import { expired, openRecent } from "./recent.js";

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
const POLL_MS = 5000;
const state = { chips: [], examples: [], last: null, editing: null, status: {}, pollTimer: null };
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

// fn() until the server answers, the wait shown on the status line.
const retrying = (fn) =>
  api.retrying(fn, (delay) =>
    setStatus(delay ? `Can't reach the server; retrying in ${Math.round(delay / 1000)} s.` : ""),
  );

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
  state.examples = await loadExamples();
  openHelpOnFirstVisit($("help"), state.project, state.examples);
  refreshChips();
  outbox.flush();
  cleanDrafts();
  await advance(null);
}

async function loadExamples() {
  try {
    return (await api.examples(state.project.id)).items;
  } catch {
    return []; // the guidelines still show; their examples come with the next visit
  }
}

// Drop the drafts nobody will use again: pairs answered (here, in another tab: the server's
// revisable list knows the recent ones), pairs whose lease has ended, old ones. Never the outbox.
async function cleanDrafts() {
  let answered = [];
  try {
    answered = (await api.recentAnswers(state.project.id)).items.map((i) => i.query.query_id);
  } catch {
    // the lease and age bounds still apply
  }
  drafts.clean(new Set(answered));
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
  clearTimeout(state.pollTimer); // a pair on screen (an edit from the finished screen too)
  const q = result.query;
  $("empty").hidden = true;
  $("pair").hidden = false;
  $("task-text").textContent = q.task_text;
  const draft = edit || drafts.get(q.query_id) || {};
  box.reset(q.rationale_prompt, draft.rationale || "");
  choose(draft.choice || null);
  state.nudged = false;
  state.key = draft.key || crypto.randomUUID();
  say(edit ? `Changing ${edit.which || "your last answer"}: Enter saves it, Esc goes back.` : "");
  try {
    await player.load([q.left, q.right], q.fps);
  } catch (e) {
    say(`${e.message}. S skips this pair.`); // the pair can still be answered or skipped
  }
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
  // One poll at a time: coming back here after an undo or an edit must not start a second loop.
  clearTimeout(state.pollTimer);
  state.pollTimer = setTimeout(() => advance(null), POLL_MS);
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
    b.setAttribute("aria-pressed", String(b.dataset.choice === choice));
  });
  $("submit").disabled = !choice;
  if (choice) say("");
}

function saveDraft() {
  if (!state.current || state.editing) return;
  const draft = {
    choice: state.choice,
    rationale: $("rationale").value,
    key: state.key,
    leaseUntil: state.current.lease_until,
  };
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

// H: the answers that can still be changed; one picked comes back like an undo.
async function showRecent() {
  if (state.busy || !state.project) return;
  let items;
  try {
    items = (await retrying(() => api.recentAnswers(state.project.id))).items;
  } catch (e) {
    return say(`Can't list your answers: ${e.detail}`);
  }
  openRecent($("recent"), items, reopen);
}

async function reopen(item) {
  if (expired(item)) return say(LEASE_ENDED);
  if (state.current?.query_id === item.query.query_id && state.editing) return;
  if (!state.editing) {
    saveDraft();
    state.editing = state.result;
  }
  const which = "an earlier answer";
  await show({ query: item.query, progress: null }, { ...item, which });
}

async function cancelEdit() {
  const back = state.editing;
  state.editing = null;
  await show(back);
}

function saved(entry) {
  toast(entry.revise ? `Changed: ${entry.label}` : `Saved: ${entry.label} (U to undo)`);
  drafts.clean(); // a long session drops the drafts whose lease ended without a reload
  refreshProgress();
  refreshChips();
}

const LEASE_ENDED =
  "Not changed: the time to change that answer has ended (an answer can be changed until its" +
  " pair's lease ends, the last one until the next). It stays as it was.";

function refused(entry, error) {
  let text = `Not saved: ${error.detail}`;
  if (error.status === 409 && entry.revise) text = LEASE_ENDED;
  else if (error.status === 409) {
    text = "Not saved: that pair had already been answered (in another tab?). Moving on.";
  }
  say(text);
  if (!entry.revise) drafts.clear(entry.queryId);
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

// A dialog's "close" event comes a task after it closed: a key pressed meanwhile (a choice
// focuses the reason box) has moved on, and pulling the focus back would drop what is typed.
function focusPageAfterDialog() {
  if (document.activeElement?.matches("input, textarea, select")) return;
  focusPage();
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
  $("help").addEventListener("close", focusPageAfterDialog);
  $("recent").addEventListener("close", focusPageAfterDialog);
  $("recent-open").onclick = showRecent;
  const all = (selector, f) => document.querySelectorAll(selector).forEach(f);
  all("[data-choice]", (b) => (b.onclick = () => pick(b.dataset.choice)));
  all("[data-zoom]", (b) => (b.onclick = () => zoom(b.dataset.zoom)));
  all("video", (v) => (v.onclick = () => zoom(v.id.replace("video-", ""))));
  // A mouse click on a button must not keep the focus, or the keys would stop working.
  const keepFocus = (e) => e.preventDefault();
  all(".controls button, .choices button, .zoom", (b) => (b.onmousedown = keepFocus));
  document.addEventListener("keydown", onKey);
  window.addEventListener("online", () => outbox.flush()); // the network is back: send now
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
  // Until a dialog's "close" event (a task after Escape) the focus stays on a button in the
  // closed dialog: a key pressed meanwhile is the page's, or a quick "Esc, ←" loses the choice.
  if (e.target instanceof Element && e.target.closest("dialog:not([open])")) focusPage();
  else if (e.target instanceof Element && e.target.closest(CONTROLS)) {
    const dialogOpen = $("help").open || $("recent").open;
    if (e.key === "Escape" && !dialogOpen) (e.preventDefault(), focusPage());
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
  if (key === "h") return showRecent;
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
  openHelp($("help"), { guidelines: state.project?.guidelines, examples: state.examples });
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
