// The "recent answers" dialog (H): the annotator's answers that can still be changed (their
// lease has not ended, or the last one), newest first. ↑/↓ (or Tab) move between them, Enter
// reopens one to change it; the server has the last word on whether the time is up.

const NAMES = { left: "Left", right: "Right", equal: "Equal", both_bad: "Both bad", skip: "Skip" };

export function openRecent(dialog, items, onPick) {
  const list = dialog.querySelector("#recent-list");
  list.replaceChildren(...items.map((item, i) => entry(item, i, () => pick(dialog, item, onPick))));
  dialog.querySelector("#recent-empty").hidden = items.length > 0;
  list.onkeydown = (e) => moveFocus(list, e);
  if (!dialog.open) dialog.showModal();
  list.querySelector("button")?.focus();
}

function pick(dialog, item, onPick) {
  dialog.close();
  onPick(item);
}

function entry(item, i, onClick) {
  const li = document.createElement("li");
  const b = document.createElement("button");
  b.type = "button";
  b.dataset.queryId = item.query.query_id;
  const answer = item.rationale ? `${NAMES[item.choice]}, '${item.rationale}'` : NAMES[item.choice];
  const when = `${i === 0 ? "last answer" : ago(item.answered_at)} · ${until(item)}`;
  const small = Object.assign(document.createElement("small"), { textContent: when });
  b.append(answer, " ", small);
  b.onclick = onClick;
  li.append(b);
  return li;
}

function ago(time) {
  const minutes = Math.round((Date.now() - Date.parse(time)) / 60000);
  return minutes < 1 ? "just now" : `${minutes} min ago`;
}

function until(item) {
  if (!item.revisable_until) return "can be changed until your next answer";
  const minutes = Math.max(0, Math.round((Date.parse(item.revisable_until) - Date.now()) / 60000));
  return minutes < 1 ? "less than a minute left to change it" : `${minutes} min left to change it`;
}

// Expired on this page's clock already (the server decides in the end).
export function expired(item) {
  return Boolean(item.revisable_until) && Date.parse(item.revisable_until) <= Date.now();
}

function moveFocus(list, e) {
  if (e.key !== "ArrowDown" && e.key !== "ArrowUp") return;
  const buttons = [...list.querySelectorAll("button")];
  const at = buttons.indexOf(document.activeElement);
  const next = (at + (e.key === "ArrowDown" ? 1 : -1) + buttons.length) % buttons.length;
  buttons[next]?.focus();
  e.preventDefault();
}
