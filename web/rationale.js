// The rationale box: suggestions from the project's earlier rationales, Enter submits.

import { rationales } from "./api.js";

export class RationaleBox {
  constructor(input, list, projectId, onSubmit) {
    this.input = input;
    this.list = list;
    this.projectId = projectId;
    this.onSubmit = onSubmit;
    this.items = [];
    this.active = -1;
    this.timer = 0;
    input.addEventListener("input", () => this.schedule());
    input.addEventListener("focus", () => this.schedule());
    input.addEventListener("blur", () => setTimeout(() => this.close(), 150));
    input.addEventListener("keydown", (e) => this.onKey(e));
  }

  get value() {
    return this.input.value.trim();
  }

  reset(prompt) {
    this.input.value = "";
    this.input.placeholder = prompt;
    this.close();
  }

  schedule() {
    clearTimeout(this.timer);
    this.timer = setTimeout(() => this.refresh(), 120);
  }

  async refresh() {
    const prefix = this.value;
    try {
      const data = await rationales(this.projectId, prefix);
      this.items = data.items.map((i) => i.text).filter((t) => t !== prefix);
    } catch {
      this.items = [];
    }
    this.active = -1;
    this.render();
  }

  render() {
    this.list.replaceChildren(
      ...this.items.map((text, i) => {
        const li = document.createElement("li");
        li.textContent = text;
        li.className = i === this.active ? "active" : "";
        li.addEventListener("mousedown", (e) => (e.preventDefault(), this.accept(i)));
        return li;
      }),
    );
    this.list.hidden = this.items.length === 0 || document.activeElement !== this.input;
  }

  close() {
    this.items = [];
    this.render();
  }

  accept(i) {
    this.input.value = this.items[i];
    this.close();
  }

  onKey(e) {
    const open = !this.list.hidden && this.items.length > 0;
    if (e.key === "ArrowDown" && open) {
      this.active = (this.active + 1) % this.items.length;
    } else if (e.key === "ArrowUp" && open) {
      this.active = (this.active - 1 + this.items.length) % this.items.length;
    } else if (e.key === "Tab" && open && this.active >= 0) {
      this.accept(this.active);
    } else if (e.key === "Enter") {
      if (open && this.active >= 0) this.accept(this.active);
      else this.onSubmit();
    } else if (e.key === "Escape") {
      this.close();
      this.input.blur();
      return;
    } else {
      return;
    }
    e.preventDefault();
    this.render();
  }
}
