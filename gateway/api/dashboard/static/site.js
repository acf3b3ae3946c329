// The site page: polls GET api/v1/cranes each second and draws one row per crane.
// Text goes in through textContent only: a crane's name or a fault text is never HTML.

const LIST = "api/v1/cranes";
const POLL_MS = 1000;
const body = document.querySelector("#cranes tbody");
const badge = document.getElementById("api-badge");

function cell(text, className) {
  const td = document.createElement("td");
  td.textContent = text;
  if (className) td.className = className;
  return td;
}

function row(crane) {
  const tr = document.createElement("tr");
  tr.dataset.crane = crane.name;
  const name = document.createElement("td");
  const link = document.createElement("a");
  link.href = crane.page.replace(/^\//, ""); // relative: the page may sit under a prefix
  link.textContent = crane.name;
  name.append(link);
  const causes = crane.present.map((c) => `code ${c.code}: ${c.text}` + (c.axes.length ? ` (${c.axes.join(", ")})` : ""));
  tr.append(
    name,
    cell(crane.state, `state-${crane.state}`),
    cell(crane.ready ? "yes" : "no: " + crane.reasons.join("; "), crane.ready ? "yes" : "no"),
    cell(crane.fault ? `${crane.fault}: ${crane.fault_text}` : "—"),
    cell(causes.length ? causes.join("; ") : "—"),
    cell(crane.link),
  );
  return tr;
}

async function poll() {
  try {
    const response = await fetch(LIST, { cache: "no-store" });
    if (!response.ok) throw new Error(`HTTP ${response.status}`);
    const cranes = await response.json();
    body.replaceChildren(...cranes.map(row));
    badge.textContent = "live";
    badge.classList.remove("bad");
  } catch (error) {
    badge.textContent = `API unreachable (${error.message})`;
    badge.classList.add("bad");
  }
  setTimeout(poll, POLL_MS);
}

poll();
