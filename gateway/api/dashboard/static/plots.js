// The dashboard's charts, all uPlot (canvas, fast enough to redraw several times a second).
//
// The live plots share one x scale, the time of day on the gateway's clock (local time
// zone, 24 h), that always shows the last `windowS` seconds, so a move scrolls through
// from the right; their cursors are synced, so hovering one shows the same instant in all.

import { axisKey } from "./buffers.js";
import { timeOfDay, timeOfDayPrecise } from "./clock.js";
import uPlot from "./vendor/uplot/uPlot.esm.js";

const HEIGHT = 170;
const STATE_HEIGHT = 230; // seven state names on the axis need room to stay legible
const MIN_SWING_DEG = 0.25; // a calm hook still gets a readable axis, not a lone "0"
const MIN_SPEED_MPS = 0.05; // a trolley at rest gets a m/s axis, not uPlot's 0-100 default
const COLORS = {
  setpoint: "#1f5fbf",
  measured: "#d9822b",
  rope: "#2e8b57",
  state: "#6a3d9a",
  hook: "#c0392b",
  rope2: "#7f6000",
  dmp: "#16a085",
  marker: "#b00020",
};

function width(element) {
  return Math.max(element.clientWidth, 300);
}

function liveOptions(element, windowS, series, extra = {}) {
  return {
    width: width(element),
    height: extra.height || HEIGHT,
    cursor: { sync: { key: "live" } },
    legend: { live: true },
    scales: {
      x: {
        time: true,
        // Always the last windowS seconds, even while the buffer is still filling.
        range: (_u, _min, max) => {
          const end = max ?? Date.now() / 1000;
          return [end - windowS, end];
        },
      },
      ...extra.scales,
    },
    axes: [
      { label: "time of day", space: 80, values: (_u, splits) => splits.map(timeOfDay) },
      ...(extra.axes || [{}]),
    ],
    series: [{ label: "time", value: (_u, v) => timeOfDayPrecise(v) }, ...series],
  };
}

/** New data into `plot`, drawn only where its container is shown (not display: none). */
function draw(plot, element, data) {
  if (element.offsetParent !== null) {
    plot.setData(data);
  }
}

/** A y range that spans at least -least..least, so that a flat zero line stays legible. */
function atLeast(least) {
  return (_u, min, max) => [Math.min(min ?? 0, -least), Math.max(max ?? 0, least)];
}

function line(label, stroke, digits, unit) {
  return {
    label,
    stroke,
    width: 1.5,
    value: (_u, v) => (v == null ? "—" : `${v.toFixed(digits)} ${unit}`),
  };
}

export class LivePlots {
  /**
   * @param {Record<string, HTMLElement>} elements the trolley's velocity, rope, state and
   *   swing containers (and the swing's section); further axes come with addAxis
   * @param {Record<number, string>} stateNames gateway state code -> name
   * @param {number} windowS seconds shown
   */
  constructor(elements, stateNames, windowS) {
    this.elements = elements;
    const codes = Object.keys(stateNames).map(Number);
    const top = Math.max(...codes);
    this.velocity = new uPlot(
      liveOptions(elements.velocity, windowS, [
        line("setpoint", COLORS.setpoint, 3, "m/s"),
        line("measured", COLORS.measured, 3, "m/s"),
      ], { axes: [{ label: "m/s" }], scales: { y: { range: atLeast(MIN_SPEED_MPS) } } }),
      [[], [], []],
      elements.velocity,
    );
    this.rope = new uPlot(
      liveOptions(elements.rope, windowS, [line("rope length", COLORS.rope, 3, "m")], {
        axes: [{ label: "m" }],
      }),
      [[], []],
      elements.rope,
    );
    this.state = new uPlot(
      liveOptions(
        elements.state,
        windowS,
        [
          {
            label: "state",
            stroke: COLORS.state,
            fill: "rgba(106, 61, 154, 0.12)",
            width: 2,
            paths: uPlot.paths.stepped({ align: 1 }),
            value: (_u, v) => (v == null ? "—" : stateNames[v] ?? String(v)),
          },
        ],
        {
          height: STATE_HEIGHT,
          scales: { y: { range: [-0.5, top + 0.5] } },
          axes: [
            {
              size: 110,
              splits: () => codes,
              values: (_u, splits) => splits.map((v) => stateNames[v] ?? ""),
            },
          ],
        },
      ),
      [[], []],
      elements.state,
    );
    this.swing = null; // made on the first sample that carries swing angles
    this.axes = new Map(); // further axes: each one's speed and swing, by name (addAxis)
    this.windowS = windowS;
    // Resized in the next frame, not inside the observer's callback: resizing there can
    // re-trigger the observer ("ResizeObserver loop" errors).
    this.observer = new ResizeObserver(() => requestAnimationFrame(() => this.resize()));
    this.observer.observe(elements.velocity);
  }

  resize() {
    for (const [plot, element] of this.pairs()) {
      plot.setSize({ width: width(element), height: plot.height });
    }
  }

  *pairs() {
    yield [this.velocity, this.elements.velocity];
    yield [this.rope, this.elements.rope];
    yield [this.state, this.elements.state];
    if (this.swing) {
      yield [this.swing, this.elements.swing];
    }
    for (const { elements, velocity, swing } of this.axes.values()) {
      if (velocity) {
        yield [velocity, elements.velocity];
        yield [swing, elements.swing];
      }
    }
  }

  /**
   * Plots for a further axis (ids and titles from axes.js's template): its speed, and the
   * swing in its plane, made once its samples come; its section stays hidden until then.
   * @param {string} axis the axis's name, as its samples' `axes` and GET state name it
   * @param {{section: HTMLElement, velocity: HTMLElement, swing: HTMLElement}} elements
   */
  addAxis(axis, elements) {
    this.axes.set(axis, { elements, velocity: null, swing: null });
  }

  /** The plots of an axis the crane no longer has: gone with its section. */
  removeAxis(axis) {
    const plots = this.axes.get(axis);
    plots?.velocity?.destroy();
    plots?.swing?.destroy();
    this.axes.delete(axis);
  }

  /** An axis's plots, on its first sample: its section shown, its uPlots made. */
  makeAxis(axis, plots) {
    const e = plots.elements;
    e.section.hidden = false;
    plots.velocity = new uPlot(
      liveOptions(e.velocity, this.windowS, [
        line(`${axis} setpoint`, COLORS.setpoint, 3, "m/s"),
        line(`${axis} measured`, COLORS.measured, 3, "m/s"),
      ], { axes: [{ label: "m/s" }], scales: { y: { range: atLeast(MIN_SPEED_MPS) } } }),
      [[], [], []],
      e.velocity,
    );
    plots.swing = new uPlot(
      liveOptions(
        e.swing,
        this.windowS,
        [
          line(`${axis} hook θ1`, COLORS.hook, 3, "°"),
          line(`${axis} θ2`, COLORS.rope2, 3, "°"),
          line(`${axis} DMP θ1+θ2`, COLORS.dmp, 3, "°"),
        ],
        { axes: [{ label: "deg" }], scales: { y: { range: atLeast(MIN_SWING_DEG) } } },
      ),
      [[], [], [], []],
      e.swing,
    );
  }

  ensureSwing() {
    if (this.swing) {
      return;
    }
    this.elements.swingSection.hidden = false;
    this.swing = new uPlot(
      liveOptions(
        this.elements.swing,
        this.windowS,
        [
          line("hook θ1", COLORS.hook, 3, "°"),
          line("θ2", COLORS.rope2, 3, "°"),
          line("DMP θ1+θ2", COLORS.dmp, 3, "°"),
        ],
        {
          axes: [{ label: "deg" }],
          scales: { y: { range: atLeast(MIN_SWING_DEG) } },
        },
      ),
      [[], [], [], []],
      this.elements.swing,
    );
  }

  /**
   * Redraw from the window's columns (the same arrays, so no copies are made). A plot the
   * view hides (the engineer's, in the operator view) is not drawn: on a crane of several
   * axes those are half the plots, and drawing is most of what the page does. It is drawn
   * at the first update after it is shown.
   */
  update(window) {
    const c = window.columns;
    const t = window.t;
    draw(this.velocity, this.elements.velocity, [t, c.setpoint_mps, c.trolley_speed_mps]);
    draw(this.rope, this.elements.rope, [t, c.rope_length_m]);
    draw(this.state, this.elements.state, [t, c.state]);
    if (window.last("theta1_deg") != null || window.last("dmp_deg") != null) {
      this.ensureSwing();
    }
    if (this.swing) {
      draw(this.swing, this.elements.swing, [t, c.theta1_deg, c.theta2_deg, c.dmp_deg]);
    }
    for (const [axis, plots] of this.axes) {
      const column = (field) => c[axisKey(axis, field)];
      if (!plots.velocity && window.last(axisKey(axis, "state")) != null) {
        this.makeAxis(axis, plots);
      }
      if (plots.velocity) {
        const e = plots.elements;
        draw(plots.velocity, e.velocity, [t, column("setpoint_mps"), column("speed_mps")]);
        draw(plots.swing, e.swing, [t, column("theta1_deg"), column("theta2_deg"), column("dmp_deg")]);
        e.velocity.dataset.samples = String(window.length);
        e.velocity.dataset.held = String(window.count(axisKey(axis, "state"))); // its own
      }
    }
    // For people and tests alike: what the velocity plot holds right now.
    const data = this.elements.velocity.dataset;
    data.samples = String(window.length);
    data.firstSeq = String(window.firstSeq ?? "");
    data.lastSeq = String(window.lastSeq);
    data.gaps = String(window.gaps);
    data.restarts = String(window.restarts);
  }
}

/**
 * l_v and t_alpha against l_1 for the profile's ERL tables, with the current rope length
 * drawn as a vertical line. Rebuilt only when the tables change.
 */
export class ErlPlot {
  constructor(element) {
    this.element = element;
    this.plot = null;
    this.key = "";
    this.ropeLength = null;
  }

  /** @param {{label: string, table: object, active: boolean}[]} tables */
  setTables(tables) {
    const key = JSON.stringify(tables);
    if (key === this.key) {
      return;
    }
    this.key = key;
    if (this.plot) {
      this.plot.destroy();
      this.plot = null;
    }
    if (tables.length === 0) {
      return;
    }
    // Tables may have different grids: uPlot.join aligns them on the union of l_1 values.
    const data = uPlot.join(
      tables.map(({ table }) => [table.l1, table.l_v, table.t_alpha]),
    );
    const series = [{ label: "l₁", value: (_u, v) => (v == null ? "—" : `${v.toFixed(3)} m`) }];
    for (const { label, active } of tables) {
      const dash = active ? undefined : [6, 4];
      const tag = active ? `${label} (in use)` : label;
      series.push({
        label: `l_v ${tag}`,
        scale: "m",
        stroke: COLORS.setpoint,
        dash,
        width: active ? 2 : 1,
        spanGaps: true,
        points: { show: true, size: 4 },
        value: (_u, v) => (v == null ? "—" : `${v.toFixed(4)} m`),
      });
      series.push({
        label: `t_α ${tag}`,
        scale: "s",
        stroke: COLORS.measured,
        dash,
        width: active ? 2 : 1,
        spanGaps: true,
        points: { show: true, size: 4 },
        value: (_u, v) => (v == null ? "—" : `${v.toFixed(4)} s`),
      });
    }
    this.plot = new uPlot(
      {
        width: width(this.element),
        height: 220,
        scales: { x: { time: false } },
        axes: [
          { label: "rope length l₁ (m)" },
          { scale: "m", label: "l_v (m)" },
          { scale: "s", label: "t_α (s)", side: 1, grid: { show: false } },
        ],
        series,
        hooks: { draw: [(u) => this.drawMarker(u)] },
      },
      data,
      this.element,
    );
  }

  setRopeLength(l1) {
    if (l1 == null || (this.ropeLength != null && Math.abs(l1 - this.ropeLength) < 5e-4)) {
      return;
    }
    this.ropeLength = l1;
    this.plot?.redraw(false, false);
  }

  resize() {
    this.plot?.setSize({ width: width(this.element), height: 220 });
  }

  drawMarker(u) {
    if (this.ropeLength == null) {
      return;
    }
    const x = u.valToPos(this.ropeLength, "x", true);
    const { top, height, left, width: w } = u.bbox;
    if (x < left || x > left + w) {
      return; // outside the table's range: the text below the plot says so
    }
    const ctx = u.ctx;
    ctx.save();
    ctx.strokeStyle = COLORS.marker;
    ctx.lineWidth = 2 * uPlot.pxRatio;
    ctx.setLineDash([4 * uPlot.pxRatio, 3 * uPlot.pxRatio]);
    ctx.beginPath();
    ctx.moveTo(x, top);
    ctx.lineTo(x, top + height);
    ctx.stroke();
    ctx.restore();
  }
}

/** Linear interpolation in a table, as the gateway does; null outside its range. */
export function lookup(table, l1) {
  const xs = table.l1;
  if (l1 < xs[0] - 1e-9 || l1 > xs[xs.length - 1] + 1e-9) {
    return null;
  }
  let i = 1;
  while (i < xs.length - 1 && xs[i] < l1) {
    i++;
  }
  const f = Math.min(Math.max((l1 - xs[i - 1]) / (xs[i] - xs[i - 1]), 0), 1);
  const mix = (ys) => ys[i - 1] + f * (ys[i] - ys[i - 1]);
  return { l_v: mix(table.l_v), t_alpha: mix(table.t_alpha) };
}
