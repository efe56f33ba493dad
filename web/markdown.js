// A small Markdown subset (headings, paragraphs, lists, **bold**, *italic*, `code`, links) built
// as DOM nodes with textContent: no HTML from the text is ever parsed, so it cannot inject any.

const INLINE = /(\*\*[^*]+\*\*|\*[^*]+\*|`[^`]+`|\[[^\]]+\]\([^)\s]+\))/;

export function renderMarkdown(text) {
  const root = document.createDocumentFragment();
  let list = null;
  let para = [];
  const flush = () => {
    if (para.length) root.append(element("p", para.join(" ")));
    para = [];
  };
  for (const raw of text.split(/\r?\n/)) {
    const line = raw.trim();
    const heading = /^(#{1,3})\s+(.*)$/.exec(line);
    const item = /^([-*]|\d+\.)\s+(.*)$/.exec(line);
    if (heading || item || !line) flush();
    if (!item) list = null;
    if (heading) root.append(element(`h${heading[1].length + 2}`, heading[2]));
    else if (item) {
      const tag = item[1].endsWith(".") ? "ol" : "ul";
      if (!list || list.tagName.toLowerCase() !== tag) {
        list = document.createElement(tag);
        root.append(list);
      }
      list.append(element("li", item[2]));
    } else if (line) para.push(line);
  }
  flush();
  return root;
}

function element(tag, text) {
  const el = document.createElement(tag);
  el.append(...inline(text));
  return el;
}

function inline(text) {
  return text
    .split(INLINE)
    .filter(Boolean)
    .map((part) => {
      if (part.startsWith("**") && part.endsWith("**") && part.length > 4) {
        return wrap("strong", part.slice(2, -2));
      }
      if (part.startsWith("`") && part.endsWith("`")) return wrap("code", part.slice(1, -1));
      if (part.startsWith("*") && part.endsWith("*") && part.length > 2) {
        return wrap("em", part.slice(1, -1));
      }
      const link = /^\[([^\]]+)\]\(([^)\s]+)\)$/.exec(part);
      if (link && /^https?:\/\//.test(link[2])) {
        const a = wrap("a", link[1]);
        a.href = link[2];
        a.rel = "noopener noreferrer";
        a.target = "_blank";
        return a;
      }
      return document.createTextNode(link ? link[1] : part);
    });
}

function wrap(tag, text) {
  const el = document.createElement(tag);
  el.textContent = text;
  return el;
}
