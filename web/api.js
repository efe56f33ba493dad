// The one wrapper around fetch: JSON in and out, errors as ApiError{error, detail}.

export class ApiError extends Error {
  constructor(status, error, detail) {
    super(`${error}: ${detail}`);
    this.status = status;
    this.error = error;
    this.detail = detail;
  }
}

const BASE = "/api/v1";

export async function api(path, { method = "GET", body } = {}) {
  const init = { method, headers: {}, credentials: "same-origin" };
  if (body !== undefined) {
    init.headers["content-type"] = "application/json";
    init.body = JSON.stringify(body);
  }
  const resp = await fetch(BASE + path, init);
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
export const submitAnnotation = (queryId, body) =>
  api(`/queries/${queryId}/annotation`, { method: "POST", body });
export const rationales = (projectId, prefix) =>
  api(`/projects/${projectId}/rationales?prefix=${encodeURIComponent(prefix)}&limit=6`);
