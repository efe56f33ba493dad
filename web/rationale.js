// The reason box, an ARIA combobox: suggestions from the project's earlier reasons (those that
// start with what was typed first), ↑/↓ to pick, Tab to take, Enter submits, Esc closes the list
// (a second Esc leaves the box).
// In an empty box the digits 1–9 take the matching reason chip.

import { rationales } from "./api.js";

export class RationaleBox {
  constructor(input, list, projectId, { onSubmit, onInput, chip }) {
    this.input = input;
    this.list = list;
    this.projectId = projectId;
    this.onSubmit = onSubmit;
    this.onInput = onInput;
    this.chip = chip; // (n) => the text of chip n, or undefined
    this.items = [];
    this.active = -1;
    this.wantFirst = false; // ↓ pressed before the suggestions arrived
    this.seq = 0; // only the reply to the latest request is shown
    this.timer = 0;
    input.setAttribute("role", "combobox");
    input.setAttribute("aria-autocomplete", "list");
    input.setAttribute("aria-controls", list.id);
    input.setAttribute("aria-expanded", "false");
    list.setAttribute("role", "listbox");
    input.addEventListener("input", () => (this.onInput(), this.schedule()));
    input.addEventListener("blur", () => setTimeout(() => this.close(), 150));
    input.addEventListener("keydown", (e) => this.onKey(e));
  }

  get value() {
    return this.input.value.trim();
  }

  set value(text) {
    this.input.value = text;
    this.close();
  }

  reset(prompt, text = "") {
    this.input.value = text;
    this.input.placeholder = prompt;
    this.close();
  }

  schedule() {
    clearTimeout(this.timer);
    this.seq += 1;
    if (!this.value) return this.close();
    this.timer = setTimeout(() => this.refresh(this.seq), 120);
  }

  async refresh(seq) {
    const prefix = this.value;
    let items = [];
    try {
      const data = await rationales(this.projectId, prefix);
      items = data.items.map((i) => i.text).filter((t) => t !== prefix);
    } catch {
      items = []; // suggestions are a convenience: typing goes on without them
    }
    if (seq !== this.seq) return; // a newer request is on its way: this reply is stale
    const kept = this.items[this.active];
    this.items = items;
    // A pick made with ↓/↑ (or ↓ pressed early) survives the new reply: same text, else the first.
    const picked = this.wantFirst || kept !== undefined;
    this.active = items.includes(kept) ? items.indexOf(kept) : picked && items.length ? 0 : -1;
    this.wantFirst = false;
    this.render();
  }

  render() {
    this.list.replaceChildren(
      ...this.items.map((text, i) => {
        const li = document.createElement("li");
        li.id = `suggestion-${i}`;
        li.textContent = text;
        li.setAttribute("role", "option");
        li.setAttribute("aria-selected", String(i === this.active));
        li.className = i === this.active ? "active" : "";
        li.addEventListener("mousedown", (e) => (e.preventDefault(), this.accept(i)));
        return li;
      }),
    );
    const open = this.items.length > 0 && document.activeElement === this.input;
    this.list.hidden = !open;
    this.input.setAttribute("aria-expanded", String(open));
    const active = `suggestion-${this.active}`;
    if (this.active >= 0) this.input.setAttribute("aria-activedescendant", active);
    else this.input.removeAttribute("aria-activedescendant");
  }

  close() {
    this.items = [];
    this.active = -1;
    this.render();
  }

  accept(i) {
    this.input.value = this.items[i];
    this.close();
    this.onInput();
  }

  onKey(e) {
    const open = !this.list.hidden;
    const chip = !this.input.value && /^[1-9]$/.test(e.key) ? this.chip(Number(e.key)) : undefined;
    if (chip !== undefined) {
      this.input.value = chip;
      this.onInput();
    } else if (e.key === "ArrowDown") {
      if (open) this.active = (this.active + 1) % this.items.length;
      else this.wantFirst = this.value !== "";
    } else if (e.key === "ArrowUp" && open) {
      this.active = (this.active - 1 + this.items.length) % this.items.length;
    } else if (e.key === "Tab" && open && this.active >= 0) {
      this.accept(this.active);
    } else if (e.key === "Enter") {
      if (open && this.active >= 0) this.accept(this.active);
      else this.onSubmit();
    } else if (e.key === "Escape" && open) {
      this.close();
    } else {
      return;
    }
    e.preventDefault();
    e.stopPropagation();
    if (chip === undefined) this.render();
  }
}
