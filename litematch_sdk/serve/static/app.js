// The page's only script: pick or drop two images, POST them to /v1/disparity, show the result.
"use strict";

const $ = (id) => document.getElementById(id);

function headers() {
  const key = $("api-key").value.trim();
  return key ? { Authorization: `Bearer ${key}` } : {};
}

function setStatus(text, isError = false) {
  $("status").textContent = text;
  $("status").className = isError ? "error" : "";
}

async function errorText(resp) {
  try {
    const body = await resp.json();
    return `${resp.status} ${body.error.code}: ${body.error.message}`;
  } catch (e) {
    return `${resp.status} ${resp.statusText}`;
  }
}

async function loadModels() {
  const resp = await fetch("/v1/models", { headers: headers() });
  if (!resp.ok) { setStatus(await errorText(resp), true); return; }
  const body = await resp.json();
  const select = $("model");
  select.replaceChildren(...body.models.map((m) => {
    const opt = document.createElement("option");
    opt.value = m.name;
    opt.textContent = `${m.name} (${m.variant}, ${m.backend}${m.random_init ? ", untrained" : ""})`;
    return opt;
  }));
  $("untrained").hidden = !body.models.some((m) => m.random_init);
}

function preview(side) {
  const file = $(side).files[0];
  if (file) $(`preview-${side}`).src = URL.createObjectURL(file);
}

function wireDrop(side) {
  const zone = $(`drop-${side}`);
  zone.addEventListener("dragover", (e) => { e.preventDefault(); zone.classList.add("over"); });
  zone.addEventListener("dragleave", () => zone.classList.remove("over"));
  zone.addEventListener("drop", (e) => {
    e.preventDefault();
    zone.classList.remove("over");
    if (e.dataTransfer.files.length) { $(side).files = e.dataTransfer.files; preview(side); }
  });
  $(side).addEventListener("change", () => preview(side));
}

function fact(name, value) {
  const dt = document.createElement("dt"); dt.textContent = name;
  const dd = document.createElement("dd"); dd.textContent = value;
  return [dt, dd];
}

function show(r, wallMs) {
  $("disparity").src = `data:image/png;base64,${r.disparity_png}`;
  $("confidence").src = `data:image/png;base64,${r.confidence_png}`;
  $("range").textContent = `${r.range.vmin.toFixed(1)} – ${r.range.vmax.toFixed(1)} px (${r.range.cmap})`;
  $("conf-mean").textContent = r.confidence_mean.toFixed(3);
  $("facts").replaceChildren(
    ...fact("model", `${r.model} (${r.variant}${r.iters ? `, ${r.iters} iterations` : ""})`),
    ...fact("backend", `${r.backend} on ${r.device}`),
    ...fact("size", `${r.width}×${r.height} (network ${r.network_size[1]}×${r.network_size[0]})`),
    ...fact("latency", `model ${r.latency_ms.model.toFixed(0)} ms, total ${r.latency_ms.total.toFixed(0)} ms, ` +
                       `round trip ${wallMs.toFixed(0)} ms`),
    ...fact("valid pixels", `${(100 * r.valid_share).toFixed(1)} %`),
    ...fact("weights", r.random_init ? "UNTRAINED random" : (r.weights_sha256 || "").slice(0, 16)),
  );
  $("untrained").hidden = !r.random_init;
  $("result").hidden = false;
}

async function run(event) {
  event.preventDefault();
  const data = new FormData();
  data.append("left", $("left").files[0]);
  data.append("right", $("right").files[0]);
  data.append("model", $("model").value);
  if ($("max_side").value) data.append("max_side", $("max_side").value);
  for (const [k, v] of [["output", "json"], ["colorbar", "true"], ["confidence", "true"]]) data.append(k, v);
  $("run").disabled = true;
  setStatus("computing…");
  const t0 = performance.now();
  try {
    const resp = await fetch("/v1/disparity", { method: "POST", body: data, headers: headers() });
    if (!resp.ok) { setStatus(await errorText(resp), true); return; }
    show(await resp.json(), performance.now() - t0);
    setStatus("done");
  } catch (e) {
    setStatus(`request failed: ${e}`, true);
  } finally {
    $("run").disabled = false;
  }
}

wireDrop("left");
wireDrop("right");
$("form").addEventListener("submit", run);
$("api-key").addEventListener("change", loadModels);
loadModels();
