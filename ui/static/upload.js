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
