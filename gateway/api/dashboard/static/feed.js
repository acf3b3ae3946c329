// Telemetry into the sample window: the ring's history on open, then the live stream,
// with neither a gap nor a duplicate between them, and a clear mark when it stops.
//
// On open (and after every lost connection) the page asks GET telemetry for what the
// gateway's ring holds after the newest sample it has (all of it, the first time: up to
// 60 s), then opens the live stream at exactly the `next_seq` of that answer. The
// EventSource's own reconnection is not relied on: when the stream breaks, the page closes
// it and goes through the same two steps again, so a break is filled from the ring, and a
// gateway that restarted meanwhile (another clock: `epoch_unix` moved) starts a fresh
// window instead of resuming where the old gateway's sequence numbers were. The same goes
// for a `gap` event: the stream skips ahead when its client is more than a batch behind
// (a busy laptop, or the seconds between the GET and the stream's first batch), but what
// it skipped is still in the ring, so the page fetches it rather than leave a hole. Only
// samples the ring no longer holds (the page was away for over a minute) stay a hole.
//
// "Stale" means no sample for STALE_MS, whatever the reason: the stream is down (the
// gateway or the network), or it is open but carries nothing (the control cycle stopped).

import { getJson, liveStreamUrl } from "./api.js";

const BACKFILL = 3000; // the gateway's whole ring (RING_CAPACITY)
const STALE_MS = 1500; // 75 cycles at 20 ms; stream batches come every 50 ms
const CHECK_MS = 250;
const RETRY_MS = 1000;
const SAME_CLOCK_S = 1.0; // epoch_unix of one gateway varies by ms (clock slew), not by s
// Up to 3000 samples (about 1.8 MB of JSON on a one-axis crane, 3.2 MB on a three-axis
// one): seconds on a busy gateway, where the 3 s of the small polls would abort it again
// and again and leave the page without history.
const FETCH_TIMEOUT_MS = 20000;

export class TelemetryFeed {
  /**
   * @param {import("./buffers.js").SampleWindow} window
   * @param {{onData: () => void, onLink: (text: string, level: string) => void,
   *          onStale: (stale: boolean, lastUnixS: number | undefined) => void}} hooks
   */
  constructor(window, hooks) {
    this.window = window;
    this.hooks = hooks;
    this.source = null;
    this.lastArrival = performance.now();
    this.stale = false;
    this.backfilled = null; // samples the first GET brought, and the seq live began at
    this.missed = 0;
    this.fetches = 0; // GET telemetry answers taken: the first, then one per break or skip
  }

  start() {
    this.sync();
    setInterval(() => this.checkStale(), CHECK_MS);
  }

  /** GET what the ring holds after our newest sample, then stream from its next_seq. */
  async sync() {
    const w = this.window;
    let page;
    try {
      page = await getJson(
        w.lastSeq < 0 ? `telemetry?limit=${BACKFILL}` : `telemetry?since=${w.lastSeq + 1}&limit=${BACKFILL}`,
        FETCH_TIMEOUT_MS,
      );
    } catch (error) {
      this.hooks.onLink(`stream down: ${error.message}, retrying`, "bad");
      setTimeout(() => this.sync(), RETRY_MS);
      return;
    }
    if (w.lastSeq >= 0 && Math.abs(page.epoch_unix - w.epoch) > SAME_CLOCK_S) {
      // Another gateway (restarted): its sequence numbers start afresh.
      w.clear();
      w.restarts += 1;
      this.sync();
      return;
    }
    this.fetches += 1;
    w.epoch = page.epoch_unix;
    this.take(page.samples);
    if (this.backfilled === null) {
      this.backfilled = { count: page.samples.length, liveFrom: page.next_seq };
    }
    if (page.missed > 0) {
      this.noteMissed(page.missed);
    }
    this.open(page.next_seq);
  }

  open(since) {
    const source = new EventSource(`${liveStreamUrl()}?since=${since}`);
    this.source = source;
    source.addEventListener("open", () => {
      if (!this.missed) {
        this.hooks.onLink("stream live", "ok");
      }
    });
    source.addEventListener("sample", (event) => {
      if (source === this.source) {
        this.take([JSON.parse(event.data)]);
      }
    });
    source.addEventListener("gap", () => {
      // Skipped ahead: fetch the skipped samples from the ring, then stream on after them.
      this.close(source);
      this.sync();
    });
    source.addEventListener("error", () => {
      // Closed here, whatever EventSource would do next: sync() fills the break from the
      // ring and reopens at the right sample (and retries a refused stream, e.g. a 503).
      this.close(source);
      this.hooks.onLink("stream lost, reconnecting", "bad");
      setTimeout(() => this.sync(), RETRY_MS);
    });
  }

  /** Stop listening to `source`: events it has queued already are ignored. */
  close(source) {
    source.close();
    if (source === this.source) {
      this.source = null;
    }
  }

  take(samples) {
    if (samples.length === 0) {
      return;
    }
    for (const sample of samples) {
      this.window.push(sample);
    }
    this.lastArrival = performance.now();
    this.hooks.onData();
    this.checkStale();
  }

  /** Samples the ring had overwritten before the page fetched them: a hole in the plots. */
  noteMissed(count) {
    this.missed += count;
    this.hooks.onLink(`stream live (${this.missed} samples lost while away)`, "warn");
  }

  checkStale() {
    const stale = performance.now() - this.lastArrival > STALE_MS;
    if (stale !== this.stale) {
      this.stale = stale;
      this.hooks.onStale(stale, this.window.last("t"));
    }
  }
}
