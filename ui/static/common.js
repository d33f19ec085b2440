// Calls to the REST API from the pages: the session cookie authenticates, the CSRF cookie is echoed.
"use strict";

function csrfToken() {
  const match = document.cookie.match(/(?:^|; )svl_csrf=([^;]*)/);
  return match ? decodeURIComponent(match[1]) : "";
}

async function api(path, options = {}) {
  const headers = { "X-CSRF-Token": csrfToken(), ...(options.headers || {}) };
  let body = options.body;
  if (options.json !== undefined) {
    headers["Content-Type"] = "application/json";
    body = JSON.stringify(options.json);
  }
  const response = await fetch("/api/v1" + path, { method: options.method || "GET", headers, body,
                                                   credentials: "same-origin" });
  if (response.status === 401) {
    location.href = "/login?next=" + encodeURIComponent(location.pathname);
    throw new Error("logged out");
  }
  const isJson = (response.headers.get("content-type") || "").includes("json");
  const data = isJson ? await response.json() : null;
  if (!response.ok) throw new Error(errorText(data, response.statusText));
  return data;
}

function errorText(data, fallback) {
  if (!data || data.detail === undefined) return fallback;
  if (typeof data.detail === "string") return data.detail;
  return data.detail.map((d) => `${(d.loc || []).join(".")}: ${d.msg}`).join("; ");
}

function element(tag, attributes = {}, ...children) {
  const node = document.createElement(tag);
  for (const [key, value] of Object.entries(attributes)) {
    if (key === "class") node.className = value;
    else node.setAttribute(key, value);
  }
  for (const child of children) node.append(child);
  return node;
}

// Where a click fell on an image or canvas, as a pixel [x, y] (integers, x right, y down) of the
// width x height picture it shows, whatever size it is displayed at.
function pixelAt(event, node, width, height) {
  const rect = node.getBoundingClientRect();
  const x = Math.floor(((event.clientX - rect.left) * width) / rect.width);
  const y = Math.floor(((event.clientY - rect.top) * height) / rect.height);
  return [Math.min(width - 1, Math.max(0, x)), Math.min(height - 1, Math.max(0, y))];
}

// A target "X,Y" as [x, y]; null for "auto", nothing, or text that is not a point.
function targetPoint(text) {
  const match = (text || "").trim().match(/^(\d+(?:\.\d*)?)\s*,\s*(\d+(?:\.\d*)?)$/);
  return match ? [Number(match[1]), Number(match[2])] : null;
}

// A ring and cross of radius r around (x, y), in the canvas' own pixels, readable on any frame.
function drawMarker(g, x, y, r) {
  for (const [color, width] of [["#000", r / 3 + 2], ["#f08c00", r / 3]]) {
    g.strokeStyle = color;
    g.lineWidth = width;
    g.beginPath();
    g.arc(x, y, r, 0, 2 * Math.PI);
    g.moveTo(x - 2 * r, y);
    g.lineTo(x + 2 * r, y);
    g.moveTo(x, y - 2 * r);
    g.lineTo(x, y + 2 * r);
    g.stroke();
  }
}
