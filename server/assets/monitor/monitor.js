// Locus live monitor: lists the fields (/api/fields, as ListFields; through the proxy
// every instance's), draws the chosen field's map once, then redraws robots and ball
// from its world feed (/api/fields/{id}/feed: Server-Sent Events, each a
// locus.v1.World as JSON).
//
// Drawing is SVG, so what was drawn can be read back: the <svg> carries data-frames
// (worlds drawn so far), data-server-time-us and data-robot-count; each robot is a
// <g class="robot" data-robot-id data-px data-py> around a <circle class="body">; the
// ball's modes are <g class="ball-mode" data-rank data-weight data-px data-py>.
// Pixel (px, py) of field point (x, y): ((x - carpet.x_min)·s, (carpet.y_max - y)·s).
"use strict";

const WIDTH_PX = 900;
const COLORS = {
  0: "#888888", 1: "#5fc8ff", 2: "#ffd400", 3: "#ff5fa8",
  4: "#1e5bff", 5: "#ffffff", 6: "#1faa3a", 7: "#ff8c00",
};
const QUALITY = { 0: ["unknown", "#9e9e9e"], 1: ["poor", "#ff6d00"], 2: ["ok", "#ffd600"], 3: ["good", "#00e676"] };
const TEAM_STROKE = ["#ffffff", "#ff3b3b", "#3b7bff", "#c050ff", "#00d0d0"];

const token = new URLSearchParams(location.search).get("token");
const svg = document.getElementById("field");
const mapLayer = document.getElementById("map-layer");
const worldLayer = document.getElementById("world-layer");
const select = document.getElementById("field-select");
const statusEl = document.getElementById("status");

let view = null; // { s, xMin, yMax }
let source = null;
let frames = 0;
let rateStart = null;
const teams = new Map();

function api(path) {
  return token ? `${path}?token=${encodeURIComponent(token)}` : path;
}

function px(x) { return (x - view.xMin) * view.s; }
function py(y) { return (view.yMax - y) * view.s; }
function m(d) { return d * view.s; }
function f(v) { return Number.isFinite(v) ? v.toFixed(2) : "0"; }
function esc(s) { return String(s).replace(/[&<>"']/g, (c) => `&#${c.charCodeAt(0)};`); }
function vec(v) { return v || { x: 0, y: 0 }; }

function teamStroke(team) {
  if (!team) return TEAM_STROKE[0];
  if (!teams.has(team)) teams.set(team, TEAM_STROKE[1 + (teams.size % (TEAM_STROKE.length - 1))]);
  return teams.get(team);
}

// A 2σ ellipse of covariance (xx, xy, yy), m², centred at field point (x, y).
function ellipse(x, y, c, attrs) {
  if (!c) return "";
  const mean = 0.5 * (c.xx + c.yy);
  const d = Math.sqrt(Math.max(0, 0.25 * (c.xx - c.yy) ** 2 + c.xy * c.xy));
  const l1 = Math.max(0, mean + d), l2 = Math.max(0, mean - d);
  const angle = 0.5 * Math.atan2(2 * c.xy, c.xx - c.yy);
  const rx = Math.min(m(2 * Math.sqrt(l1)), 5000), ry = Math.min(m(2 * Math.sqrt(l2)), 5000);
  const deg = (-angle * 180) / Math.PI; // the y axis points down on screen
  return `<ellipse cx="${f(px(x))}" cy="${f(py(y))}" rx="${f(rx)}" ry="${f(ry)}" transform="rotate(${f(deg)} ${f(px(x))} ${f(py(y))})" ${attrs}/>`;
}

function drawMap(map) {
  const c = map.carpet;
  view = { s: WIDTH_PX / (c.x_max - c.x_min), xMin: c.x_min, yMax: c.y_max };
  const w = WIDTH_PX, h = (c.y_max - c.y_min) * view.s;
  svg.setAttribute("width", w);
  svg.setAttribute("height", f(h));
  svg.setAttribute("viewBox", `0 0 ${w} ${f(h)}`);
  for (const [k, v] of Object.entries({ xMin: c.x_min, xMax: c.x_max, yMin: c.y_min, yMax: c.y_max, scale: view.s })) {
    svg.dataset[k] = v;
  }
  const out = [`<rect class="carpet" x="0" y="0" width="${w}" height="${f(h)}" fill="#1f7a33"/>`];
  const l = map.field_lines;
  if (l) {
    out.push(`<rect class="field-lines" x="${f(px(l.x_min))}" y="${f(py(l.y_max))}" width="${f(m(l.x_max - l.x_min))}" height="${f(m(l.y_max - l.y_min))}" fill="none" stroke="#fff" stroke-width="2"/>`);
    const mid = 0.5 * (l.x_min + l.x_max);
    out.push(`<line class="field-lines" x1="${f(px(mid))}" y1="${f(py(l.y_min))}" x2="${f(px(mid))}" y2="${f(py(l.y_max))}" stroke="#fff" stroke-width="2"/>`);
  }
  const cx = 0.5 * (c.x_min + c.x_max), cy = 0.5 * (c.y_min + c.y_max);
  for (const g of map.goals || []) {
    const a = vec(g.left_post), b = vec(g.right_post);
    // Behind the goal line: away from the carpet's centre.
    const mx = 0.5 * (a.x + b.x) - cx, my = 0.5 * (a.y + b.y) - cy;
    const n = Math.hypot(mx, my) || 1;
    const nx = (mx / n) * g.depth, ny = (my / n) * g.depth;
    const pts = [[a.x, a.y], [b.x, b.y], [b.x + nx, b.y + ny], [a.x + nx, a.y + ny]]
      .map(([x, y]) => `${f(px(x))},${f(py(y))}`).join(" ");
    out.push(`<polygon class="goal" data-goal-id="${esc(g.id)}" points="${pts}" fill="${COLORS[g.color] || "#888"}" fill-opacity="0.85" stroke="#fff"/>`);
  }
  for (const wall of map.walls || []) {
    const a = vec(wall.start), b = vec(wall.end);
    out.push(`<line class="wall" x1="${f(px(a.x))}" y1="${f(py(a.y))}" x2="${f(px(b.x))}" y2="${f(py(b.y))}" stroke="${COLORS[wall.color] || "#fff"}" stroke-width="4"/>`);
  }
  for (const b of map.landmarks || []) {
    const p = vec(b.position), r = Math.max(m(b.radius), 5);
    out.push(`<g class="beacon" data-landmark-id="${esc(b.id)}">` +
      `<circle cx="${f(px(p.x))}" cy="${f(py(p.y))}" r="${f(r * 1.6)}" fill="${COLORS[b.bottom_color] || "#888"}" stroke="#000"/>` +
      `<circle cx="${f(px(p.x))}" cy="${f(py(p.y))}" r="${f(r * 0.9)}" fill="${COLORS[b.top_color] || "#888"}"/>` +
      // The label inside the carpet, so beacons on its edge keep theirs.
      `<text x="${f(px(p.x) + r * 1.8)}" y="${f(py(p.y) < 20 ? py(p.y) + r * 1.8 + 10 : py(p.y) - r * 1.8)}">${esc(b.id)}</text></g>`);
  }
  mapLayer.innerHTML = out.join("");
}

function drawRobot(r, out, rows) {
  const e = r.pose || {};
  const p = e.pose || { x: 0, y: 0, theta: 0 };
  const [qName, qColor] = QUALITY[e.quality] || QUALITY[0];
  for (const part of r.particles || []) {
    const q = part.pose || p;
    out.push(`<circle class="pose-particle" cx="${f(px(q.x))}" cy="${f(py(q.y))}" r="1.2" fill="${qColor}" fill-opacity="0.35"/>`);
  }
  const cos = Math.cos(p.theta), sin = Math.sin(p.theta);
  for (const seg of r.last_border_lines || []) {
    const a = vec(seg.start), b = vec(seg.end);
    const ax = p.x + cos * a.x - sin * a.y, ay = p.y + sin * a.x + cos * a.y;
    const bx = p.x + cos * b.x - sin * b.y, by = p.y + sin * b.x + cos * b.y;
    out.push(`<line class="border-line" data-robot-id="${esc(r.robot_id)}" x1="${f(px(ax))}" y1="${f(py(ay))}" x2="${f(px(bx))}" y2="${f(py(by))}" stroke="#ff00ff" stroke-width="2.5"/>`);
  }
  const c = e.covariance;
  const x0 = px(p.x), y0 = py(p.y), body = Math.max(m(0.1), 6);
  const hx = px(p.x + cos * 0.3), hy = py(p.y + sin * 0.3);
  out.push(`<g class="robot" data-robot-id="${esc(r.robot_id)}" data-px="${f(x0)}" data-py="${f(y0)}" data-theta="${p.theta}" data-quality="${qName}">` +
    (c ? ellipse(p.x, p.y, c, `class="pose-ellipse" fill="${qColor}" fill-opacity="0.15" stroke="${qColor}"`) : "") +
    `<circle class="body" cx="${f(x0)}" cy="${f(y0)}" r="${f(body)}" fill="${qColor}" stroke="${teamStroke(r.team)}" stroke-width="2.5"/>` +
    `<line class="heading" x1="${f(x0)}" y1="${f(y0)}" x2="${f(hx)}" y2="${f(hy)}" stroke="#000" stroke-width="3"/>` +
    `<text x="${f(x0 + body + 2)}" y="${f(y0 - body - 2)}">${esc(r.robot_id)}</text></g>`);
  rows.push(`<tr data-robot-id="${esc(r.robot_id)}"><td>${esc(r.robot_id)}</td><td>${esc(r.team)}</td><td>${p.x.toFixed(2)}</td><td>${p.y.toFixed(2)}</td>` +
    `<td>${((p.theta * 180) / Math.PI).toFixed(0)}</td><td class="q${e.quality || 0}">${qName}</td><td>${r.frames}</td></tr>`);
}

function drawBall(world, out) {
  for (const part of world.ball_particles || []) {
    const q = vec(part.position);
    out.push(`<circle class="ball-particle" cx="${f(px(q.x))}" cy="${f(py(q.y))}" r="1.5" fill="#ff8c00" fill-opacity="0.5"/>`);
  }
  const b = world.ball;
  if (!b || !b.available) return "ball: not seen yet";
  (b.modes || []).forEach((mode, rank) => {
    const q = vec(mode.position);
    out.push(`<g class="ball-mode" data-rank="${rank}" data-weight="${mode.weight}" data-px="${f(px(q.x))}" data-py="${f(py(q.y))}">` +
      ellipse(q.x, q.y, mode.covariance, `fill="#ff8c00" fill-opacity="${f(0.15 + 0.5 * mode.weight)}" stroke="#ffb000"`) +
      `<text x="${f(px(q.x) + 8)}" y="${f(py(q.y) + 14)}">${mode.weight.toFixed(2)}</text></g>`);
  });
  const p = vec(b.position), v = vec(b.velocity);
  out.push(`<circle class="ball" cx="${f(px(p.x))}" cy="${f(py(p.y))}" r="${f(Math.max(m(0.043), 4))}" fill="#ff8c00" stroke="#000"/>`);
  out.push(`<line class="ball-velocity" x1="${f(px(p.x))}" y1="${f(py(p.y))}" x2="${f(px(p.x + v.x))}" y2="${f(py(p.y + v.y))}" stroke="#ffb000" stroke-width="2.5"/>`);
  return `ball: (${p.x.toFixed(2)}, ${p.y.toFixed(2)}) m, velocity (${v.x.toFixed(2)}, ${v.y.toFixed(2)}) m/s, ${(b.modes || []).length} mode(s)`;
}

function drawWorld(world) {
  if (!view) return;
  const out = [], rows = [];
  const robots = world.robots || [];
  for (const r of robots) drawRobot(r, out, rows);
  const ballText = drawBall(world, out);
  worldLayer.innerHTML = out.join("");
  document.querySelector("#robots tbody").innerHTML = rows.join("");
  document.getElementById("ball-info").textContent = ballText;
  frames += 1;
  const now = performance.now();
  if (rateStart === null) rateStart = [now, frames];
  const hz = now > rateStart[0] ? ((frames - rateStart[1]) * 1000) / (now - rateStart[0]) : 0;
  svg.dataset.frames = frames;
  svg.dataset.serverTimeUs = world.server_time_us;
  svg.dataset.robotCount = robots.length;
  statusEl.textContent = `${world.field_id}: ${robots.length} robot(s), ${frames} updates, ${hz.toFixed(1)} Hz`;
}

function follow(field) {
  if (source) source.close();
  drawMap(field.map);
  worldLayer.innerHTML = "";
  frames = 0;
  rateStart = null;
  svg.dataset.field = field.field_id;
  source = new EventSource(api(`/api/fields/${encodeURIComponent(field.field_id)}/feed`));
  source.addEventListener("world", (ev) => drawWorld(JSON.parse(ev.data)));
  source.addEventListener("gone", (ev) => {
    statusEl.textContent = ev.data;
    source.close();
  });
  source.onerror = () => { statusEl.textContent = "feed interrupted; reconnecting…"; };
}

// The field listing: one server's ListFields ({fields}), or through the proxy
// (deploy/nginx/locus.conf) every instance's ({instances: [ListFields or null]}),
// merged; `down` counts the instances that did not answer.
function listing(body) {
  if (!Array.isArray(body.instances)) return { fields: body.fields || [], down: 0 };
  const fields = body.instances.flatMap((inst) => (inst && inst.fields) || []);
  fields.sort((a, b) => (a.field_id < b.field_id ? -1 : a.field_id > b.field_id ? 1 : 0));
  return { fields, down: body.instances.filter((inst) => !inst).length };
}

async function start() {
  const res = await fetch(api("/api/fields"));
  if (!res.ok) {
    statusEl.textContent = `fields: ${res.status} ${await res.text()}`;
    return;
  }
  const { fields, down } = listing(await res.json());
  if (fields.length === 0) {
    statusEl.textContent = down ? `no fields (${down} instance(s) not answering)` : "no fields";
    return;
  }
  if (down) document.getElementById("instances").textContent = `${down} instance(s) not answering`;
  select.innerHTML = fields.map((fl) => `<option value="${esc(fl.field_id)}">${esc(fl.field_id)}</option>`).join("");
  const wanted = new URLSearchParams(location.search).get("field");
  const first = fields.find((fl) => fl.field_id === wanted) || fields[0];
  select.value = first.field_id;
  select.onchange = () => follow(fields.find((fl) => fl.field_id === select.value));
  follow(first);
}

start().catch((e) => { statusEl.textContent = `error: ${e}`; });
