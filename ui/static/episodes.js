// The episode list: filters, the review queue first, live progress (polled, no reload).
"use strict";

const RUNNING = new Set(["queued", "segmenting", "fitting"]);

async function refresh() {
  const form = new FormData(document.getElementById("filters"));
  const query = new URLSearchParams({ order: "review", page_size: "500" });
  for (const [key, value] of form) if (value) query.set(key, value);
  const page = await api("/episodes?" + query);
  const body = document.querySelector("#episodes tbody");
  body.replaceChildren(...page.items.map(row));
  document.getElementById("episodes-empty").hidden = page.items.length > 0;
}

function row(e) {
  const quality = e.quality || {};
  return element("tr", { "data-id": e.id, "data-status": e.status },
    element("td", {}, element("a", { href: `/episodes/${e.id}` }, String(e.id))),
    element("td", {}, e.filename), element("td", {}, e.instrument), element("td", {}, e.task),
    element("td", {}, `${e.start}–${e.end}`),
    element("td", {}, element("span", { class: `badge ${e.status}` }, e.status),
            e.error ? element("div", { class: "error" }, e.error) : ""),
    element("td", {}, progress(e)),
    element("td", {}, quality.mean_confidence === undefined ? "" : `${Math.round(100 * quality.mean_confidence)}%`),
    element("td", {}, quality.low_confidence_frames === undefined ? "" : String(quality.low_confidence_frames)));
}

function progress(e) {
  if (!RUNNING.has(e.status)) return "";
  const bar = element("progress", { max: String(e.progress.total || 1), value: String(e.progress.done) });
  return element("span", { class: "stage" }, bar, ` ${e.progress.stage || "waiting"} ${e.progress.done}/${e.progress.total}`);
}

document.getElementById("filters").addEventListener("input", refresh);
refresh();
setInterval(() => refresh().catch(() => {}), 2000);
