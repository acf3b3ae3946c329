// What the crane does, in the words an operator uses (the main view's headline and lines).
//
// Built from GET state's SupervisorStatus and the state names of codes.json. The gateway's
// own fault and refusal texts are kept word for word after a plain prefix ("Fault:",
// "Start refused:"), so the page, the PLC's HMI text list and the log say the same thing.
// The newer status fields (bypass, speed reference, positioning and its target) may be
// missing on an older gateway: those lines then show "—" rather than a guess.

import { timeOfDay } from "./clock.js";

const MOVING = new Set(["ACCELERATING", "CRUISING", "DECELERATING"]);
const START_REFUSED = ": start refused";
const STOP = ": stop";

/** The headline: {text, level} with level "ok", "warn" or "bad". */
export function headline(status, stateName) {
  if (stateName === "FAULT") {
    return { text: `Fault: ${status.fault_text} — reset needed`, level: "bad" };
  }
  if (stateName === "STOPPING") {
    return { text: "Stopping", level: "warn" };
  }
  if (MOVING.has(stateName)) {
    const where = status.positioning
      ? "Moving to the target"
      : status.direction < 0
        ? "Moving in reverse"
        : "Moving forward";
    const phase =
      stateName === "ACCELERATING" ? " — speeding up" : stateName === "DECELERATING" ? " — slowing down" : "";
    return { text: where + phase, level: "ok" };
  }
  if (status.refusal !== 0) {
    // At rest and asked to move: why not says more than "not ready".
    return { text: refusalLine(status.refusal_text), level: "warn" };
  }
  if (stateName === "IDLE") {
    return { text: "Ready, at rest", level: "ok" };
  }
  if (stateName === "DISABLED") {
    return { text: "Not ready: remote enable off or e-stop open", level: "warn" };
  }
  return { text: stateName, level: "" };
}

/** "remote enable off: start refused" -> "Start refused: remote enable off". */
export function refusalLine(text) {
  if (text.endsWith(START_REFUSED)) {
    return `Start refused: ${text.slice(0, -START_REFUSED.length)}`;
  }
  if (text.endsWith(STOP)) {
    return `Stopped: ${text.slice(0, -STOP.length)}`;
  }
  return `Warning: ${text}`;
}

const ABSENT = { text: "—", level: "" };
const STILL_DEG = 0.05; // below this the load hangs still, as far as an operator can see

/**
 * The sway observer's estimate of one axis's plane (GET state's `axes[axis].sway`): what
 * the load does, or that the estimate is not to be relied on; "—" on an older gateway.
 */
export function swayLine(sway) {
  if (!sway) {
    return ABSENT;
  }
  if (!sway.known) {
    return { text: "swing unknown (no valid rope length)", level: "warn" };
  }
  if (!sway.trusted) {
    return { text: `swing estimate not trusted (±${sway.uncertainty_deg.toFixed(1)} deg)`, level: "warn" };
  }
  if (sway.amplitude_deg < STILL_DEG) {
    return { text: "load hanging still", level: "ok" };
  }
  const sensed = sway.sensor ? ", swing sensor" : "";
  return { text: `load swinging about ${sway.amplitude_deg.toFixed(1)} deg${sensed}`, level: "" };
}

/** "100 % of full speed"; "—" where the gateway does not report it. */
export function speedReferenceLine(status, vMax) {
  const ref = status.speed_reference;
  if (typeof ref !== "number") {
    return ABSENT;
  }
  const speed = vMax ? ` (${(ref * vMax).toFixed(3)} m/s)` : "";
  return { text: `${Math.round(ref * 100)} % of full speed${speed}`, level: ref < 1 ? "warn" : "" };
}

/** "2.350 m" while positioning, "none" otherwise; "—" where not reported. */
export function targetLine(status) {
  if (!("positioning" in status) && !("target_position_m" in status)) {
    return ABSENT;
  }
  const target = status.target_position_m;
  if (status.positioning && typeof target === "number") {
    return { text: `going to ${target.toFixed(3)} m`, level: "ok" };
  }
  return { text: "none (buttons move the trolley)", level: "" };
}

/** Anti-sway on, or bypassed (a plain ramp): a bypass is worth a warning colour and word. */
export function bypassLine(status) {
  if (typeof status.bypass !== "boolean") {
    return ABSENT;
  }
  return status.bypass
    ? { text: "BYPASSED: plain ramp, the load may swing", level: "warn" }
    : { text: "on", level: "ok" };
}

const LINK_WORDS = {
  connected: () => "connected",
  connected_fault_latched: (since) =>
    `connected again${since} — the fault "PLC link lost" stays until a reset`,
  failing: (since, error) => `connected, but requests fail${since}${error}`,
  lost: (since, error) => `lost${since}, reconnecting${error}`,
  connecting: () => "connecting…",
  no_cycle: () => "not connected: the control cycle does not run",
};

/**
 * The PLC link as it is (GET state's `link_view`: its condition, since when, and the
 * colour that fits the fault), "lost since 14:02:07"; the counters are for the engineer
 * view. An older gateway without `link_view`: the connection state alone.
 */
export function linkLine(link, view) {
  if (!view || !(view.condition in LINK_WORDS)) {
    if (link.state === "connected") {
      return { text: "connected", level: "ok" };
    }
    return { text: `${link.state}: the crane cannot be moved from here`, level: "bad" };
  }
  const since = view.since == null ? "" : ` since ${timeOfDay(view.since)}`;
  const error = view.last_error && view.condition !== "connected_fault_latched" ? ` (${view.last_error})` : "";
  return { text: LINK_WORDS[view.condition](since, error), level: view.level };
}

/**
 * The latching causes present now, beside the latched fault: "4: drive fault (trolley),
 * for 12 s". None present reads "none" (green under no fault, plain under one: a fault
 * whose causes have all gone waits for a reset alone).
 */
export function presentLine(present, fault) {
  if (present.length === 0) {
    return { text: "none", level: fault === 0 ? "ok" : "" };
  }
  const parts = present.map((cause) => {
    const where = cause.axes.length ? ` (${cause.axes.join(", ")})` : "";
    return `${cause.code}: ${cause.text}${where}, for ${Math.round(cause.age_s)} s`;
  });
  return { text: parts.join("; "), level: "bad" };
}
