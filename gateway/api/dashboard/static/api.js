// The gateway's REST API as the dashboard uses it, and the operator's session.
//
// The operator logs in once with their token (POST session); the gateway answers with a
// session cookie that no script can read (HttpOnly) and that no other site can make the
// browser send (SameSite=Strict), and with a CSRF token that this module keeps in memory
// only and sends in X-CSRF-Token with every POST. The token itself is sent once, in the
// login's body, and kept nowhere. After a reload the page asks GET session for the CSRF
// token again (the cookie is still there). Every POST asks for the referrer policy
// "same-origin", so the browser sends this page's Origin (under the page's no-referrer
// policy it would send "Origin: null", which the gateway refuses).

const API = "api/v1/"; // relative: the page may sit behind a proxy under a path prefix
const TIMEOUT_MS = 3000;

/** GET `path` as JSON; `timeoutMs` for the rare large answer (the telemetry ring). */
export async function getJson(path, timeoutMs = TIMEOUT_MS) {
  const response = await fetch(API + path, {
    headers: { Accept: "application/json" },
    cache: "no-store",
    signal: AbortSignal.timeout(timeoutMs),
  });
  if (!response.ok) {
    throw new Error(`${path}: HTTP ${response.status}`);
  }
  return response.json();
}

export function liveStreamUrl() {
  return API + "telemetry/stream";
}

const SAME_ORIGIN = { cache: "no-store", credentials: "same-origin", referrerPolicy: "same-origin" };
let csrf = ""; // the session's CSRF token: in memory only

async function answerOf(response) {
  const body = await response.json().catch(() => ({}));
  const detail = typeof body.detail === "string" ? body.detail : `HTTP ${response.status}`;
  return { body, detail };
}

/** The session this browser has, or null: {name, role, expires_in_s, ...}. */
export async function currentSession() {
  const response = await fetch(API + "session", {
    ...SAME_ORIGIN,
    headers: { Accept: "application/json" },
    signal: AbortSignal.timeout(TIMEOUT_MS),
  });
  if (!response.ok) {
    throw new Error(`session: HTTP ${response.status}`);
  }
  const { session } = await response.json();
  csrf = session ? session.csrf_token : "";
  return session;
}

/** Log in with `secret` (the operator's token): {ok, session} or {ok: false, text}. */
export async function logIn(secret) {
  let response;
  try {
    response = await fetch(API + "session", {
      ...SAME_ORIGIN,
      method: "POST",
      headers: { "Content-Type": "application/json", Accept: "application/json" },
      body: JSON.stringify({ token: secret }),
      signal: AbortSignal.timeout(TIMEOUT_MS),
    });
  } catch (error) {
    return { ok: false, text: `log in: gateway unreachable (${error.name})` };
  }
  const { body, detail } = await answerOf(response);
  if (response.ok) {
    csrf = body.csrf_token;
    return { ok: true, session: body };
  }
  return { ok: false, text: `log in refused: ${detail}` };
}

export async function logOut() {
  try {
    await fetch(API + "session", {
      ...SAME_ORIGIN,
      method: "DELETE",
      headers: { "X-CSRF-Token": csrf, Accept: "application/json" },
      signal: AbortSignal.timeout(TIMEOUT_MS),
    });
  } finally {
    csrf = "";
  }
}

/**
 * POST stop or reset with the session. Resolves to {ok, text, loggedOut} for the
 * operator: the API's own refusal (not logged in, session expired, role too low) is an
 * answer to show, not an exception.
 */
export async function command(name) {
  if (!csrf) {
    return { ok: false, text: "Log in first.", loggedOut: true };
  }
  let response;
  try {
    response = await fetch(API + name, {
      ...SAME_ORIGIN,
      method: "POST",
      headers: { "X-CSRF-Token": csrf, Accept: "application/json" },
      signal: AbortSignal.timeout(TIMEOUT_MS),
    });
  } catch (error) {
    return { ok: false, text: `${name}: gateway unreachable (${error.name})` };
  }
  const { body, detail } = await answerOf(response);
  if (response.status === 202) {
    return { ok: true, text: `${name} accepted (state was ${body.state})` };
  }
  if (response.status === 401) {
    csrf = "";
    return { ok: false, text: `${name} refused: ${detail}`, loggedOut: true };
  }
  return { ok: false, text: `${name} refused: ${detail}` };
}
