// Answers on their way to the server. Each one is written to localStorage before it is sent and
// removed only once the server has answered, so an outage or a reload never loses a label.
// Sends are one at a time, in order (a revision never overtakes the answer it revises); a
// transient failure is retried with exponential backoff, a refusal (4xx) is reported and dropped.

import { BACKOFF, submitAnnotation, reviseAnnotation } from "./api.js";


export class Outbox {
  // key: the localStorage key (one outbox per annotator); onChange({waiting, retryIn, error})
  // after every change; onAck(entry) / onReject(entry, error) once the server has answered.
  constructor({ key, onChange, onAck, onReject }) {
    this.key = key;
    this.onChange = onChange;
    this.onAck = onAck;
    this.onReject = onReject;
    this.entries = load(key);
    this.delay = BACKOFF.first;
    this.timer = 0;
    this.sending = false;
  }

  get queryIds() {
    return this.entries.map((e) => e.queryId);
  }

  // Queue an answer ({queryId, body, revise}) and start sending.
  add(entry) {
    this.entries.push(entry);
    save(this.key, this.entries);
    this.flush();
  }

  async flush() {
    if (this.sending) return;
    clearTimeout(this.timer);
    this.sending = true;
    try {
      while (this.entries.length) {
        if (!(await this.sendFirst())) return;
      }
      this.delay = BACKOFF.first;
      this.onChange({ waiting: 0 });
    } finally {
      this.sending = false;
    }
  }

  // True when the first entry is done with (acknowledged or refused); false when a retry waits.
  async sendFirst() {
    const entry = this.entries[0];
    const send = entry.revise ? reviseAnnotation : submitAnnotation;
    try {
      await send(entry.queryId, entry.body);
      this.drop(entry);
      this.onAck(entry);
    } catch (e) {
      if (!e.transient) {
        this.drop(entry);
        this.onReject(entry, e);
        return true;
      }
      this.onChange({ waiting: this.entries.length, retryIn: this.delay, error: e });
      this.timer = setTimeout(() => this.flush(), this.delay);
      this.delay = Math.min(BACKOFF.max, this.delay * 2);
      return false;
    }
    return true;
  }

  drop(entry) {
    this.entries = this.entries.filter((e) => e !== entry);
    save(this.key, this.entries);
  }
}

function load(key) {
  try {
    return JSON.parse(localStorage.getItem(key) || "[]");
  } catch {
    return [];
  }
}

function save(key, entries) {
  localStorage.setItem(key, JSON.stringify(entries));
}

// What the annotator has chosen and typed for a pair not yet submitted (survives a reload).
// A draft carries when it was saved and when the pair's lease ends; drafts.clean removes those
// that cannot be used again. Only keys starting with DRAFT are touched: the outbox never is.
const DRAFT = "recouple.draft.";
export const DRAFT_MAX_AGE_MS = 24 * 3600 * 1000;

export const drafts = {
  get(queryId) {
    return readDraft(DRAFT + queryId);
  },
  set(queryId, draft) {
    localStorage.setItem(DRAFT + queryId, JSON.stringify({ ...draft, savedAt: Date.now() }));
  },
  clear(queryId) {
    localStorage.removeItem(DRAFT + queryId);
  },
  // Remove the drafts of answered pairs (`answered`: query ids), of pairs whose lease has ended,
  // and those older than DRAFT_MAX_AGE_MS or unreadable or without a time (an earlier page's);
  // returns how many went.
  clean(answered = new Set(), now = Date.now()) {
    const keys = [];
    for (let i = 0; i < localStorage.length; i += 1) keys.push(localStorage.key(i));
    const stale = keys.filter((key) => key?.startsWith(DRAFT) && isStale(key, answered, now));
    stale.forEach((key) => localStorage.removeItem(key));
    return stale.length;
  },
};

function isStale(key, answered, now) {
  const draft = readDraft(key);
  if (!draft || typeof draft.savedAt !== "number") return true;
  if (answered.has(key.slice(DRAFT.length))) return true;
  if (draft.leaseUntil && Date.parse(draft.leaseUntil) <= now) return true;
  return now - draft.savedAt > DRAFT_MAX_AGE_MS;
}

function readDraft(key) {
  try {
    return JSON.parse(localStorage.getItem(key) || "null");
  } catch {
    return null;
  }
}
