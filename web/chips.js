// Reason chips: the project's most used reasons as one-key buttons (1–9), so that the reasons
// recur, which is what the reward model learns best from.

export function renderChips(container, texts, onTake) {
  container.replaceChildren(
    ...texts.map((text, i) => {
      const b = document.createElement("button");
      b.type = "button";
      b.className = "chip";
      b.dataset.chip = String(i + 1);
      const kbd = Object.assign(document.createElement("kbd"), { textContent: String(i + 1) });
      b.append(kbd, ` ${text}`);
      b.onmousedown = (e) => e.preventDefault(); // a click must not take the focus
      b.onclick = () => onTake(i + 1);
      return b;
    }),
  );
}
