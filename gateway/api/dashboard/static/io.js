// The engineer's live I/O page: GET io, every mapped input and output as the control
// cycle last read and wrote it, one table per axis (the crane's own signals first).
//
// Polled only while it can be seen (the engineer view on, the browser tab visible), so
// an operator's page costs the gateway nothing for it. Each row shows where the PLC keeps
// the signal, its raw wire value beside its value in units, its quality (written out and
// marked with a symbol, not told by colour alone, with why it is not good) and how long
// ago it last changed. The page only reads: nothing here can force an output.

import { getJson } from "./api.js";

const POLL_MS = 500;
const IDLE_MS = 1000; // how often a hidden page looks whether it is shown again
const RETRY_MS = 3000;
const QUALITY = {
  good: { symbol: "✓", text: "good" },
  implausible: { symbol: "▲", text: "implausible" },
  stale: { symbol: "○", text: "stale" },
};
const COLUMNS = ["Signal", "Dir", "Table", "Address", "Type", "Raw", "Value", "Unit", "Quality", "Changed"];

export class IoPage {
  /**
   * @param {HTMLElement} container where the tables go (one per axis)
   * @param {HTMLElement} note a line saying what is shown (or why nothing is)
   * @param {() => boolean} visible whether the page can be seen now
   */
  constructor(container, note, visible) {
    this.container = container;
    this.note = note;
    this.visible = visible;
  }

  start() {
    this.poll();
  }

  async poll() {
    let delay = IDLE_MS;
    if (this.visible() && document.visibilityState === "visible") {
      delay = POLL_MS;
      try {
        this.render(await getJson("io"));
      } catch (error) {
        this.note.textContent = `I/O not loaded: ${error.message}`;
        this.note.dataset.level = "bad";
        delay = RETRY_MS;
      }
    }
    setTimeout(() => this.poll(), delay); // after the answer: never two polls in flight
  }

  render(view) {
    const groups = new Map([[null, []]]);
    for (const axis of view.axes) {
      groups.set(axis, []);
    }
    for (const tag of view.tags) {
      if (!groups.has(tag.axis)) {
        groups.set(tag.axis, []);
      }
      groups.get(tag.axis).push(tag);
    }
    const tables = [];
    for (const [axis, tags] of groups) {
      if (tags.length) {
        tables.push(title(axis === null ? "Crane" : capitalised(axis)), table(tags));
      }
    }
    this.container.replaceChildren(...tables);
    const bad = view.tags.filter((tag) => tag.quality !== "good").length;
    this.note.textContent =
      `${view.tags.length} tags over ${view.transport}, PLC link ${view.link_state}` +
      (bad ? `; ${bad} not good` : "; all good") +
      ". Read-only: nothing here forces an output.";
    this.note.dataset.level = bad ? "bad" : "";
  }
}

function capitalised(text) {
  return text.charAt(0).toUpperCase() + text.slice(1);
}

function title(text) {
  const h3 = document.createElement("h3");
  h3.textContent = text;
  return h3;
}

function cell(text, className) {
  const td = document.createElement("td");
  td.textContent = text;
  if (className) {
    td.className = className;
  }
  return td;
}

function shown(value) {
  if (value === null || value === undefined) {
    return "—";
  }
  if (typeof value === "number" && !Number.isInteger(value)) {
    return String(Number(value.toPrecision(6)));
  }
  return String(value);
}

/** "12" for a word, "12.3" for bit 3 of it, "12.12-15" for a field of bits 12 to 15. */
function address(tag) {
  if (tag.bit === null) {
    return tag.address;
  }
  const last = tag.bits ? tag.bit + tag.bits - 1 : tag.bit;
  return last === tag.bit ? `${tag.address}.${tag.bit}` : `${tag.address}.${tag.bit}-${last}`;
}

function changed(seconds) {
  if (seconds === null) {
    return "never";
  }
  return seconds < 60 ? `${seconds.toFixed(1)} s ago` : `${Math.round(seconds / 60)} min ago`;
}

function table(tags) {
  const element = document.createElement("table");
  element.className = "io-table";
  const head = element.createTHead().insertRow();
  for (const name of COLUMNS) {
    const th = document.createElement("th");
    th.scope = "col";
    th.textContent = name;
    head.append(th);
  }
  const body = element.createTBody();
  for (const tag of tags) {
    const quality = QUALITY[tag.quality] ?? { symbol: "?", text: tag.quality };
    const tr = body.insertRow();
    tr.dataset.signal = tag.signal;
    tr.dataset.direction = tag.direction;
    tr.dataset.quality = tag.quality;
    const mark = cell("", "io-quality");
    const symbol = document.createElement("span");
    symbol.setAttribute("aria-hidden", "true");
    symbol.textContent = quality.symbol + " ";
    mark.append(symbol, quality.text + (tag.why ? `: ${tag.why}` : ""));
    tr.append(
      cell(tag.signal, "io-signal"),
      cell(tag.direction === "output" ? "out" : "in"),
      cell(tag.table),
      cell(address(tag), "io-address"),
      cell(tag.type),
      cell(shown(tag.raw), "io-number"),
      cell(shown(tag.value), "io-number"),
      cell(tag.unit ?? ""),
      mark,
      cell(changed(tag.last_change_s), "io-number"),
    );
  }
  return element;
}
