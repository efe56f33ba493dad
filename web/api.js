// The one wrapper around fetch: JSON in and out, errors as ApiError{status, error, detail}.
// A request that never got an answer (server down, network gone) is an ApiError with status 0.

export class ApiError extends Error {
  constructor(status, error, detail) {
    super(`${error}: ${detail}`);
    this.status = status;
    this.error = error;
    this.detail = detail;
  }

  // Worth retrying: no answer at all, or the server failing (not a verdict on the request).
  get transient() {
    return this.status === 0 || this.status >= 500 || this.status === 429;
  }
}

const BASE = "/api/v1";
export const BACKOFF = { first: 1000, max: 30000 };

// fn() until it answers: a transient failure (server down, 5xx) is retried with exponential
// backoff, onWait(ms) told before each wait and onWait(0) once it answered; other errors throw.
export async function retrying(fn, onWait) {
  for (let delay = BACKOFF.first; ; delay = Math.min(BACKOFF.max, delay * 2)) {
    try {
      const result = await fn();
      onWait(0);
      return result;
    } catch (e) {
      if (!e.transient) throw e;
      onWait(delay);
      await new Promise((resolve) => setTimeout(resolve, delay));
    }
  }
}

export async function api(path, { method = "GET", body } = {}) {
  const init = { method, headers: {}, credentials: "same-origin" };
  if (body !== undefined) {
    init.headers["content-type"] = "application/json";
    init.body = JSON.stringify(body);
  }
  let resp;
  try {
    resp = await fetch(BASE + path, init);
  } catch (e) {
    throw new ApiError(0, "network", e.message);
  }
  if (resp.status === 204) return null;
  const data = await resp.json().catch(() => ({}));
  if (!resp.ok) {
    throw new ApiError(resp.status, data.error || "http_error", data.detail || resp.statusText);
  }
  return data;
}

export const signIn = (token) => api("/auth/sign-in", { method: "POST", body: { token } });
export const me = () => api("/auth/me");
export const signOut = () => api("/auth/sign-out", { method: "POST" });
export const project = (id) => api(`/projects/${id}`);
export const nextQuery = (projectId, exclude) =>
  api(`/projects/${projectId}/queries/next`, { method: "POST", body: { exclude } });
export const progress = (projectId) => api(`/projects/${projectId}/progress`);
export const submitAnnotation = (queryId, body) =>
  api(`/queries/${queryId}/annotation`, { method: "POST", body });
export const reviseAnnotation = (queryId, body) =>
  api(`/queries/${queryId}/annotation`, { method: "PUT", body });
export const rationales = (projectId, prefix, limit = 6) =>
  api(`/projects/${projectId}/rationales?prefix=${encodeURIComponent(prefix)}&limit=${limit}`);
export const examples = (projectId) => api(`/projects/${projectId}/examples`);
export const recentAnswers = (projectId) => api(`/projects/${projectId}/annotations/recent`);
