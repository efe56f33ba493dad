// The admin's quality page: the per-annotator report and the project's quality settings.
import { api, signIn } from "./api.js";

const $ = (id) => document.getElementById(id);
const pct = (x) => (x === null || x === undefined ? "–" : `${Math.round(x * 100)}%`);
const tally = (t) => (t.n ? `${t.hits}/${t.n} (${pct(t.rate)})` : "–");

function cell(row, text) {
  const td = document.createElement("td");
  td.textContent = text;
  row.appendChild(td);
}

function renderReport(report) {
  const alpha = report.alpha === null ? "undefined" : report.alpha.toFixed(3);
  $("alpha").textContent = `Krippendorff's alpha ${alpha} over ${report.units} pairs with two or more labels`;
  const body = $("rows");
  body.replaceChildren();
  for (const a of report.annotators) {
    const row = document.createElement("tr");
    if (a.flags.length) row.className = "flagged";
    cell(row, a.name);
    cell(row, String(a.answers));
    cell(row, tally(a.agreement));
    cell(row, `${a.side.left} / ${a.side.right}`);
    cell(row, a.timing.median_seconds === null ? "–" : a.timing.median_seconds.toFixed(1));
    cell(row, String(a.timing.not_watched));
    cell(row, pct(a.empty_rationale_share));
    cell(row, tally(a.self_agreement));
    cell(row, tally(a.gold_accuracy));
    cell(row, a.flags.map((f) => `${f.kind}: ${f.reason}`).join("\n") || "none");
    body.appendChild(row);
  }
}

async function load(projectId) {
  const [report, settings] = await Promise.all([
    api(`/projects/${projectId}/quality`),
    api(`/projects/${projectId}/quality-settings`),
  ]);
  renderReport(report);
  $("gold_rate").value = settings.gold_rate;
  $("repeat_rate").value = settings.repeat_rate;
  $("exclude_flagged").checked = settings.exclude_flagged;
}

async function save(event) {
  event.preventDefault();
  const body = {
    gold_rate: Number($("gold_rate").value),
    repeat_rate: Number($("repeat_rate").value),
    exclude_flagged: $("exclude_flagged").checked,
  };
  await api(`/projects/${$("project").value}/quality-settings`, { method: "PUT", body });
  $("status").textContent = "Saved.";
  await load($("project").value);
}

async function start() {
  const token = new URLSearchParams(location.hash.slice(1)).get("token");
  if (token) {
    await signIn(token);
    history.replaceState(null, "", location.pathname);
  }
  const projects = await api("/projects");
  for (const p of projects.items) $("project").add(new Option(p.name, p.id));
  $("project").addEventListener("change", () => load($("project").value).catch(show));
  $("settings").addEventListener("submit", (e) => save(e).catch(show));
  if (projects.items.length) await load(projects.items[0].id);
}

function show(err) {
  $("status").textContent = err.detail ? `${err.error}: ${err.detail}` : String(err);
}

start().catch(show);
