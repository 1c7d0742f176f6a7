// clsway edit: the plan view and the forms of a scene's wind paths. The curves drawn are the
// server's own (clsway.path.WindPath tables, /api/evaluate): this page never evaluates a spline.
"use strict";

const TOKEN = new URLSearchParams(location.search).get("token") || "";
// The form shows every key of the server's reference (the loader's own declarations) but these,
// which the page edits with their own widgets: the plan view, the curve file's banner, the table.
const OWN_WIDGETS = new Set(["points", "curve", "prim", "stages"]);
const PICK_PX = 9;        // how near (px) a click must be to a point or the curve
const NEW_POINT_Y = 6.0;  // m: a new path's height (the shipped scenes' wind roads)

const state = {
  scene: null, winds: [], plan: [], digest: "", selected: 0, point: -1,
  undo: [], redo: [], error: null, sway: null, view: { cx: 0, cz: 0, scale: 6 },
};
window.editor = state;  // for the browser tests: toScreen, the winds, the plan

async function api(path, body) {
  const init = { headers: { "X-Clsway-Token": TOKEN } };
  if (body !== undefined) {
    init.method = "POST";
    init.headers["Content-Type"] = "application/json";
    init.body = JSON.stringify(body);
  }
  const response = await fetch(path, init);
  const data = await response.json();
  data.httpStatus = response.status;
  return data;
}

function $(id) { return document.getElementById(id); }
function setStatus(text) { $("status").textContent = text; }
function clone(x) { return JSON.parse(JSON.stringify(x)); }

// ---- edits, undo and the server's verdict ----------------------------------------------------
function edit(change) {
  state.undo.push(clone(state.winds));
  state.redo = [];
  change(state.winds);
  changed();
}

function changed() {
  renderForm();
  draw();
  scheduleEvaluate();
  $("undo").disabled = !state.undo.length;
  $("redo").disabled = !state.redo.length;
}

let evaluateTimer = null, evaluateSerial = 0;
function scheduleEvaluate() {
  clearTimeout(evaluateTimer);
  evaluateTimer = setTimeout(evaluate, 120);
}

async function evaluate() {
  const serial = ++evaluateSerial;
  const result = await api("/api/evaluate", { winds: state.winds });
  if (serial !== evaluateSerial) return;  // a newer edit is on its way
  if (result.ok) {
    state.plan = result.plan;
    state.error = null;
  } else {
    state.error = { message: result.error, field: result.field };
  }
  state.evaluated = serial;
  renderForm();
  draw();
}

function undo() {
  if (!state.undo.length) return;
  state.redo.push(clone(state.winds));
  state.winds = state.undo.pop();
  state.point = -1;
  state.selected = Math.min(state.selected, Math.max(state.winds.length - 1, 0));
  changed();
}

function redo() {
  if (!state.redo.length) return;
  state.undo.push(clone(state.winds));
  state.winds = state.redo.pop();
  changed();
}

async function save() {
  setStatus("saving...");
  const result = await api("/api/save", { winds: state.winds, digest: state.digest });
  if (result.ok) {
    state.digest = result.digest;
    state.error = null;
    setStatus("saved " + state.scene.file);
  } else {
    state.error = { message: result.error, field: result.field };
    setStatus(result.stale ? "not saved: the file changed on disk" : "not saved");
  }
  renderForm();
}

// ---- the plan view ---------------------------------------------------------------------------
const plan = $("plan"), profile = $("profile");

function toScreen(x, z) {
  const v = state.view, r = plan.getBoundingClientRect();
  return [r.width / 2 + (x - v.cx) * v.scale, r.height / 2 + (z - v.cz) * v.scale];
}
function toWorld(px, py) {
  const v = state.view, r = plan.getBoundingClientRect();
  return [v.cx + (px - r.width / 2) / v.scale, v.cz + (py - r.height / 2) / v.scale];
}
state.toScreen = toScreen;
state.toWorld = toWorld;

function fit() {
  const pts = [];
  for (const t of state.scene.forest.trees) pts.push([t.x, t.z]);
  for (const w of state.winds) for (const p of w.points) pts.push([p[0], p[2]]);
  const [aw, ad] = state.scene.forest.area;
  if (aw > 0) pts.push([-aw / 2, -ad / 2], [aw / 2, ad / 2]);
  if (!pts.length) return;
  const xs = pts.map(p => p[0]), zs = pts.map(p => p[1]);
  const r = plan.getBoundingClientRect();
  const w = Math.max(...xs) - Math.min(...xs) + 10, d = Math.max(...zs) - Math.min(...zs) + 10;
  state.view = { cx: (Math.max(...xs) + Math.min(...xs)) / 2, cz: (Math.max(...zs) + Math.min(...zs)) / 2,
                 scale: Math.min(r.width / w, r.height / d) };
}

function resize(canvas) {
  const r = canvas.getBoundingClientRect(), k = window.devicePixelRatio || 1;
  canvas.width = Math.round(r.width * k);
  canvas.height = Math.round(r.height * k);
  const g = canvas.getContext("2d");
  g.setTransform(k, 0, 0, k, 0, 0);
  return g;
}

function swayColour(cm) {
  const t = Math.max(0, Math.min(1, cm / 15));  // 0 .. 15 cm RMS: green to red
  return `rgba(${Math.round(60 + 195 * t)}, ${Math.round(160 - 100 * t)}, 60, 0.75)`;
}

function draw() {
  if (!state.scene) return;
  const g = resize(plan), r = plan.getBoundingClientRect();
  g.clearRect(0, 0, r.width, r.height);
  // grid: 1 m lines when zoomed in, 5 m and 10 m always
  const [x0, z0] = toWorld(0, 0), [x1, z1] = toWorld(r.width, r.height);
  for (const step of state.view.scale > 8 ? [1, 5, 10] : [5, 10]) {
    g.strokeStyle = step === 10 ? "#d6d6cc" : "#ebebe4";
    g.beginPath();
    for (let x = Math.ceil(x0 / step) * step; x <= x1; x += step) { const [sx] = toScreen(x, 0); g.moveTo(sx, 0); g.lineTo(sx, r.height); }
    for (let z = Math.ceil(z0 / step) * step; z <= z1; z += step) { const [, sz] = toScreen(0, z); g.moveTo(0, sz); g.lineTo(r.width, sz); }
    g.stroke();
  }
  g.fillStyle = "#888"; g.font = "11px system-ui";
  g.fillText("x →, z ↓ (m); 10 m grid", 6, r.height - 6);
  const [aw, ad] = state.scene.forest.area;
  if (aw > 0) {
    const [ax, az] = toScreen(-aw / 2, -ad / 2);
    g.strokeStyle = "#9a9"; g.setLineDash([2, 4]); g.strokeRect(ax, az, aw * state.view.scale, ad * state.view.scale); g.setLineDash([]);
  }
  const current = state.plan[state.selected] || { reached: [], inside: [] };
  const reached = new Set(current.reached), inside = new Set(current.inside);
  const sway = state.sway ? new Map(state.sway.map(t => [t.index, t.sway_cm])) : null;
  for (const t of state.scene.forest.trees) {
    g.beginPath();
    t.outline.forEach(([x, z], k) => { const [sx, sz] = toScreen(x, z); k ? g.lineTo(sx, sz) : g.moveTo(sx, sz); });
    g.closePath();
    g.fillStyle = sway && sway.has(t.index) ? swayColour(sway.get(t.index)) : reached.has(t.index) ? "rgba(240,150,40,0.55)" : "rgba(80,140,70,0.35)";
    g.fill();
    g.strokeStyle = inside.has(t.index) ? "#3d6b35" : "#9bb59a";
    g.stroke();
    const [sx, sz] = toScreen(t.x, t.z);
    g.fillStyle = "#5a3b22";
    g.beginPath(); g.arc(sx, sz, Math.max(2, t.trunk * state.view.scale), 0, 2 * Math.PI); g.fill();
  }
  for (const cam of state.scene.forest.camera) {
    const [px, pz] = toScreen(cam.position[0], cam.position[2]);
    g.strokeStyle = "rgba(40,60,160,0.6)"; g.beginPath();
    for (const e of cam.edges) { const [ex, ez] = toScreen(e[0], e[1]); g.moveTo(px, pz); g.lineTo(ex, ez); }
    g.stroke();
    g.fillStyle = "#283ca0"; g.fillRect(px - 3, pz - 3, 6, 6);
  }
  state.plan.forEach((p, w) => drawPath(g, p, w === state.selected));
  state.winds.forEach((wind, w) => {
    wind.points.forEach((pt, k) => {
      const [sx, sz] = toScreen(pt[0], pt[2]);
      g.fillStyle = w === state.selected ? (k === state.point ? "#d00" : "#1f4fa8") : "#8aa";
      g.beginPath(); g.arc(sx, sz, w === state.selected && k === state.point ? 6 : 4.5, 0, 2 * Math.PI); g.fill();
    });
  });
  drawParticles(g);
  drawProfile();
}

function drawPath(g, p, selected) {
  const c = p.curve, rad = p.radius;
  if (c.length < 2) return;
  // the road: the stream's width either side of the curve
  g.fillStyle = selected ? "rgba(90,160,230,0.18)" : "rgba(90,160,230,0.08)";
  const left = [], right = [];
  for (let k = 0; k < c.length; k += 4) {
    const a = c[Math.max(k - 1, 0)], b = c[Math.min(k + 1, c.length - 1)];
    let tx = b[0] - a[0], tz = b[2] - a[2];
    const n = Math.hypot(tx, tz) || 1; tx /= n; tz /= n;
    left.push(toScreen(c[k][0] - tz * rad[k], c[k][2] + tx * rad[k]));
    right.push(toScreen(c[k][0] + tz * rad[k], c[k][2] - tx * rad[k]));
  }
  g.beginPath();
  left.forEach(([x, z], k) => k ? g.lineTo(x, z) : g.moveTo(x, z));
  right.reverse().forEach(([x, z]) => g.lineTo(x, z));
  g.closePath(); g.fill();
  g.strokeStyle = selected ? "#1f6fc8" : "#7aa9d6"; g.lineWidth = selected ? 2 : 1.2;
  g.beginPath();
  c.forEach((q, k) => { const [x, z] = toScreen(q[0], q[2]); k ? g.lineTo(x, z) : g.moveTo(x, z); });
  g.stroke(); g.lineWidth = 1;
  // the wind's direction: arrows along the curve
  for (let k = 40; k < c.length; k += 80) {
    const [x, z] = toScreen(c[k][0], c[k][2]), [bx, bz] = toScreen(c[k - 4][0], c[k - 4][2]);
    const a = Math.atan2(z - bz, x - bx);
    g.beginPath(); g.moveTo(x, z);
    g.lineTo(x - 9 * Math.cos(a - 0.4), z - 9 * Math.sin(a - 0.4)); g.lineTo(x - 9 * Math.cos(a + 0.4), z - 9 * Math.sin(a + 0.4));
    g.closePath(); g.fillStyle = g.strokeStyle; g.fill();
  }
  if (selected) {
    const [lx, lz] = toScreen(p.space.lo[0], p.space.lo[2]), [hx, hz] = toScreen(p.space.hi[0], p.space.hi[2]);
    g.setLineDash([6, 4]); g.strokeStyle = "#c07020"; g.strokeRect(lx, lz, hx - lx, hz - lz); g.setLineDash([]);
  }
}

// the instant preview: particles streaming along the curve at the wind's speed
const particles = [];
let lastTime = performance.now();
function drawParticles(g) {
  if (!$("particles").checked) return;
  const p = state.plan[state.selected], wind = state.winds[state.selected];
  if (!p || !wind || p.curve.length < 2) return;
  g.fillStyle = "rgba(20,90,200,0.7)";
  for (const q of particles) {
    if (!(q.s >= 0)) continue;  // a speed the loader refuses (negative, not a number) moves nothing
    const k = Math.min(Math.floor(q.s / p.spacing), p.curve.length - 1);
    const a = p.curve[Math.max(k - 1, 0)], b = p.curve[Math.min(k + 1, p.curve.length - 1)];
    let tx = b[0] - a[0], tz = b[2] - a[2];
    const n = Math.hypot(tx, tz) || 1; tx /= n; tz /= n;
    const off = q.u * p.radius[k];
    const [x, z] = toScreen(p.curve[k][0] - tz * off, p.curve[k][2] + tx * off);
    g.fillRect(x - 1, z - 1, 2, 2);
  }
}
function animate(now) {
  const dt = Math.min((now - lastTime) / 1000, 0.1);
  lastTime = now;
  const p = state.plan[state.selected], wind = state.winds[state.selected];
  if (p && wind && $("particles").checked && wind.speed > 0) {
    for (let k = 0; k < 2; ++k) particles.push({ s: 0, u: 2 * Math.random() - 1, v: wind.speed + Math.random() * wind.speed_jitter });
    for (const q of particles) q.s += q.v * dt;
    while (particles.length && (particles[0].s > p.length || particles.length > 4000)) particles.shift();
    draw();
  }
  requestAnimationFrame(animate);
}

function drawProfile() {
  const g = resize(profile), r = profile.getBoundingClientRect();
  g.clearRect(0, 0, r.width, r.height);
  const p = state.plan[state.selected];
  if (!p) return;
  const top = Math.max(20, ...p.crowns.map(c => c.top), ...p.curve.map(q => q[1] + 2));
  const sx = s => 30 + (s / Math.max(p.length, 1)) * (r.width - 40), sy = y => r.height - 14 - (y / top) * (r.height - 24);
  g.fillStyle = "rgba(80,140,70,0.45)";
  for (const c of p.crowns) g.fillRect(sx(c.arc) - 3, sy(c.top), 6, sy(c.bottom) - sy(c.top));
  g.strokeStyle = "#1f6fc8"; g.lineWidth = 2; g.beginPath();
  p.curve.forEach((q, k) => { const x = sx(k * p.spacing), y = sy(q[1]); k ? g.lineTo(x, y) : g.moveTo(x, y); });
  g.stroke(); g.lineWidth = 1;
  g.fillStyle = "#666"; g.font = "11px system-ui";
  g.fillText(`height (m, 0-${Math.round(top)}) along the path (0-${p.length.toFixed(1)} m); bars: crowns near it`, 34, 12);
}

// ---- pointer: add, drag, insert, select; pan and zoom ----------------------------------------
let drag = null;
function isLocked() {
  const wind = state.winds[state.selected];
  if (wind && wind.curve) { setStatus("this path comes from a curve file: bake it into the scene to edit its points"); return true; }
  return false;
}
function pickPoint(px, py) {
  const wind = state.winds[state.selected];
  if (!wind || wind.curve) return -1;
  let best = -1, bestD = PICK_PX;
  wind.points.forEach((pt, k) => {
    const [sx, sz] = toScreen(pt[0], pt[2]);
    const d = Math.hypot(sx - px, sz - py);
    if (d < bestD) { best = k; bestD = d; }
  });
  return best;
}
function pickCurve(px, py) {
  // the curve sample nearest the pointer; its control-point interval from the samples' arc
  const p = state.plan[state.selected], wind = state.winds[state.selected];
  if (!p || !wind) return null;
  let best = -1, bestD = PICK_PX;
  p.curve.forEach((q, k) => { const [sx, sz] = toScreen(q[0], q[2]); const d = Math.hypot(sx - px, sz - py); if (d < bestD) { best = k; bestD = d; } });
  if (best < 0) return null;
  const nearestSample = pt => { let b = 0, bd = Infinity; p.curve.forEach((q, k) => { const d = Math.hypot(q[0] - pt[0], q[2] - pt[2], q[1] - pt[1]); if (d < bd) { bd = d; b = k; } }); return b; };
  const at = wind.points.map(nearestSample);
  let index = wind.points.length;
  for (let k = 1; k < at.length; ++k) if (best <= at[k]) { index = k; break; }
  return { index, point: p.curve[best] };
}
plan.addEventListener("pointerdown", ev => {
  plan.focus();
  const r = plan.getBoundingClientRect(), px = ev.clientX - r.left, py = ev.clientY - r.top;
  const k = pickPoint(px, py);
  plan.setPointerCapture(ev.pointerId);
  if (k >= 0) {
    state.point = k;
    drag = { kind: "point", moved: false, before: clone(state.winds) };
  } else {
    drag = { kind: "pan", x: px, y: py, moved: false, view: { ...state.view } };
  }
  draw();
});
plan.addEventListener("pointermove", ev => {
  if (!drag) return;
  const r = plan.getBoundingClientRect(), px = ev.clientX - r.left, py = ev.clientY - r.top;
  if (drag.kind === "point") {
    const [x, z] = toWorld(px, py);
    const pt = state.winds[state.selected].points[state.point];
    pt[0] = Math.round(x * 1000) / 1000; pt[2] = Math.round(z * 1000) / 1000;
    drag.moved = true;
    draw();
    scheduleEvaluate();
  } else if (Math.hypot(px - drag.x, py - drag.y) > 3) {
    drag.moved = true;
    state.view.cx = drag.view.cx - (px - drag.x) / state.view.scale;
    state.view.cz = drag.view.cz - (py - drag.y) / state.view.scale;
    draw();
  }
});
plan.addEventListener("pointerup", ev => {
  const r = plan.getBoundingClientRect(), px = ev.clientX - r.left, py = ev.clientY - r.top;
  const d = drag;
  drag = null;
  if (!d) return;
  if (d.kind === "point") {
    if (d.moved) { state.undo.push(d.before); state.redo = []; changed(); }
    return;
  }
  if (d.moved) return;
  if (state.winds.length && isLocked()) return;
  const hit = pickCurve(px, py);
  const [x, z] = toWorld(px, py);
  if (!state.winds.length) { addPath([x, NEW_POINT_Y, z]); return; }
  edit(winds => {
    const wind = winds[state.selected];
    if (hit) {
      wind.points.splice(hit.index, 0, [Math.round(hit.point[0] * 1000) / 1000, hit.point[1], Math.round(hit.point[2] * 1000) / 1000]);
      state.point = hit.index;
    } else {
      const last = wind.points[wind.points.length - 1];
      wind.points.push([Math.round(x * 1000) / 1000, last ? last[1] : NEW_POINT_Y, Math.round(z * 1000) / 1000]);
      state.point = wind.points.length - 1;
    }
  });
});
plan.addEventListener("wheel", ev => {
  ev.preventDefault();
  const r = plan.getBoundingClientRect(), px = ev.clientX - r.left, py = ev.clientY - r.top;
  const [x, z] = toWorld(px, py);
  state.view.scale *= Math.exp(-ev.deltaY * 0.0015);
  const [nx, nz] = toWorld(px, py);
  state.view.cx += x - nx; state.view.cz += z - nz;
  draw();
}, { passive: false });
document.addEventListener("keydown", ev => {
  const typing = ev.target.tagName === "INPUT" || ev.target.tagName === "SELECT";
  if ((ev.ctrlKey || ev.metaKey) && ev.key.toLowerCase() === "z" && !typing) { ev.preventDefault(); ev.shiftKey ? redo() : undo(); }
  else if ((ev.ctrlKey || ev.metaKey) && ev.key.toLowerCase() === "y" && !typing) { ev.preventDefault(); redo(); }
  else if ((ev.ctrlKey || ev.metaKey) && ev.key.toLowerCase() === "s") { ev.preventDefault(); save(); }
  else if ((ev.key === "Delete" || ev.key === "Backspace") && !typing && state.point >= 0) { ev.preventDefault(); deletePoint(); }
});

function deletePoint() {
  const wind = state.winds[state.selected];
  if (!wind || state.point < 0 || isLocked()) return;
  edit(winds => { winds[state.selected].points.splice(state.point, 1); });
  state.point = -1;
  draw();
}

function defaults(reference) {
  return Object.fromEntries(Object.entries(reference).map(([name, ref]) => [name, clone(ref.default)]));
}

function addPath(first) {
  edit(winds => {
    const template = clone(winds[state.selected] || defaults(state.scene.keys.wind));
    template.points = first ? [first] : [];
    template.curve = ""; template.prim = ""; delete template.source;  // a new table, not a copy of that one
    winds.push(template);
  });
  state.selected = state.winds.length - 1;
  state.point = state.winds[state.selected].points.length - 1;
  changed();
}

// ---- the forms -------------------------------------------------------------------------------
function fieldValue(input, ref) {
  if (ref.type === "boolean") return input.checked;
  if (ref.choices || ref.type === "string") return input.value;
  const text = input.value.trim();
  if (text === "" && ref.optional) return null;  // unset: the key leaves the file, its default applies
  if (ref.type === "array") { try { return JSON.parse(text); } catch { return text; } }
  const number = Number(text);
  return text !== "" && Number.isFinite(number) ? number : text;  // not a number: the loader says so
}

function showValue(input, value, ref) {
  if (ref.type === "boolean") input.checked = value;
  else input.value = value === null ? "" : ref.type === "array" ? JSON.stringify(value) : value;
}

function fieldInput(ref) {
  const input = document.createElement(ref.choices ? "select" : "input");
  if (ref.type === "boolean") input.type = "checkbox";
  if (ref.choices) for (const c of ref.choices) { const o = document.createElement("option"); o.value = c; o.textContent = c; input.appendChild(o); }
  return input;
}

function renderForm() {
  if (!state.scene) return;
  const select = $("path-select");
  select.innerHTML = "";
  state.winds.forEach((w, k) => { const o = document.createElement("option"); o.value = k; o.textContent = `wind[${k}] (${w.points.length} points)`; select.appendChild(o); });
  select.value = state.selected;
  const wind = state.winds[state.selected];
  const locked = $("locked");
  locked.innerHTML = "";
  if (wind && wind.curve) {
    locked.textContent = `Drawn in a DCC: ${wind.curve}${wind.prim ? " " + wind.prim : ""} (${wind.points.length} control points, read by the server). Locked: edit the curve there, or `;
    const bake = document.createElement("button");
    bake.id = "bake"; bake.textContent = "bake it into the scene";
    bake.addEventListener("click", () => edit(winds => { winds[state.selected].curve = ""; winds[state.selected].prim = ""; }));
    locked.appendChild(bake);
  }
  $("fields").innerHTML = ""; $("stages").innerHTML = "";
  const err = state.error, besideItsField = wind ? renderFields(wind, err) : false;
  // a problem of another path, of a key without a form field, or of the whole scene: above the form
  $("error").textContent = err && !besideItsField ? err.message : "";
}

// the form's fields and the stages' table; true where the error was shown beside its field
function renderFields(wind, err) {
  const form = $("fields"), stages = $("stages"), keys = state.scene.keys;
  let beside = false;
  for (const [name, ref] of Object.entries(keys.wind)) {
    if (OWN_WIDGETS.has(name)) continue;
    const div = document.createElement("div");
    div.className = "field";
    const id = `wind-${name}`;
    const input = fieldInput(ref);
    input.id = id; input.name = name;
    showValue(input, wind[name], ref);
    input.addEventListener("change", () => edit(winds => { winds[state.selected][name] = fieldValue(input, ref); }));
    const label = document.createElement("label"); label.htmlFor = id; label.textContent = name;
    const unit = document.createElement("span"); unit.className = "unit"; unit.textContent = ref.unit;
    const doc = document.createElement("span"); doc.className = "doc";
    doc.textContent = ref.doc.length > 150 ? ref.doc.slice(0, 147).replace(/\s+\S*$/, "") + " …" : ref.doc;  // all of it on hover
    doc.title = ref.doc; label.title = ref.doc;
    div.append(label, input, unit);
    if (err && err.field === `wind[${state.selected}].${name}`) {
      div.classList.add("bad");
      const problem = document.createElement("span"); problem.className = "problem"; problem.textContent = err.message;
      problem.setAttribute("data-field", err.field);
      div.append(document.createElement("br"), problem);
      beside = true;
    }
    div.append(doc);
    form.appendChild(div);
  }
  const head = document.createElement("tr");
  head.innerHTML = "<th>stage</th>";
  for (const [name, ref] of Object.entries(keys.stage)) {
    const th = document.createElement("th");
    th.textContent = ref.unit ? `${name} (${ref.unit})` : name; th.title = ref.doc;
    head.appendChild(th);
  }
  stages.appendChild(head);
  wind.stages.forEach((stage, k) => {
    const row = document.createElement("tr");
    row.innerHTML = `<td>${k + 1}</td>`;
    for (const [name, ref] of Object.entries(keys.stage)) {
      const cell = document.createElement("td"), input = fieldInput(ref);
      showValue(input, stage[name], ref); input.name = `stage-${k}-${name}`;
      // a table's cell has no room for the message: it stays above the form, the cell marked
      if (err && err.field === `wind[${state.selected}].stages[${k}].${name}`) { input.style.borderColor = "#b00020"; input.title = err.message; }
      input.addEventListener("change", () => edit(winds => { winds[state.selected].stages[k][name] = fieldValue(input, ref); }));
      cell.appendChild(input); row.appendChild(cell);
    }
    stages.appendChild(row);
  });
  return beside;
}

$("path-select").addEventListener("change", ev => { state.selected = Number(ev.target.value); state.point = -1; renderForm(); draw(); });
$("add-path").addEventListener("click", () => addPath(null));
$("remove-path").addEventListener("click", () => {
  if (!state.winds.length) return;
  edit(winds => winds.splice(state.selected, 1));
  state.selected = Math.max(0, state.selected - 1);
  changed();
});
// a new stage: the default wind's stage of that number (the paper's), its last past them
$("add-stage").addEventListener("click", () => edit(winds => {
  const s = winds[state.selected].stages, paper = state.scene.keys.wind.stages.default;
  s.push(clone(paper[Math.min(s.length, paper.length - 1)]));
}));
$("remove-stage").addEventListener("click", () => edit(winds => { const s = winds[state.selected].stages; if (s.length > 1) s.pop(); }));
$("undo").addEventListener("click", undo);
$("redo").addEventListener("click", redo);
$("save").addEventListener("click", save);
$("particles").addEventListener("change", draw);

// ---- the real preview ------------------------------------------------------------------------
let polling = null;
$("preview").addEventListener("click", async () => {
  const result = await api("/api/preview", { winds: state.winds });
  if (!result.ok) { state.error = { message: result.error, field: result.field }; renderForm(); return; }
  $("cancel").disabled = false;
  $("preview-status").textContent = `simulating ${result.trees.length} trees...`;
  clearInterval(polling);
  polling = setInterval(poll, 500);
});
$("cancel").addEventListener("click", () => api("/api/preview/cancel", {}));
async function poll() {
  const s = await api("/api/preview");
  $("progress").value = s.total ? s.done / s.total : 0;
  if (s.state === "running") { $("preview-status").textContent = `frame ${s.done} of ${s.total}, ${s.seconds} s`; return; }
  clearInterval(polling);
  $("cancel").disabled = true;
  if (s.state === "done") {
    state.sway = s.result.trees;
    const most = Math.max(0, ...s.result.trees.map(t => t.sway_cm));
    $("preview-status").textContent = `done in ${s.result.seconds} s: crowns coloured by sway (up to ${most.toFixed(1)} cm RMS)`;
    draw();
  } else {
    $("preview-status").textContent = s.state === "error" ? s.error : s.state;
  }
}

// ---- start -----------------------------------------------------------------------------------
async function start() {
  const scene = await api("/api/scene");
  if (scene.httpStatus !== 200) { setStatus(scene.error); return; }
  state.scene = scene;
  state.winds = scene.winds;
  state.plan = scene.plan;
  state.digest = scene.digest;
  $("file").textContent = `${scene.file} (${scene.forest.trees.length} trees, ${scene.fidelity} fidelity)`;
  fit();
  changed();
  state.ready = true;
  requestAnimationFrame(animate);
}
window.addEventListener("resize", draw);
start();
