// A sliding time window of telemetry samples, one plain array per field (uPlot's layout).
//
// The stream sends 50 samples/s for as long as the page is open (days, on a commissioning
// laptop), so the window must not grow: samples older than `windowS` are cut from the
// front. Cutting in batches (`slack`) keeps that amortised O(1) per sample instead of one
// splice per sample; `maxPoints` is a second bound in case the clock misbehaves.
//
// Times are kept as times of day (unix s): a sample's `t` (s since the gateway started)
// plus `epoch`, the gateway's wall clock at t = 0, so the plots' axis reads as a clock. A
// jump in the sequence numbers (samples the ring overwrote before they were fetched) gets a
// row of nulls, so the plots break the line there instead of drawing across the hole.
//
// A column is a field at a sample's top level (`setpoint_mps`), or one of an axis's fields
// in the sample's `axes` (`axisKey("bridge", "speed_mps")`). The page learns a crane's axes
// from its state poll, which may answer after the first samples: an axis's columns are
// added then, with nulls for the samples held already.

/** The column of `field` of axis `axis`, e.g. "bridge.speed_mps". */
export function axisKey(axis, field) {
  return `${axis}.${field}`;
}

export class SampleWindow {
  /**
   * @param {string[]} fields sample fields to keep (besides `t`)
   * @param {number} windowS seconds of history
   * @param {number} maxPoints hard cap on samples kept
   */
  constructor(fields, windowS, maxPoints) {
    this.readers = new Map(fields.map((f) => [f, (sample) => sample[f]]));
    this.windowS = windowS;
    this.maxPoints = maxPoints;
    this.slack = Math.max(16, Math.floor(maxPoints / 20));
    this.epoch = 0;
    this.restarts = 0; // times the sequence went back: a new gateway
    this.clear();
  }

  clear() {
    this.t = [];
    this.seq = [];
    this.columns = Object.fromEntries([...this.readers.keys()].map((f) => [f, []]));
    this.lastSeq = -1;
    this.gaps = 0; // samples missing between two that are held
  }

  get length() {
    return this.t.length;
  }

  /** Columns of `fields` of axis `axis` (from each sample's `axes`), null where not held. */
  addAxis(axis, fields) {
    for (const field of fields) {
      const key = axisKey(axis, field);
      if (this.readers.has(key)) {
        continue;
      }
      this.readers.set(key, (sample) => sample.axes?.[axis]?.[field]);
      this.columns[key] = new Array(this.t.length).fill(null);
    }
  }

  /** The newest sample's value of `field`, or undefined when empty. */
  last(field) {
    const column = field === "t" ? this.t : this.columns[field];
    return column[column.length - 1];
  }

  /** The oldest held sample's sequence number, or undefined when empty. */
  get firstSeq() {
    return this.seq.find((s) => s !== null);
  }

  /** Append one sample; a sequence number going back means the gateway restarted. */
  push(sample) {
    if (sample.seq <= this.lastSeq) {
      this.clear();
      this.restarts += 1;
    }
    const t = sample.t + this.epoch;
    if (this.lastSeq >= 0 && sample.seq > this.lastSeq + 1) {
      this.gaps += sample.seq - this.lastSeq - 1;
      this.row((this.last("t") + t) / 2, null, {});
    }
    this.lastSeq = sample.seq;
    this.row(t, sample.seq, sample);
    this.trim();
  }

  row(t, seq, sample) {
    this.t.push(t);
    this.seq.push(seq);
    for (const [f, read] of this.readers) {
      const v = read(sample);
      // uPlot draws null as a gap: a missing reading must not look like a zero.
      this.columns[f].push(v === undefined ? null : v);
    }
  }

  trim() {
    const t = this.t;
    const oldest = t[t.length - 1] - this.windowS;
    let cut = 0;
    if (t[this.slack] !== undefined && t[this.slack] < oldest) {
      cut = lowerBound(t, oldest);
    }
    cut = Math.max(cut, t.length - this.maxPoints);
    if (cut > 0) {
      t.splice(0, cut);
      this.seq.splice(0, cut);
      for (const f of this.readers.keys()) {
        this.columns[f].splice(0, cut);
      }
    }
  }

  /** How many held samples have a value of `field` (not null). */
  count(field) {
    return this.columns[field].reduce((n, v) => (v === null ? n : n + 1), 0);
  }

  /** Largest value of `field` over the last `seconds`, ignoring nulls. */
  maxOver(field, seconds) {
    const t = this.t;
    const column = this.columns[field];
    const since = t[t.length - 1] - seconds;
    let best = null;
    for (let i = t.length - 1; i >= 0 && t[i] >= since; i--) {
      const v = column[i];
      if (v !== null && (best === null || v > best)) {
        best = v;
      }
    }
    return best;
  }
}

/** First index whose value is >= x in a sorted array. */
function lowerBound(values, x) {
  let lo = 0;
  let hi = values.length;
  while (lo < hi) {
    const mid = (lo + hi) >>> 1;
    if (values[mid] < x) {
      lo = mid + 1;
    } else {
      hi = mid;
    }
  }
  return lo;
}
