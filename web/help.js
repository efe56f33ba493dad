// The help dialog: the project's guidelines (Markdown), its example pairs and the key legend.
// It opens by itself on the first visit and whenever the guidelines or the examples change, and
// behind "?" at any time.

import { renderExamples, startExamples, stopExamples } from "./examples.js";
import { renderMarkdown } from "./markdown.js";

export function openHelp(dialog, { guidelines, examples }) {
  dialog.querySelector("#guidelines").replaceChildren(renderMarkdown(guidelines || ""));
  const shown = dialog.querySelector("#examples");
  renderExamples(shown, examples || []);
  dialog.addEventListener("close", () => stopExamples(shown), { once: true });
  if (!dialog.open) dialog.showModal();
  startExamples(shown);
}

export function openHelpOnFirstVisit(dialog, project, examples) {
  const key = `recouple.guidelines-seen.${project.id}`;
  const seen = JSON.stringify([
    project.guidelines,
    examples.map((e) => [e.query_id, e.answer, e.rationale]),
  ]);
  if ((!project.guidelines && !examples.length) || localStorage.getItem(key) === seen) return;
  localStorage.setItem(key, seen);
  openHelp(dialog, { guidelines: project.guidelines, examples });
}
