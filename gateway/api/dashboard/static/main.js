// The operator dashboard: wiring between the gateway's API and the page.
//
// Data paths, each chosen for what it carries:
// - telemetry (feed.js): the ring's history on open, then the live stream (one `sample`
//   per control cycle) into a bounded 60 s window for the plots; greyed with "no data
//   since" when it stops;
// - GET state, polled about twice a second, feeds the status panel (fault text, link,
//   payload, speed reference, target, bypass: things a sample does not carry) and names
//   the crane's further axes, each with a status block and plots of its own (axes.js);
// - GET events (events.js), polled each second, feeds the event and alarm list;
// - GET config and GET erl, on start, every 10 s and whenever the profile name or the
//   payload the gateway plans for changes (a recipe may have come or gone with it), feed
//   the profile facts and the ERL plot, both for that payload.
// Plots are redrawn at most 10 times a second and only when something arrived, not once
// per sample, so a slow laptop spends its time on the cycle-rate data, not on painting.
// The main view speaks the operator's words (wording.js); the engineer view adds codes,
// l_v and t_alpha, swing angles and cycle timing (view.js).

import { command, currentSession, getJson, logIn, logOut } from "./api.js";
import { AxisBlocks, furtherAxes } from "./axes.js";
import { SampleWindow, axisKey } from "./buffers.js";
import { timeOfDay } from "./clock.js";
import { EventList } from "./events.js";
import { IoPage } from "./io.js";
import { TelemetryFeed } from "./feed.js";
import {
  describePayload,
  describeRefusal,
  payloadCrane,
  payloadLabel,
  payloadNames,
  payloadTables,
} from "./payload.js";
import { ErlPlot, LivePlots, lookup } from "./plots.js";
import { wireViewToggle } from "./view.js";
import {
  bypassLine,
  headline,
  linkLine,
  presentLine,
  speedReferenceLine,
  swayLine,
  targetLine,
} from "./wording.js";

const WINDOW_S = 60;
const MAX_POINTS = 6000; // 60 s at a 10 ms cycle; the default 20 ms cycle needs half
const STATE_POLL_MS = 500;
const CONFIG_POLL_MS = 10000;
const REDRAW_MS = 100;
const LATENESS_WINDOW_S = 10;
const RETRY_MS = 5000;
const FIELDS = [
  "setpoint_mps",
  "trolley_speed_mps",
  "rope_length_m",
  "state",
  "fault_code",
  "lateness_ms",
  "theta1_deg",
  "theta2_deg",
  "dmp_deg",
];
// Each further axis's columns (its samples' `axes` entry), kept once GET state names it.
const AXIS_FIELDS = ["state", "setpoint_mps", "speed_mps", "theta1_deg", "theta2_deg", "dmp_deg"];

const $ = (id) => document.getElementById(id);
const fmt = (v, digits, unit = "") =>
  v == null || Number.isNaN(v) ? "—" : `${v.toFixed(digits)}${unit ? " " + unit : ""}`;

const samples = new SampleWindow(FIELDS, WINDOW_S, MAX_POINTS);
let codes = { states: {}, faults: {}, payload_refusals: [], methods: {} };

/** A shaping method as the operator reads it: its label from codes.json, and its name. */
function methodText(name) {
  const label = codes.methods[name];
  return label ? `${label} (${name})` : name;
}
let plots = null;
let axisBlocks = null; // the further axes' status blocks and plot sections (axes.js)
let erlPlot = null;
let config = null; // GET config: the running profile
let erl = null; // GET erl: every payload's name and tables
let payload = null; // {id, name} the gateway plans for, from the last state poll
let ropeLength = null; // from the last state poll, m
let feed = null;
let dirty = false;
let apiReachable = true;
let stale = false;

/** Text and colour level ("ok", "warn", "bad"; "" for none) of one status field. */
function show(element, { text, level }) {
  element.textContent = text;
  if (level) {
    element.dataset.level = level;
  } else {
    delete element.dataset.level;
  }
}

function setBadge(id, text, level) {
  const badge = $(id);
  badge.textContent = text;
  badge.dataset.level = level;
}

// -- live data ----------------------------------------------------------------------------

function redraw() {
  if (dirty && plots) {
    dirty = false;
    plots.update(samples);
    if (feed?.backfilled) {
      // What the page plotted from the ring on open, and where the live stream took over.
      const data = $("plot-velocity").dataset;
      data.backfill = String(feed.backfilled.count);
      data.liveFrom = String(feed.backfilled.liveFrom);
      data.fetches = String(feed.fetches);
    }
    $("now-setpoint").textContent = fmt(samples.last("setpoint_mps"), 3);
    $("now-speed").textContent = fmt(samples.last("trolley_speed_mps"), 3);
    $("now-rope").textContent = fmt(samples.last("rope_length_m"), 3);
    $("now-hook").textContent = fmt(samples.last("theta1_deg"), 3);
    $("now-theta2").textContent = fmt(samples.last("theta2_deg"), 3);
    $("now-dmp").textContent = fmt(samples.last("dmp_deg"), 3);
    for (const axis of axisBlocks.names) {
      const last = (field) => fmt(samples.last(axisKey(axis, field)), 3);
      $(`now-${axis}-setpoint`).textContent = last("setpoint_mps");
      $(`now-${axis}-speed`).textContent = last("speed_mps");
      $(`now-${axis}-hook`).textContent = last("theta1_deg");
      $(`now-${axis}-theta2`).textContent = last("theta2_deg");
      $(`now-${axis}-dmp`).textContent = last("dmp_deg");
    }
    const last = samples.last("lateness_ms");
    const worst = samples.maxOver("lateness_ms", LATENESS_WINDOW_S);
    $("st-lateness").textContent =
      `${fmt(last, 1, "ms")} now · ${fmt(worst, 1, "ms")} worst in ${LATENESS_WINDOW_S} s`;
  }
}

/**
 * Grey every live value and say since when nothing came, and the likely reason: the
 * gateway does not answer at all, or it answers but its control cycle sends nothing.
 */
function showStale() {
  const banner = $("stale-banner");
  if (!stale) {
    delete document.body.dataset.stale;
    banner.hidden = true;
    return;
  }
  document.body.dataset.stale = "true";
  const since = samples.last("t");
  const why = apiReachable
    ? "the gateway answers, but its control cycle sends nothing"
    : "the gateway does not answer (network or gateway down)";
  const text =
    since == null
      ? `No data yet: ${why}.`
      : `No data since ${timeOfDay(since)}: ${why}. The values shown are from then.`;
  if (banner.textContent !== text) {
    banner.textContent = text; // an alert: announced again only when it says something new
  }
  banner.hidden = false;
}

// -- status (GET state) -------------------------------------------------------------------

function showState(snapshot) {
  const s = snapshot.supervisor;
  const name = codes.states[s.state] ?? String(s.state);
  const stateEl = $("st-state");
  show(stateEl, headline(s, name));
  stateEl.dataset.state = name;
  $("st-state-code").textContent = `${name} (${s.state})`;
  show($("st-fault"), s.fault === 0 ? { text: "none", level: "ok" } : { text: `${s.fault}: ${s.fault_text}`, level: "bad" });
  show($("st-present"), presentLine(s.present ?? [], s.fault));
  show($("st-refusal"), describeRefusal(s, codes.payload_refusals));
  show($("st-payload"), describePayload(s, payloadNames(erl)));
  const limits = config && payload ? (payloadCrane(config, payload.id) ?? config.crane) : null;
  show($("st-speedref"), speedReferenceLine(s, limits?.v_max));
  show($("st-target"), targetLine(s));
  show($("st-bypass"), bypassLine(s));
  show($("st-sway"), swayLine(s.axes?.trolley?.sway));
  $("st-method").textContent = methodText(s.method);
  $("st-setpoint").textContent = `${fmt(s.setpoint_mps, 3)} / ${fmt(s.target_mps, 3)} m/s`;
  const used = s.rope_length_used_m == null ? "" : ` (move planned at ${fmt(s.rope_length_used_m, 3)} m)`;
  $("st-rope").textContent = `${fmt(s.rope_length_m, 3, "m")}${used}`;
  const link = snapshot.link;
  show($("st-link"), linkLine(link, snapshot.link_view));
  const linkText = `${link.transport} ${link.state} · ${link.errors} errors, ${link.timeouts} timeouts, ${link.reconnects} reconnects`;
  $("st-link-detail").textContent = link.last_error ? `${linkText} · last: ${link.last_error}` : linkText;
  const limit = config?.control?.plc_heartbeat_timeout_s;
  $("st-heartbeat").textContent = fmt(s.plc_heartbeat_age_s * 1000, 0, "ms") +
    (limit ? ` (limit ${fmt(limit * 1000, 0, "ms")})` : "");
  $("st-heartbeat").dataset.level = limit && s.plc_heartbeat_age_s > limit ? "bad" : "ok";
  showAxes(snapshot);
  const c = snapshot.cycle;
  $("st-cycles").textContent =
    `${c.cycles} at ${fmt(c.cycle_s * 1000, 0, "ms")} · ${c.late_cycles} late · ${c.missed_slots} slots missed`;
  $("profile-name").textContent = `profile ${snapshot.profile}`;
  erlPlot?.setRopeLength(s.rope_length_m);
  showErlNow(s.rope_length_m);
  const planned = { id: s.payload_id, name: s.payload_name };
  const otherPayload = planned.id !== payload?.id || planned.name !== payload?.name;
  payload = planned;
  if (otherPayload || (config && snapshot.profile !== config.name)) {
    loadConfig();
  }
}

/**
 * A crane with further axes: the state, fault and refusal above are the trolley's (so
 * titled), and each further axis's are shown in a block of its own, with its plots. A
 * one-axis crane shows neither title nor block; an older gateway without `axes` counts as
 * one-axis.
 */
function showAxes(snapshot) {
  const s = snapshot.supervisor;
  const names = furtherAxes(s);
  const { added, removed } = axisBlocks.sync(names);
  for (const axis of removed) {
    plots.removeAxis(axis);
  }
  for (const axis of added) {
    samples.addAxis(axis, AXIS_FIELDS);
    plots.addAxis(axis, {
      section: $(`${axis}-plots`),
      velocity: $(`plot-${axis}-velocity`),
      swing: $(`plot-${axis}-swing`),
    });
    dirty = true; // its readouts and plots from the samples held
  }
  const further = names.length > 0;
  $("trolley-title").hidden = !further;
  for (const word of document.querySelectorAll(".axis-word")) {
    word.hidden = !further;
  }
  for (const axis of names) {
    // A fault stops every axis: its text (naming the axis it came from) is the crane's.
    showAxis(axis, s.axes[axis], s.fault_text);
  }
}

/** One further axis's status block (GET state's `supervisor.axes[axis]`). */
function showAxis(axis, status, faultText) {
  const name = codes.states[status.state] ?? String(status.state);
  const stateEl = $(`st-${axis}-state`);
  show(stateEl, headline({ ...status, fault_text: faultText }, name));
  stateEl.dataset.state = name;
  $(`st-${axis}-state-code`).textContent = `${name} (${status.state})`;
  show(
    $(`st-${axis}-fault`),
    status.fault === 0
      ? { text: "none", level: "ok" }
      : { text: `${status.fault}: ${codes.faults[status.fault] ?? ""}`, level: "bad" },
  );
  show(
    $(`st-${axis}-refusal`),
    status.refusal === 0 ? { text: "—", level: "" } : { text: `${status.refusal}: ${status.refusal_text}`, level: "warn" },
  );
  $(`st-${axis}-setpoint`).textContent =
    `${fmt(status.setpoint_mps, 3)} / ${fmt(status.target_mps, 3)} m/s`;
  $(`st-${axis}-method`).textContent = status.method;
  show($(`st-${axis}-sway`), swayLine(status.sway));
}

async function pollState() {
  try {
    showState(await getJson("state"));
    setBadge("api-badge", "API ok", "ok");
    apiReachable = true;
  } catch (error) {
    setBadge("api-badge", `API unreachable (${error.message})`, "bad");
    apiReachable = false;
  }
  showStale();
  setTimeout(pollState, STATE_POLL_MS); // after the answer: never two polls in flight
}

// -- profile, payload and ERL (GET config, GET erl) ---------------------------------------

/** The tables of the payload the gateway plans for. */
function erlTables() {
  return config && payload ? payloadTables(erl, payload.id, config.shaping.method) : [];
}

function showErlNow(l1) {
  ropeLength = l1;
  if (!config || !erl || !payload) {
    return; // not loaded yet: "no table" would be a false statement
  }
  const tables = erlTables();
  const which = `payload ${payloadLabel(payload.id, payload.name)}`;
  if (tables.length === 0) {
    $("erl-now").textContent = payload.name
      ? `The ${which} has no ERL table.`
      : `No ERL table to show for ${which}.`;
    return;
  }
  if (l1 == null) {
    $("erl-now").textContent = "";
    return;
  }
  const parts = tables.map(({ label, table, active }) => {
    const point = lookup(table, l1);
    const tag = active ? `${label} (in use)` : label;
    return point
      ? `${tag}: l_v ${fmt(point.l_v, 4, "m")}, t_α ${fmt(point.t_alpha, 4, "s")}`
      : `${tag}: outside its range ${table.l1[0]}–${table.l1[table.l1.length - 1]} m`;
  });
  $("erl-now").textContent =
    `At l₁ = ${fmt(l1, 3, "m")} (red line), ${which}: ${parts.join("; ")}`;
}

function fact(list, term, value) {
  const dt = document.createElement("dt");
  dt.textContent = term;
  const dd = document.createElement("dd");
  dd.textContent = value;
  list.append(dt, dd);
}

function showConfig(profile) {
  const list = $("profile-facts");
  list.replaceChildren();
  const crane = profile.crane;
  fact(list, "Profile", profile.description ? `${profile.name}: ${profile.description}` : profile.name);
  fact(list, "Anti-sway method", methodText(profile.shaping.method));
  fact(list, "Rope length range", `${fmt(crane.l1_min, 2)}–${fmt(crane.l1_max, 2)} m`);
  if (payload) {
    // The payload's own limits where its recipe gives them; the crane's while it has none.
    const carried = payloadCrane(profile, payload.id);
    const limits = carried ?? crane;
    fact(
      list,
      "Payload on the hook",
      carried
        ? `${payloadLabel(payload.id, carried.name)}: l_p ${fmt(carried.l_p, 2, "m")}, m2 ${fmt(carried.m2, 2, "kg")}`
        : payloadLabel(payload.id, ""),
    );
    fact(list, "Cruise speed / acceleration", `${fmt(limits.v_max, 3, "m/s")} / ${fmt(limits.a_max, 3, "m/s²")}`);
  }
  fact(list, "Hook mass", fmt(crane.m1, 2, "kg"));
  fact(list, "PLC", profile.plc ? profile.plc.transport : "none");
  for (const { label, table } of erlTables()) {
    fact(list, `Table ${label}`, `${table.l1.length} points, ${table.source}, ${table.fitness}, ${table.relation} relation`);
  }
  erlPlot.setTables(erlTables());
  showErlNow(ropeLength);
}

async function loadConfig() {
  try {
    [config, erl] = await Promise.all([getJson("config"), getJson("erl")]);
    showConfig(config);
  } catch (error) {
    $("erl-now").textContent = `Profile not loaded: ${error.message}`;
  }
}

function pollConfig() {
  loadConfig().finally(() => setTimeout(pollConfig, CONFIG_POLL_MS));
}

// -- commands -----------------------------------------------------------------------------

const SESSION_POLL_MS = 60000; // shows the session's end, and keeps an open page's session in use

/** Logged in (`session` from the gateway) or not: the form or the name and Log out. */
function showSession(session, note) {
  const loggedIn = session != null;
  $("login-form").hidden = loggedIn;
  $("session-bar").hidden = !loggedIn;
  $("session-who").textContent = loggedIn ? `Logged in as ${session.name} (${session.role})` : "";
  const ends = loggedIn
    ? `Session ends after ${Math.round(session.idle_s / 60)} min with this page closed, ` +
      `${Math.round(session.lifetime_s / 3600)} h after the login at the latest.`
    : "Not logged in: Stop, Fault reset and Settle need a login.";
  $("session-status").textContent = note ? `${note} ${ends}` : ends;
}

async function pollSession() {
  try {
    showSession(await currentSession());
  } catch {
    // unreachable: the API badge says so; the session shown stays until the next answer
  }
  setTimeout(pollSession, SESSION_POLL_MS);
}

async function send(name) {
  const result = $("cmd-result");
  result.textContent = `${name}…`;
  const answer = await command(name);
  result.textContent = answer.text;
  result.dataset.level = answer.ok ? "ok" : "bad";
  if (answer.loggedOut) {
    showSession(null);
    $("token-input").focus();
  }
}

function wireCommands() {
  $("btn-stop").addEventListener("click", () => send("stop"));
  $("btn-reset").addEventListener("click", () => send("reset"));
  $("btn-settle").addEventListener("click", () => send("settle"));
  $("login-form").addEventListener("submit", async (event) => {
    event.preventDefault(); // the CSP forbids form submission; this form never navigates
    const value = $("token-input").value.trim();
    $("token-input").value = ""; // not left in the DOM
    if (!value) {
      return;
    }
    const answer = await logIn(value);
    showSession(answer.ok ? answer.session : null, answer.ok ? "" : answer.text);
  });
  $("btn-logout").addEventListener("click", async () => {
    await logOut().catch(() => undefined);
    showSession(null, "Logged out.");
  });
  showSession(null);
}

// -- start --------------------------------------------------------------------------------

async function loadCodes() {
  // Before anything else: the plots label states with these. A gateway that is still
  // starting (or restarting) is asked again rather than leaving a dead page.
  for (;;) {
    try {
      const response = await fetch("dashboard/codes.json", { cache: "no-store" });
      if (response.ok) {
        return await response.json();
      }
    } catch {
      // unreachable: retried below
    }
    setBadge("api-badge", "gateway unreachable, retrying", "bad");
    await new Promise((resolve) => setTimeout(resolve, RETRY_MS));
  }
}

async function start() {
  wireCommands();
  codes = await loadCodes();
  plots = new LivePlots(
    {
      velocity: $("plot-velocity"),
      rope: $("plot-rope"),
      state: $("plot-state"),
      swing: $("plot-swing"),
      swingSection: $("swing"),
    },
    codes.states,
    WINDOW_S,
  );
  axisBlocks = new AxisBlocks([
    { template: $("axis-status-template"), container: $("axes-status") },
    { template: $("axis-plots-template"), container: $("axes-plots") },
  ]);
  erlPlot = new ErlPlot($("plot-erl"));
  new ResizeObserver(() => requestAnimationFrame(() => erlPlot.resize())).observe($("plot-erl"));
  // Plots hidden in the operator view were sized while hidden, and not drawn: size them
  // once shown, and draw them at the next redraw.
  wireViewToggle($("btn-view"), () =>
    requestAnimationFrame(() => {
      plots.resize();
      erlPlot.resize();
      dirty = true;
    }),
  );
  feed = new TelemetryFeed(samples, {
    onData: () => {
      dirty = true;
    },
    onLink: (text, level) => setBadge("stream-badge", text, level),
    onStale: (isStale) => {
      stale = isStale;
      showStale();
    },
  });
  // The first state answer names the crane's axes, and so the window's columns, before
  // the history on open fills them (else the further axes' plots would start empty).
  await pollState();
  feed.start();
  new EventList($("events-body"), $("events-note")).start();
  new IoPage($("io-tables"), $("io-note"), () => document.body.dataset.view === "engineer").start();
  pollConfig();
  pollSession();
  setInterval(redraw, REDRAW_MS);
}

start();
