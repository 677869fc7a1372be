// The annotation page: clicks in, geometry from the server, init.toml out.
// Image coordinates follow OpenCV: pixel centres at integers, so canvas position c (pixels,
// pixel i spanning [i, i+1)) is image coordinate c - 0.5.
"use strict";

const token = new URLSearchParams(location.search).get("token") || "";
const LEG_COLOURS = ["#e64545", "#fa8c28", "#fadc28", "#78e678", "#28a0fa", "#a050fa",
                     "#fa3cc8", "#e6e6e6"];
const REF_COLOUR = "#00e5ff";

const state = {
  cameras: [], targets: [], clicks: {}, active: 0, zoom: 1,
  solved: {reprojection: {}, errors: {}, epipolar: {}}, seq: 0, images: {},
};

function colourOf(target) {
  return target.leg < 0 ? REF_COLOUR : LEG_COLOURS[target.leg % LEG_COLOURS.length];
}

async function post(path, body) {
  const r = await fetch(path, {method: "POST", headers: {"Content-Type": "application/json",
                               "X-Token": token}, body: JSON.stringify(body)});
  const data = await r.json();
  if (!r.ok) throw new Error(data.error || r.statusText);
  return data;
}

function setStatus(text, kind) {
  const el = document.getElementById("status");
  el.textContent = text;
  el.className = kind || "";
}

function activeTarget() { return state.targets[state.active]; }

function viewsOf(tid) {
  return state.cameras.filter(c => state.clicks[c.name][tid]).length;
}

function renderTargets() {
  const ul = document.getElementById("targets");
  ul.innerHTML = "";
  state.targets.forEach((t, k) => {
    const li = document.createElement("li");
    const n = viewsOf(t.id);
    li.className = (k === state.active ? "active " : "") + (n >= 2 ? "done" : n === 1 ? "one" : "");
    li.dataset.target = t.id;
    li.innerHTML = `<span style="color:${colourOf(t)}">&#9679;</span> <span>${t.label}</span>` +
                   `<span class="n">${n}/${state.cameras.length}</span>`;
    li.onclick = () => select(k);
    ul.appendChild(li);
  });
}

function select(k) {
  state.active = Math.max(0, Math.min(state.targets.length - 1, k));
  renderTargets();
  const li = document.querySelector("#targets li.active");
  if (li) li.scrollIntoView({block: "nearest"});
  solve();
}

function canvasPos(cam, xy) {  // image px -> canvas css px
  return [(xy[0] + 0.5) * state.zoom, (xy[1] + 0.5) * state.zoom];
}

function drawView(cam) {
  const canvas = document.getElementById("canvas-" + cam.name);
  const ctx = canvas.getContext("2d");
  const z = state.zoom;
  ctx.setTransform(1, 0, 0, 1, 0, 0);
  ctx.imageSmoothingEnabled = false;
  const img = state.images[cam.name];
  if (img && img.complete) ctx.drawImage(img, 0, 0, cam.width * z, cam.height * z);
  const act = activeTarget();
  // epipolar curves of the active target
  ctx.lineWidth = 1;
  ctx.strokeStyle = "rgba(255, 230, 0, 0.85)";
  for (const curve of (state.solved.epipolar[cam.name] || [])) {
    ctx.beginPath();
    curve.points.forEach((p, i) => {
      const [x, y] = canvasPos(cam, p);
      i ? ctx.lineTo(x, y) : ctx.moveTo(x, y);
    });
    ctx.stroke();
  }
  const reproj = state.solved.reprojection[cam.name] || {};
  const errors = state.solved.errors[cam.name] || {};
  for (const t of state.targets) {
    const click = state.clicks[cam.name][t.id];
    const rp = reproj[t.id];
    const colour = colourOf(t);
    if (rp) {
      const [x, y] = canvasPos(cam, rp);
      ctx.strokeStyle = colour;
      ctx.beginPath();
      ctx.arc(x, y, 5, 0, 2 * Math.PI);
      ctx.stroke();
      if (click && errors[t.id] > 2.0) {
        const [cx, cy] = canvasPos(cam, click);
        ctx.strokeStyle = "#ff3030";
        ctx.beginPath(); ctx.moveTo(cx, cy); ctx.lineTo(x, y); ctx.stroke();
      }
    }
    if (click) {
      const [x, y] = canvasPos(cam, click);
      const big = t === act;
      ctx.strokeStyle = big ? "#ffffff" : colour;
      ctx.lineWidth = big ? 2 : 1;
      const r = big ? 7 : 3;
      ctx.beginPath();
      ctx.moveTo(x - r, y); ctx.lineTo(x + r, y); ctx.moveTo(x, y - r); ctx.lineTo(x, y + r);
      ctx.stroke();
      ctx.lineWidth = 1;
    }
  }
  // the legs as chains, so a skipped or swapped joint is visible
  for (let leg = 0; leg < state.legs.length; leg++) {
    const chain = state.targets.filter(t => t.leg === leg)
      .map(t => state.clicks[cam.name][t.id]).filter(Boolean);
    if (chain.length < 2) continue;
    ctx.strokeStyle = LEG_COLOURS[leg % LEG_COLOURS.length];
    ctx.globalAlpha = 0.6;
    ctx.beginPath();
    chain.forEach((p, i) => { const [x, y] = canvasPos(cam, p); i ? ctx.lineTo(x, y) : ctx.moveTo(x, y); });
    ctx.stroke();
    ctx.globalAlpha = 1;
  }
  const title = document.getElementById("title-" + cam.name);
  const e = errors[act.id];
  title.textContent = `${cam.name} — ${act.label}` + (e !== undefined ? ` (${e.toFixed(2)} px)` : "");
}

function drawAll() { state.cameras.forEach(drawView); }

async function solve(changedCam) {
  const seq = ++state.seq;
  if (changedCam) drawView(changedCam); else drawAll();
  try {
    const result = await post("/api/solve", {clicks: state.clicks, active: activeTarget().id, seq});
    if (result.seq !== state.seq) return;  // a newer request is on its way
    state.solved = result;
    drawAll();
    document.body.dataset.solved = String(seq);
  } catch (err) {
    setStatus("geometry: " + err.message, "error");
  }
}

let lastPointer = null;  // pointer events carry sub-pixel positions, click events do not

function onClick(cam, event) {
  const canvas = event.currentTarget;
  const rect = canvas.getBoundingClientRect();
  const p = lastPointer && lastPointer.target === canvas ? lastPointer : event;
  const x = (p.clientX - rect.left) / state.zoom - 0.5;
  const y = (p.clientY - rect.top) / state.zoom - 0.5;
  state.clicks[cam.name][activeTarget().id] = [x, y];
  renderTargets();
  solve(cam);
}

function onRightClick(cam, event) {
  event.preventDefault();
  delete state.clicks[cam.name][activeTarget().id];
  renderTargets();
  solve(cam);
}

function buildViews() {
  const views = document.getElementById("views");
  views.innerHTML = "";
  for (const cam of state.cameras) {
    const div = document.createElement("div");
    div.className = "view";
    const h = document.createElement("h3");
    h.id = "title-" + cam.name;
    h.textContent = cam.name;
    const canvas = document.createElement("canvas");
    canvas.id = "canvas-" + cam.name;
    canvas.dataset.camera = cam.name;
    canvas.width = Math.round(cam.width * state.zoom);
    canvas.height = Math.round(cam.height * state.zoom);
    canvas.addEventListener("pointerdown", e => {
      lastPointer = {target: canvas, clientX: e.clientX, clientY: e.clientY};
    });
    canvas.addEventListener("click", e => onClick(cam, e));
    canvas.addEventListener("contextmenu", e => onRightClick(cam, e));
    div.appendChild(h);
    div.appendChild(canvas);
    views.appendChild(div);
  }
  drawAll();
}

async function save(quit) {
  try {
    const r = await post("/api/save", {clicks: state.clicks});
    setStatus("saved " + r.path, "ok");
    document.body.dataset.saved = "yes";
    if (quit) {
      await post("/api/quit", {});
      setStatus("saved " + r.path + "\nThe server has stopped; you can close this tab.", "ok");
    }
  } catch (err) {
    document.body.dataset.saved = "error";
    setStatus(err.message, "error");
  }
}

async function main() {
  const r = await fetch("/api/state");
  const s = await r.json();
  if (!r.ok) { setStatus(s.error, "error"); return; }
  state.cameras = s.cameras;
  state.targets = s.targets;
  state.legs = s.legs;
  state.clicks = s.clicks;
  document.getElementById("title").textContent = `${s.session} — frame ${s.frame}`;
  await Promise.all(state.cameras.map(cam => new Promise(resolve => {
    const img = new Image();
    img.onload = resolve;
    img.onerror = resolve;
    img.src = "/frame/" + encodeURIComponent(cam.name) + ".png";
    state.images[cam.name] = img;
  })));
  buildViews();
  renderTargets();
  document.getElementById("prev").onclick = () => select(state.active - 1);
  document.getElementById("next").onclick = () => select(state.active + 1);
  document.getElementById("clear").onclick = () => {
    state.cameras.forEach(c => delete state.clicks[c.name][activeTarget().id]);
    renderTargets();
    solve();
  };
  document.getElementById("zoom").onchange = e => {
    state.zoom = parseFloat(e.target.value);
    buildViews();
  };
  document.getElementById("save").onclick = () => save(false);
  document.getElementById("quit").onclick = () => save(true);
  document.addEventListener("keydown", e => {
    if (e.target.tagName === "SELECT") return;
    if (e.key === "n" || e.key === "Enter") select(state.active + 1);
    else if (e.key === "p") select(state.active - 1);
  });
  await solve();
  document.body.dataset.ready = "yes";
}

main();
