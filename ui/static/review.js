// The review page: the fitted outline over each frame, plots over time, accept/reject with a reason.
"use strict";

const root = document.getElementById("review");
const episodeId = Number(root.dataset.episode);
const $ = (id) => document.getElementById(id);
const state = { index: 0, frames: [], fps: 30, playing: null, flagged: [], series: null, needle: null, poll: null,
                touching: [], choosing: false, choice: null };

async function load() {
  const episode = await api(`/episodes/${episodeId}`);
  showEpisode(episode);
  if (!["labeled", "accepted", "rejected"].includes(episode.status)) {
    $("frame").src = `/api/v1/episodes/${episodeId}/frames/0.jpg`;
    $("slider").max = String(episode.end - episode.start - 1);
    state.frames = new Array(episode.end - episode.start).fill(null);
    state.series = null;  // after a rerun the earlier overlay is out of date
    clearTimeout(state.poll);
    state.poll = setTimeout(load, 3000);  // not labelled yet: show the raw frames and look again
    return;
  }
  const poses = await api(`/episodes/${episodeId}/poses`);
  state.frames = poses.frames;
  state.fps = poses.fps;
  state.flagged = poses.frames.filter((f) => f.flags.length).map((f) => f.index);
  state.series = seriesOf(poses.frames);
  state.needle = (await api(`/episodes/${episodeId}/needle`).catch(() => null)) || null;
  $("slider").max = String(state.frames.length - 1);
  showNeedle();
  seek(0);
  history();
}

function showEpisode(e) {
  $("status").textContent = e.status;
  $("status").className = `badge ${e.status}`;
  const q = e.quality || {};
  state.touching = q.target_touching || [];
  $("summary").textContent = `${e.filename} · ${e.instrument} · "${e.task}" · frames ${e.start}–${e.end}` +
    (q.frames ? ` · mean confidence ${Math.round(100 * q.mean_confidence)}% · ${q.low_confidence_frames} low-confidence frames` : "") +
    (q.camera_moved_frames ? ` · camera moved in ${q.camera_moved_frames} frames` : "") +
    (q.cuts && q.cuts.length ? ` · scene cuts at frames ${q.cuts.map((i) => i + 1).join(", ")}` : "") +
    (q.instruments ? ` · ${q.instruments} instruments in view, fitting #${q.target}` : "") +
    (state.touching.length ? ` · the target touches another instrument in frames ${shownRuns(state.touching)}` +
      ": check its split there" : "") +
    (e.error ? ` · error: ${e.error}` : "");
  $("target").textContent = e.target === "auto" ? "auto: the instrument visible longest"
    : e.target ? `the instrument at ${e.target} (x,y px) on the first frame` : "none given: one instrument in view";
}

// Runs [first, last] of frame indices, numbered as the frame slider numbers them (from 1).
function shownRuns(runs) {
  return runs.map(([a, b]) => (a === b ? `${a + 1}` : `${a + 1}–${b + 1}`)).join(", ");
}

function seriesOf(frames) {
  const deg = 180 / Math.PI;
  const column = (f) => frames.map(f);
  const euler = frames.map((f) => {
    const R = f.T_camera_tool;
    return [Math.atan2(R[2][1], R[2][2]), Math.asin(-Math.max(-1, Math.min(1, R[2][0]))), Math.atan2(R[1][0], R[0][0])];
  });
  return {
    position: [0, 1, 2].map((k) => ({ label: "xyz"[k], values: column((f) => 1000 * f.T_camera_tool[k][3]) })),
    rotation: ["roll", "pitch", "yaw"].map((label, k) => ({ label, values: euler.map((e) => deg * e[k]) })),
    jaw: [{ label: "jaw", values: column((f) => deg * f.joints.jaw) }],
    confidence: [{ label: "conf.", values: column((f) => f.confidence) }],
  };
}

function seek(index) {
  const n = state.frames.length;
  if (!n || state.choosing) return;
  state.index = Math.min(n - 1, Math.max(0, index));
  const kind = $("raw").checked || !state.series ? "frames" : "overlay";
  $("frame").src = `/api/v1/episodes/${episodeId}/${kind}/${state.index}.jpg`;
  $("slider").value = String(state.index);
  $("frame-label").textContent = `frame ${state.index + 1} / ${n}`;
  prefetch(kind);
  const frame = state.frames[state.index];
  if (frame) {
    $("frame-quality").textContent = `confidence ${frame.confidence.toFixed(2)} · dice ${frame.quality.dice ?? "–"}` +
      (frame.flags.length ? ` · flagged: ${frame.flags.join(", ")}` : "") +
      (state.touching.some(([a, b]) => a <= state.index && state.index <= b)
        ? " · touches another instrument: check the split" : "");
  }
  drawPlots();
  showNeedle();
}

function prefetch(kind) {
  for (let i = state.index + 1; i < Math.min(state.frames.length, state.index + 4); i++) {
    new Image().src = `/api/v1/episodes/${episodeId}/${kind}/${i}.jpg`;
  }
}

function drawPlots() {
  if (!state.series) return;
  const s = state.series, f = state.flagged, i = state.index;
  linePlot($("plot-position"), "position", "mm", s.position, f, i, seek);
  linePlot($("plot-rotation"), "rotation", "deg", s.rotation, f, i, seek);
  linePlot($("plot-jaw"), "jaw", "deg", s.jaw, f, i, seek);
  linePlot($("plot-confidence"), "confidence", "0–1", s.confidence, f, i, seek);
}

function showNeedle() {
  const canvas = $("needle-mark"), image = $("frame"), needle = state.needle && state.needle.needle;
  $("needle").textContent = !state.needle ? "" : needle
    ? `needle (first frame): centre (${needle.center_px.map((v) => v.toFixed(1)).join(", ")}) px, ` +
      `tangent (${needle.tangent_px.map((v) => v.toFixed(2)).join(", ")})`
    : `no needle: ${state.needle.reason}`;
  canvas.width = image.clientWidth;
  canvas.height = image.clientHeight;
  const g = canvas.getContext("2d");
  g.clearRect(0, 0, canvas.width, canvas.height);
  if (!needle || state.index !== 0 || !image.naturalWidth) return;
  const scale = image.clientWidth / image.naturalWidth;
  const [cx, cy] = needle.center_px.map((v) => v * scale), [tx, ty] = needle.tangent_px;
  g.strokeStyle = "#f08c00";
  g.lineWidth = 2;
  g.beginPath();
  g.arc(cx, cy, 6, 0, 2 * Math.PI);
  g.moveTo(cx - 30 * tx, cy - 30 * ty);
  g.lineTo(cx + 30 * tx, cy + 30 * ty);
  g.stroke();
}

// "Choose the instrument": a click on the first (raw) frame, confirmed, labels the episode again with it.
function chooseTarget() {
  if (state.playing) togglePlay();
  choosing(true);
  $("frame").src = `/api/v1/episodes/${episodeId}/frames/0.jpg`;
}

function choosing(on) {
  Object.assign(state, { choosing: on, choice: null });
  $("choose").hidden = !on;
  $("choose-target").hidden = on;
  $("target-confirm").disabled = true;
  document.querySelector(".viewer").classList.toggle("choosing", on);
  $("choose-hint").textContent = "Click the instrument to fit on the first frame.";
  drawChoice();
}

function pick(event) {
  if (!state.choosing || !$("frame").naturalWidth) return;
  const image = $("frame");
  state.choice = pixelAt(event, image, image.naturalWidth, image.naturalHeight);
  $("choose-hint").textContent = `The instrument at ${state.choice.join(",")} (x,y px); confirm or click again.`;
  $("target-confirm").disabled = false;
  drawChoice();
}

function drawChoice() {
  const canvas = $("target-mark"), image = $("frame");
  canvas.width = image.clientWidth;
  canvas.height = image.clientHeight;
  const g = canvas.getContext("2d");
  g.clearRect(0, 0, canvas.width, canvas.height);
  if (!state.choice || !image.naturalWidth) return;
  const scale = image.clientWidth / image.naturalWidth;
  drawMarker(g, (state.choice[0] + 0.5) * scale, (state.choice[1] + 0.5) * scale, 8);
}

async function confirmTarget() {
  const target = state.choice.join(",");
  try {
    showEpisode(await api(`/episodes/${episodeId}/rerun`, { method: "POST", json: { target } }));
    say(`Labelling again, fitting the instrument at ${target}.`, false);
    choosing(false);
    load();
  } catch (error) {
    say(error.message, true);
  }
}

function togglePlay() {
  if (state.playing) {
    clearInterval(state.playing);
    state.playing = null;
  } else {
    state.playing = setInterval(() => (state.index + 1 < state.frames.length ? seek(state.index + 1) : togglePlay()),
                                1000 / state.fps);
  }
  $("play").textContent = state.playing ? "Pause" : "Play";
}

async function decide(decision) {
  const reason = [$("reason").value, $("reason-text").value.trim()].filter(Boolean).join(": ");
  if (decision === "reject" && !reason) {
    say("Choose or write a reason to reject.", true);
    return;
  }
  try {
    await api(`/episodes/${episodeId}/review`, { method: "POST", json: { decision, reason: reason || null } });
    say(decision === "accept" ? "Accepted." : "Rejected.", false);
    showEpisode(await api(`/episodes/${episodeId}`));
    history();
  } catch (error) {
    say(error.message, true);
  }
}

async function history() {
  const events = await api(`/episodes/${episodeId}/events`);
  $("history").replaceChildren(...events.filter((e) => e.action === "review").map((e) =>
    element("li", {}, `${new Date(e.at).toLocaleString()} · ${e.actor}: ${e.detail.decision}` +
                      (e.detail.reason ? ` (${e.detail.reason})` : ""))));
}

async function nextEpisode() {
  const page = await api("/episodes?status=labeled&order=review&page_size=2");
  const next = page.items.find((e) => e.id !== episodeId);
  if (next) location.href = `/episodes/${next.id}`;
  else say("No other episode is waiting for review.", false);
}

async function open3d() {
  try {
    const view = await api(`/episodes/${episodeId}/view3d`, { method: "POST" });
    window.open(view.url, "surgvil-3d");
  } catch (error) {
    say(error.message, true);
  }
}

function say(text, isError) {
  $("decision-message").textContent = text;
  $("decision-message").className = isError ? "error" : "ok";
}

$("prev").onclick = () => seek(state.index - 1);
$("next").onclick = () => seek(state.index + 1);
$("play").onclick = togglePlay;
$("slider").oninput = () => seek(Number($("slider").value));
$("raw").onchange = () => seek(state.index);
$("accept").onclick = () => decide("accept");
$("reject").onclick = () => decide("reject");
$("next-episode").onclick = nextEpisode;
$("open-3d").onclick = open3d;
$("frame").onload = () => { showNeedle(); drawChoice(); };
$("frame").onclick = pick;
if ($("choose-target")) {
  $("choose-target").onclick = chooseTarget;
  $("target-confirm").onclick = confirmTarget;
  $("target-cancel").onclick = () => { choosing(false); seek(state.index); };
}
document.addEventListener("keydown", (event) => {
  if (["INPUT", "TEXTAREA", "SELECT"].includes(event.target.tagName)) return;
  const actions = { ArrowLeft: () => seek(state.index - 1), ArrowRight: () => seek(state.index + 1), " ": togglePlay,
                    a: () => decide("accept"), r: () => decide("reject"), n: nextEpisode };
  if (actions[event.key]) {
    event.preventDefault();
    actions[event.key]();
  }
});
load().catch((error) => say(error.message, true));
