// The upload form: sends the video as multipart with a progress bar and shows the API's answer.
"use strict";

const form = document.getElementById("upload");
const message = document.getElementById("message");
const bar = document.getElementById("progress");

document.getElementById("camera-file").addEventListener("change", async (event) => {
  const file = event.target.files[0];
  if (!file) return;
  document.getElementById("camera").value = await file.text();
  form.querySelector("input[value=given]").checked = true;
});

// The chosen video's first frame, decoded here: a click on it sets the target to that pixel of the video.
const targetField = document.getElementById("target");
const firstFrame = { canvas: document.getElementById("first-frame"), video: null, url: null };

document.getElementById("file").addEventListener("change", (event) => showFirstFrame(event.target.files[0]));

function showFirstFrame(file) {
  if (firstFrame.url) URL.revokeObjectURL(firstFrame.url);
  Object.assign(firstFrame, { video: null, url: file ? URL.createObjectURL(file) : null });
  firstFrame.canvas.hidden = true;
  if (!file) return;
  const video = document.createElement("video"), url = firstFrame.url;
  const current = () => firstFrame.url === url;  // not a file chosen before the last one
  video.muted = true;
  video.preload = "auto";
  video.onloadeddata = () => { if (current()) video.currentTime = 0; };
  const cannotDecode = () => hint("This browser cannot decode the video to show its first frame; type the " +
                                  "target as X,Y (pixels of the first frame) or auto. The upload still works.", true);
  video.onseeked = () => {
    if (!current()) return;
    if (!video.videoWidth) return cannotDecode();
    firstFrame.video = video;
    drawWhenDecoded(current, cannotDecode, 40);
  };
  video.onerror = () => current() && cannotDecode();
  video.src = url;
}

// Chromium was once seen to draw nothing (a transparent canvas) right after `seeked`: try again a while.
function drawWhenDecoded(current, cannotDecode, tries) {
  const { canvas, video } = firstFrame;
  drawFirstFrame();
  if (canvas.getContext("2d").getImageData(0, 0, 1, 1).data[3] > 0) {
    hint(`Click the instrument to fit on the first frame (${video.videoWidth}x${video.videoHeight}).`, false);
  } else if (tries > 0) {
    setTimeout(() => current() && drawWhenDecoded(current, cannotDecode, tries - 1), 50);
  } else {
    cannotDecode();
  }
}

function drawFirstFrame() {
  const { canvas, video } = firstFrame;
  if (!video) return;
  canvas.width = video.videoWidth;
  canvas.height = video.videoHeight;
  const g = canvas.getContext("2d");
  g.drawImage(video, 0, 0);
  const point = targetPoint(targetField.value);
  if (point) drawMarker(g, point[0] + 0.5, point[1] + 0.5, Math.max(4, canvas.width / 80));
  canvas.hidden = false;
}

firstFrame.canvas.addEventListener("click", (event) => {
  const { canvas } = firstFrame;
  targetField.value = pixelAt(event, canvas, canvas.width, canvas.height).join(",");
  drawFirstFrame();
});
targetField.addEventListener("input", drawFirstFrame);
document.getElementById("target-auto").addEventListener("click", () => {
  targetField.value = "auto";
  drawFirstFrame();
});

function hint(text, isError) {
  const node = document.getElementById("first-frame-hint");
  node.textContent = text;
  node.className = isError ? "error" : "hint";
}

function ranges(text) {
  if (!text.trim()) return null;
  return text.split(",").map((part) => {
    const match = part.trim().match(/^(\d+)\s*-\s*(\d+)$/);
    if (!match) throw new Error(`episodes: "${part.trim()}" is not a range like 0-90`);
    return [Number(match[1]), Number(match[2])];
  });
}

form.addEventListener("submit", (event) => {
  event.preventDefault();
  const data = new FormData();
  try {
    data.append("file", document.getElementById("file").files[0]);
    data.append("instrument", document.getElementById("instrument").value);
    data.append("task", document.getElementById("task").value);
    if (form.querySelector("input[name=camera-mode]:checked").value === "given") {
      data.append("camera", document.getElementById("camera").value);
    }
    const target = document.getElementById("target").value.trim();
    if (target) data.append("target", target);
    const episodes = ranges(document.getElementById("episodes").value);
    if (episodes) data.append("episodes", JSON.stringify(episodes));
  } catch (error) {
    show(error.message, true);
    return;
  }
  send(data);
});

function send(data) {
  const request = new XMLHttpRequest();
  request.open("POST", "/api/v1/videos");
  request.setRequestHeader("X-CSRF-Token", csrfToken());
  bar.hidden = false;
  bar.value = 0;
  request.upload.onprogress = (e) => { if (e.lengthComputable) bar.value = (100 * e.loaded) / e.total; };
  request.onload = () => {
    bar.value = 100;
    const body = JSON.parse(request.responseText || "{}");
    if (request.status === 201) {
      show(`Uploaded ${body.filename}: ${body.episodes.length} episode(s) queued. `, false);
      message.append(element("a", { href: "/", id: "to-episodes" }, "See them in the episode list"));
    } else {
      show(`Upload refused (${request.status}): ${errorText(body, request.statusText)}`, true);
    }
  };
  request.onerror = () => show("The upload was interrupted; try again.", true);
  request.send(data);
}

function show(text, isError) {
  message.textContent = text;
  message.className = isError ? "error" : "ok";
}
