// The studio's page: a drawing pad and an upload, each sent as the image's bytes to
// /api/sketch; one card per sketch, polled until its sketch (and its video) is done. Every
// text from the server goes in as text, never as HTML.
"use strict";

const $ = (id) => document.getElementById(id);
const pad = $("pad");
const ink = pad.getContext("2d");
// The pad is 8 canvas pixels a target pixel: a 12 px line is the Commander's 1.5 px pen.
const PEN = 12;
const POLL_MS = 400;
// Pair name -> the arm its Stroker drives (null where the server could not read it).
let arms = {};

function armOf(pair) {
  return arms[pair] || "robot arm";
}

function showArm() {
  $("arm").textContent = armOf($("pair").value);
}

function clearPad() {
  ink.fillStyle = "white";
  ink.fillRect(0, 0, pad.width, pad.height);
}

function padPoint(event) {
  const box = pad.getBoundingClientRect();
  return [(event.clientX - box.left) * pad.width / box.width,
          (event.clientY - box.top) * pad.height / box.height];
}

function stroke(from, to) {
  ink.strokeStyle = "black";
  ink.lineWidth = PEN;
  ink.lineCap = "round";
  ink.lineJoin = "round";
  ink.beginPath();
  ink.moveTo(...from);
  ink.lineTo(...to);
  ink.stroke();
}

// Pointer events are mouse, pen and touch alike; the capture keeps a line going off the pad.
let last = null;
pad.addEventListener("pointerdown", (event) => {
  pad.setPointerCapture(event.pointerId);
  last = padPoint(event);
  stroke(last, last);
});
pad.addEventListener("pointermove", (event) => {
  if (last === null) return;
  const point = padPoint(event);
  stroke(last, point);
  last = point;
});
for (const type of ["pointerup", "pointercancel"]) {
  pad.addEventListener(type, () => { last = null; });
}

function showError(message) {
  $("error").textContent = message;
  $("error").hidden = !message;
}

function choices() {
  return new URLSearchParams({
    pair: $("pair").value, condition: $("condition").value, refine: $("refine").value,
    sync: $("sync").checked ? "1" : "0", video: $("video").checked ? "1" : "0",
  });
}

async function answer(response) {
  try {
    return await response.json();
  } catch {
    return { error: `the server answered ${response.status} ${response.statusText}` };
  }
}

async function submit(body, title) {
  showError("");
  let response;
  try {
    response = await fetch(`/api/sketch?${choices()}`, {
      method: "POST", headers: { "Content-Type": "application/octet-stream" }, body,
    });
  } catch (error) {
    showError(`the server cannot be reached: ${error.message}`);
    return;
  }
  const job = await answer(response);
  if (!response.ok) {
    showError(job.error || `the server answered ${response.status}`);
    return;
  }
  follow(job, card(title, job));
}

function card(title, job) {
  const node = $("job-template").content.firstElementChild.cloneNode(true);
  const asked = job.request;
  node.querySelector(".title").textContent =
    `${title}: ${asked.pair} (${armOf(asked.pair)}), ${asked.condition}, ${asked.sync ? "sync" : "no sync"}, ` +
    `refinement ${asked.refine}`;
  node.dataset.states = "";
  node.dataset.ahead = job.ahead;
  $("jobs").prepend(node);
  return node;
}

function statusLine(job) {
  if (job.state === "queued") return `waiting: ${job.ahead} sketch${job.ahead === 1 ? "" : "es"} ahead`;
  if (job.state === "running" && !job.compiled) {
    return "compiling this pair and refinement for their first sketch (seconds, tens with refinement)…";
  }
  if (job.state === "running") return "sketching in native MuJoCo physics…";
  if (job.state === "failed") return `failed: ${job.error}`;
  return `sketched in ${job.result.seconds.toFixed(2)} s`;
}

function showResult(node, result) {
  node.querySelector(".frames").src = result.frames;
  const table = node.querySelector(".metrics");
  for (const [label, value] of result.metrics) {
    const row = table.insertRow();
    row.insertCell().textContent = label;
    row.insertCell().textContent = value === null ? "–" :
      Number.isInteger(value) ? String(value) : value.toFixed(3);
  }
  const files = node.querySelector(".files");
  const links = result.refused.length ? [] : result.files;
  for (const file of [...links, result.metrics_file]) {
    const link = document.createElement("a");
    link.href = file.url;
    link.download = file.filename;
    link.textContent = file.filename;
    files.append(link);
  }
  if (result.refused.length) {
    const refused = document.createElement("span");
    refused.className = "refused";
    refused.textContent = `no robot files: unsafe, nothing written: ${result.refused.join("; ")}`;
    files.append(refused);
  }
  node.querySelector(".result").hidden = false;
}

function showVideo(node, video) {
  const arm = node.querySelector(".arm");
  if (video.state === "done" && !arm.querySelector("img")) {
    const image = document.createElement("img");
    image.alt = "the arm drawing the sketch";
    image.src = video.url;
    arm.replaceChildren(image);
  } else if (video.state === "queued" || video.state === "rendering") {
    arm.textContent = "rendering the arm's video…";
  } else if (video.state === "failed") {
    arm.textContent = `no video: ${video.error}`;
  }
}

const sleep = (ms) => new Promise((resolve) => setTimeout(resolve, ms));

async function follow(job, node) {
  for (;;) {
    const seen = node.dataset.states.split(" ").filter(Boolean);
    if (seen.at(-1) !== job.state) node.dataset.states = [...seen, job.state].join(" ");
    node.dataset.state = job.state;
    node.querySelector(".status").textContent = statusLine(job);
    if (job.state === "done" && node.querySelector(".result").hidden) showResult(node, job.result);
    showVideo(node, job.video);
    const videoPending = job.video.state === "queued" || job.video.state === "rendering";
    if (job.state === "failed" || (job.state === "done" && !videoPending)) return;
    await sleep(POLL_MS);
    try {
      const response = await fetch(`/api/jobs/${job.id}`);
      const next = await answer(response);
      if (!response.ok) throw new Error(next.error);
      job = next;
    } catch (error) {
      node.querySelector(".status").textContent = `lost track of it: ${error.message}`;
      return;
    }
  }
}

function fill(select, values, chosen) {
  for (const value of values) select.add(new Option(String(value), String(value)));
  select.value = String(chosen);
}

async function start() {
  clearPad();
  $("clear").addEventListener("click", clearPad);
  $("draw").addEventListener("click", () => pad.toBlob((blob) => submit(blob, "drawing"), "image/png"));
  $("upload").addEventListener("change", () => {
    const file = $("upload").files[0];
    if (file) submit(file, file.name);
    $("upload").value = "";
  });
  const response = await fetch("/api/options");
  const options = await answer(response);
  if (!response.ok) {
    showError(options.error);
    return;
  }
  arms = options.arms;
  fill($("pair"), options.pairs, options.pairs[0]);
  showArm();
  $("pair").addEventListener("change", showArm);
  fill($("condition"), options.conditions, "sim");
  fill($("refine"), options.refine_steps, options.refine_steps[0]);
  if (!options.video) {
    $("video").checked = false;
    $("video").disabled = true;
  }
  const limits = options.limits;
  $("limits").textContent =
    `Uploads up to ${(limits.upload_bytes / 2 ** 20).toFixed(0)} MiB and ` +
    `${(limits.upload_pixels / 1e6).toFixed(1)} million pixels; ` +
    `up to ${limits.per_session} sketches waiting a page. A refinement compiles on first use.`;
  document.body.dataset.ready = "1";
}

start();
