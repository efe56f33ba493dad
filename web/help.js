// The help dialog: the project's guidelines (Markdown) and the key legend. It opens by itself
// on the first visit and whenever the guidelines change, and behind "?" at any time.

import { renderMarkdown } from "./markdown.js";

export function openHelp(dialog, target, guidelines) {
  target.replaceChildren(renderMarkdown(guidelines || ""));
  if (!dialog.open) dialog.showModal();
}

export function openHelpOnFirstVisit(dialog, target, project) {
  const key = `recouple.guidelines-seen.${project.id}`;
  if (!project.guidelines || localStorage.getItem(key) === project.guidelines) return;
  localStorage.setItem(key, project.guidelines);
  openHelp(dialog, target, project.guidelines);
}
