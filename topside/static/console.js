// corobot operator console: polls /api/state every second and draws the questions, the map, the mission
// and the link from it. Plain JavaScript, no libraries, nothing fetched from anywhere but this station.
// Every time shown is mission time t (seconds on the station's mission clock); UTC only for reference.
"use strict";

const POLL_MS = 1000;
const SVG_NS = "http://www.w3.org/2000/svg";  // a namespace name, never fetched
let state = null;          // the last /api/state
let selectedId = null;     // image id of the selected card
// A label or undo that failed (not sent, or refused) is said until the next one succeeds, or it is
// dismissed, or the page has heard from the station for STALE_MS since: then it is stale, and goes.
const STALE_MS = 15000;
let actionError = "";
let actionErrorAt = 0;
const cards = new Map();   // image id -> {key, node}

const $ = (id) => document.getElementById(id);

function el(tag, attrs, text) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) e.setAttribute(k, v);
  if (text !== undefined) e.textContent = text;
  return e;
}

function svg(tag, attrs) {
  const e = document.createElementNS(SVG_NS, tag);
  for (const [k, v] of Object.entries(attrs || {})) e.setAttribute(k, String(v));
  return e;
}

const fmtT = (s) => (s === null || s === undefined) ? "–" : "t = " + Math.round(s) + " s";
const verdict = (b) => b ? "interesting" : "not interesting";

function fmtAge(s) {
  if (s === null || s === undefined) return "never";
  s = Math.max(0, Math.round(s));
  if (s < 60) return s + " s";
  const m = Math.floor(s / 60);
  if (m < 60) return m + " min " + (s % 60) + " s";
  return Math.floor(m / 60) + " h " + (m % 60) + " min";
}

const ago = (t) => (t === null || t === undefined) ? "never" : fmtAge(state.now_s - t) + " ago (" + fmtT(t) + ")";

function say(text) {
  actionError = text;
  actionErrorAt = Date.now();
  showMessages();
}

function showMessages() {
  $("message").hidden = !actionError;
  $("message-text").textContent = actionError;
}

// -- talking to the station ------------------------------------------------------------------

async function refresh() {
  try {
    const resp = await fetch("/api/state", {cache: "no-store"});
    const body = await resp.json().catch(() => ({}));
    if (!resp.ok) throw new Error(body.error || ("HTTP " + resp.status));
    state = body;
    if (actionError && Date.now() - actionErrorAt >= STALE_MS) actionError = "";
    $("offline").hidden = true;
    render();
  } catch (err) {
    $("offline").hidden = false;
    // after the end the station is expected to stop: say so, in the ended banner's colour, not as an alarm
    const over = state && state.ended;
    $("offline").className = "banner " + (over ? "done" : "bad");
    $("offline").textContent = over
      ? "The station has stopped after the end of the mission (" + err.message + "); this page shows its last state."
      : "Cannot reach the station (" + err.message + "); retrying every second. Labels given now are not sent.";
    $("linkline").textContent = "link: the station does not answer (" + err.message + ")";
    $("linkline").className = "linkline badtext";
  }
  showMessages();
}

async function post(path, body, what) {
  try {
    const resp = await fetch(path, {method: "POST", headers: {"Content-Type": "application/json"},
                                    body: JSON.stringify(body)});
    const reply = await resp.json().catch(() => ({}));
    if (resp.ok) {
      actionError = "";
      showMessages();
    } else {
      say(what + ": " + (reply.error || ("HTTP " + resp.status)));
    }
  } catch (err) {
    say(what + ": not sent (" + err.message + "); try again when the station is back");
  }
  await refresh();
}

function label(imageId, interesting) {
  if (state && state.ended) {
    say("the mission has ended: the vehicle takes no more labels");
    return;
  }
  // the selection moves on to the next open question (after this one, else the first), so answers are key presses
  const order = cardOrder();
  const here = order.findIndex(x => x.image_id === imageId);
  const next = order.find((r, i) => i > here && !r.held) || order.find(r => !r.held && r.image_id !== imageId);
  if (next) selectedId = next.image_id;
  post("/api/label", {image_id: imageId, interesting: interesting}, "image " + imageId);
}

function moreDetail(imageId) {
  post("/api/detail", {image_id: imageId}, "more detail of image " + imageId);
}

function costText(r) {
  // what the image has cost on the link, and what one more refinement would
  let t = r.bytes + " B received" + (r.layers ? " (thumbnail + " + r.layers + " refinement" +
          (r.layers > 1 ? "s" : "") + ")" : "");
  if (r.detail_asked) return t + " · more detail asked for: up to " + r.more_bytes + " B on the way";
  if (!r.more_bytes) return t + " · no more detail to ask for";
  t += " · more detail: up to " + r.more_bytes + " B";
  if (r.more_airtime_s !== null && r.more_airtime_s !== undefined) {
    t += ", at least " + (r.more_airtime_s < 10 ? r.more_airtime_s.toFixed(1) : Math.round(r.more_airtime_s)) +
         " s of link time" + (r.link_preset ? " on " + r.link_preset : "");
  }
  return t;
}

function undo(imageId) {
  if (imageId === undefined) {
    const held = state ? state.held : [];
    if (!held.length) {
      say("nothing to undo: labels that went to the vehicle cannot be taken back");
      return;
    }
    imageId = held[held.length - 1].image_id;  // the last label given
  }
  selectedId = imageId;
  post("/api/undo", {image_id: imageId}, "undo image " + imageId);
}

// -- the questions -----------------------------------------------------------------------------

function cardOrder() {
  // the questions first (newest first), then the labels still within their undo grace: the first card on
  // the screen is always one to answer
  if (!state) return [];
  const rows = state.pending.map(r => ({...r, held: false}))
    .concat(state.held.map(r => ({...r, held: true})));
  rows.sort((a, b) => (a.held - b.held) || (b.stamp_s - a.stamp_s) || (b.image_id - a.image_id));
  return rows;
}

function fitPixels(img) {
  // native pixels, scaled by a whole number so every pixel stays a crisp square
  const box = img.parentElement.clientWidth - 8;
  const tallest = innerWidth < 600 ? 170 : 240;  // a phone keeps the answer buttons on the first screen
  const scale = Math.max(1, Math.floor(Math.min(box / img.naturalWidth, tallest / img.naturalHeight)));
  img.width = img.naturalWidth * scale;
  img.height = img.naturalHeight * scale;
  img.title = img.naturalWidth + " × " + img.naturalHeight + " px, shown × " + scale;
  img.dataset.scale = String(scale);
}

function makeCard(r) {
  const c = el("div", {"class": "card" + (r.held ? " held" : ""), "data-image-id": String(r.image_id),
                       "data-status": r.held ? "held" : "waiting"});
  const thumb = el("button", {"class": "thumb", type: "button", "aria-label": "zoom image " + r.image_id});
  const img = el("img", {src: r.image_url, alt: "image " + r.image_id});
  img.addEventListener("load", () => fitPixels(img));
  thumb.appendChild(img);
  thumb.addEventListener("click", (ev) => { ev.stopPropagation(); select(r.image_id); openZoom(r.image_id); });
  c.appendChild(thumb);
  c.appendChild(el("h3", {}, "Image " + r.image_id));
  // the answer first (on a phone it must be on the first screen), then why it was sent and where
  const buttons = el("div", {"class": "buttons"});
  if (r.held) {
    c.appendChild(el("p", {"class": "held-note"}));
    const u = el("button", {"class": "undo", type: "button"}, "Undo (u)");
    u.addEventListener("click", (ev) => { ev.stopPropagation(); undo(r.image_id); });
    buttons.appendChild(u);
  } else {
    const yes = el("button", {"class": "yes", type: "button"}, "Interesting (y)");
    const no = el("button", {"class": "no", type: "button"}, "Not interesting (n)");
    yes.addEventListener("click", (ev) => { ev.stopPropagation(); label(r.image_id, true); });
    no.addEventListener("click", (ev) => { ev.stopPropagation(); label(r.image_id, false); });
    buttons.append(yes, no);
  }
  if (r.more_bytes && !r.detail_asked) {
    const more = el("button", {"class": "more", type: "button"}, "More detail");
    more.addEventListener("click", (ev) => { ev.stopPropagation(); moreDetail(r.image_id); });
    buttons.appendChild(more);
  }
  c.appendChild(buttons);
  c.appendChild(el("p", {"class": "why"}, r.why));
  const meta = el("p", {"class": "meta"});
  meta.appendChild(el("span", {}, "taken at north " + r.north_m.toFixed(1) + " m, east " + r.east_m.toFixed(1) +
                                  " m (cell " + r.cell_ix + ", " + r.cell_iy + ") · received " +
                                  fmtT(r.received_s) + " · "));
  meta.appendChild(el("span", {"class": "age"}));
  c.appendChild(meta);
  c.appendChild(el("p", {"class": "cost"}, costText(r)));
  c.addEventListener("click", () => select(r.image_id));
  return c;
}

function updateCard(node, r) {
  const age = node.querySelector(".age");
  age.textContent = r.held ? "labelled " + fmtT(r.answered_s) : "waiting " + fmtAge(r.age_s);
  age.classList.toggle("old", !r.held && r.age_s >= 60);
  if (r.held) {
    node.querySelector(".held-note").textContent = "Labelled " + verdict(r.interesting) +
      ": goes to the vehicle in " + Math.ceil(r.send_in_s) + " s unless you undo it";
  }
  for (const b of node.querySelectorAll(".buttons button:not(.undo):not(.more)")) {
    b.disabled = state.ended;
    b.hidden = state.ended;
  }
  node.classList.toggle("selected", r.image_id === selectedId);
}

function renderCards() {
  const order = cardOrder();
  if (!order.some(r => r.image_id === selectedId)) {
    const first = order.find(r => !r.held) || order[0];
    selectedId = first ? first.image_id : null;
  }
  const box = $("cards");
  const keep = new Set();
  order.forEach((r, i) => {
    const key = r.image_id + (r.held ? "h" : "w") + r.layers + (r.detail_asked ? "a" : "");  // new layer: redraw
    let entry = cards.get(r.image_id);
    if (!entry || entry.key !== key) {
      const node = makeCard(r);
      if (entry) entry.node.replaceWith(node);
      entry = {key, node};
      cards.set(r.image_id, entry);
    }
    updateCard(entry.node, r);
    if (box.children[i] !== entry.node) box.insertBefore(entry.node, box.children[i] || null);
    keep.add(r.image_id);
  });
  for (const [id, entry] of cards) {
    if (!keep.has(id)) { entry.node.remove(); cards.delete(id); }
  }
  const n = state.counts;
  $("question-count").textContent = "(" + n.waiting + " waiting" + (n.held ? ", " + n.held +
    " about to be sent" : "") + ")";
  $("empty").hidden = order.length > 0;
  $("empty").textContent = state.ended ? "The mission has ended: nothing more to label."
    : "Nothing to label right now; this page updates by itself.";
  $("grace-note").textContent = state.undo_grace_s > 0
    ? "A label goes to the vehicle " + state.undo_grace_s + " s after you give it; until then u undoes it."
    : "Labels go to the vehicle at once (no undo).";
}

function select(imageId) {
  selectedId = imageId;
  for (const [id, entry] of cards) entry.node.classList.toggle("selected", id === imageId);
  const entry = cards.get(imageId);
  if (entry && entry.node.scrollIntoView) entry.node.scrollIntoView({block: "nearest"});
  drawMap();
}

function move(step) {
  const order = cardOrder();
  if (!order.length) return;
  let i = order.findIndex(r => r.image_id === selectedId);
  i = Math.min(order.length - 1, Math.max(0, (i < 0 ? 0 : i + step)));
  select(order[i].image_id);
}

// -- zoom ---------------------------------------------------------------------------------------

function openZoom(imageId) {
  const img = $("zoom-img");
  img.onload = () => {
    const scale = Math.max(1, Math.floor(Math.min((innerWidth - 40) / img.naturalWidth,
                                                  (innerHeight - 120) / img.naturalHeight)));
    img.width = img.naturalWidth * scale;
    img.height = img.naturalHeight * scale;
    $("zoom-caption").textContent = "Image " + imageId + ": " + img.naturalWidth + " × " + img.naturalHeight +
      " px, each pixel shown × " + scale;
  };
  img.src = "/images/" + imageId + ".jpg";
  img.alt = "image " + imageId + ", zoomed";
  $("zoom").hidden = false;
}

function closeZoom() { $("zoom").hidden = true; }

// -- map ------------------------------------------------------------------------------------------

function mapBounds() {
  const a = state.area;
  if (a) {
    const c = a.cell_size_m;
    return {n0: a.origin_north_m - c / 2, n1: a.origin_north_m + (a.nx - 0.5) * c,
            e0: a.origin_east_m - c / 2, e1: a.origin_east_m + (a.ny - 0.5) * c};
  }
  const pts = state.track.concat(state.images.map(i => [i.north_m, i.east_m]));
  if (!pts.length) return null;
  let n0 = Infinity, n1 = -Infinity, e0 = Infinity, e1 = -Infinity;
  for (const [n, e] of pts) { n0 = Math.min(n0, n); n1 = Math.max(n1, n); e0 = Math.min(e0, e); e1 = Math.max(e1, e); }
  const pad = Math.max(5, 0.1 * Math.max(n1 - n0, e1 - e0));
  return {n0: n0 - pad, n1: n1 + pad, e0: e0 - pad, e1: e1 + pad};
}

// Images taken at one cell (or within a dot of each other) would draw as one dot: each group is laid out
// on a small ring around its centre, so every image stays visible and clickable. Returns id -> [x, y, n].
function spread(images, gap) {
  const groups = new Map();
  for (const img of images) {
    const key = (img.cell_ix !== null && img.cell_ix !== undefined) ? img.cell_ix + "," + img.cell_iy
      : Math.round(img.north_m / gap) + "/" + Math.round(img.east_m / gap);
    if (!groups.has(key)) groups.set(key, []);
    groups.get(key).push(img);
  }
  const out = new Map();
  for (const group of groups.values()) {
    const n = group.length;
    const cx = group.reduce((s, i) => s + i.east_m, 0) / n, cy = -group.reduce((s, i) => s + i.north_m, 0) / n;
    const ring = n > 1 ? gap / (2 * Math.sin(Math.PI / n)) : 0;  // neighbours one gap apart
    group.forEach((img, k) => {
      const a = 2 * Math.PI * k / n - Math.PI / 2;
      out.set(img.image_id, n > 1 ? [cx + ring * Math.cos(a), cy + ring * Math.sin(a), n]
        : [img.east_m, -img.north_m, 1]);
    });
  }
  return out;
}

// Numbers along the bottom (east, m) and the left (north, m) at every other grid line, and the axes' names.
function drawAxes(map, b, size, margin, gridM) {
  const every = gridM > 0 ? gridM * Math.max(1, Math.ceil(size / gridM / 6)) : niceStep(size / 5);  // <= 6 numbers
  const fs = size / 30;
  const first = (lo) => Math.ceil((lo + 1e-9) / every) * every;
  for (let e = first(b.e0); e <= b.e1 + 1e-9; e += every) {
    const t = svg("text", {"class": "axis", x: e, y: -b.n0 + fs * 1.2, "font-size": fs, "text-anchor": "middle"});
    t.textContent = String(Math.round(e));
    map.appendChild(t);
  }
  for (let n = first(b.n0); n <= b.n1 + 1e-9; n += every) {
    const t = svg("text", {"class": "axis", x: b.e0 - fs * 0.4, y: -n + fs * 0.35, "font-size": fs,
                           "text-anchor": "end"});
    t.textContent = String(Math.round(n));
    map.appendChild(t);
  }
  const east = svg("text", {"class": "axis", x: (b.e0 + b.e1) / 2, y: -b.n0 + fs * 2.4, "font-size": fs,
                            "text-anchor": "middle"});
  east.textContent = "east (m)";
  const nx = b.e0 - margin * 0.8;
  const north = svg("text", {"class": "axis", x: nx, y: -(b.n0 + b.n1) / 2, "font-size": fs, "text-anchor": "middle",
                             transform: "rotate(-90 " + nx + " " + (-(b.n0 + b.n1) / 2) + ")"});
  north.textContent = "north (m)";
  map.append(east, north);
}

function niceStep(x) {
  const p = Math.pow(10, Math.floor(Math.log10(x)));
  return [1, 2, 5, 10].map(k => k * p).find(s => s >= x) || 10 * p;
}

function drawMap() {
  if (!state) return;
  const map = $("map");
  map.replaceChildren();
  const b = mapBounds();
  if (!b) {
    $("map-note").textContent = "No position from the vehicle yet.";
    return;
  }
  const size = Math.max(b.n1 - b.n0, b.e1 - b.e0);
  const cn = (b.n0 + b.n1) / 2, ce = (b.e0 + b.e1) / 2;
  // x = east, y = -north: north is up; a margin on the left and below for the axes' numbers (metres)
  const margin = size * 0.17;
  map.setAttribute("viewBox", [ce - size / 2 - margin, -(cn + size / 2) - margin / 4, size + margin * 1.25,
                               size + margin * 1.25].map(v => v.toFixed(2)).join(" "));
  const thin = {"vector-effect": "non-scaling-stroke"};
  map.appendChild(svg("rect", {"class": "area", x: b.e0, y: -b.n1, width: b.e1 - b.e0, height: b.n1 - b.n0,
                               "stroke-width": 1, ...thin}));
  const a = state.area;
  let gridM = 0;
  if (a) {
    const every = gridM = a.cell_size_m * Math.max(1, Math.round(Math.max(a.nx, a.ny) / 10));
    for (let n = b.n0 + every; n < b.n1 - 1e-9; n += every)
      map.appendChild(svg("line", {"class": "grid", x1: b.e0, x2: b.e1, y1: -n, y2: -n, "stroke-width": 1, ...thin}));
    for (let e = b.e0 + every; e < b.e1 - 1e-9; e += every)
      map.appendChild(svg("line", {"class": "grid", y1: -b.n0, y2: -b.n1, x1: e, x2: e, "stroke-width": 1, ...thin}));
  }
  drawAxes(map, b, size, margin, gridM);
  if (state.track.length > 1) {
    const points = state.track.map(([n, e]) => e.toFixed(2) + "," + (-n).toFixed(2)).join(" ");
    map.appendChild(svg("polyline", {"class": "track", points, "stroke-width": 2, ...thin}));
  }
  const r = size / 90;
  const spots = spread(state.images, 2.6 * r);
  for (const img of state.images) {
    const cls = "img " + img.status.replace(" ", "") + (img.image_id === selectedId ? " selected" : "");
    const [x, y, shared] = spots.get(img.image_id);
    const dot = svg("circle", {"class": cls, cx: x, cy: y, r: img.status === "waiting" ? 1.6 * r : r,
                               "stroke-width": 1, "data-image-id": img.image_id, ...thin});
    const title = svg("title");
    title.textContent = "image " + img.image_id + ": " + img.status +
      (shared > 1 ? " (one of " + shared + " images taken at this cell, drawn side by side)" : "");
    dot.appendChild(title);
    dot.addEventListener("click", () => { if (cards.has(img.image_id)) select(img.image_id); });
    map.appendChild(dot);
  }
  const m = state.mission;
  if (m && Number.isFinite(m.north_m)) {
    const h = m.heading_rad || 0, s = 2.2 * r;
    const pt = (ang, len) => (m.east_m + len * Math.sin(ang)).toFixed(2) + "," + (-(m.north_m + len * Math.cos(ang))).toFixed(2);
    map.appendChild(svg("polygon", {"class": "vehicle", points: [pt(h, 1.6 * s), pt(h + 2.5, s), pt(h - 2.5, s)].join(" "),
                                    "stroke-width": 1, ...thin}));
  }
  const label = svg("text", {x: b.e0 + size / 60, y: -b.n1 + size / 22, "font-size": size / 26});
  label.textContent = "N ↑";
  map.appendChild(label);
  const extent = Math.round(b.n1 - b.n0) + " m north × " + Math.round(b.e1 - b.e0) + " m east";
  $("map-note").textContent = (a ? "Survey area " + extent + " (" + a.nx + " × " + a.ny + " cells of " +
    a.cell_size_m + " m), grid lines every " + gridM + " m" : "Survey area not known to the station " +
    "(start it with --world): the map fits what the vehicle reported, " + extent) + ". " +
    state.track.length + " track points, " + state.images.length + " images.";
}

// -- mission and link -------------------------------------------------------------------------------

function facts(dl, rows) {
  dl.replaceChildren();
  for (const [k, v, cls] of rows) {
    dl.appendChild(el("dt", {}, k));
    const dd = el("dd", cls ? {"class": cls} : {}, v);
    dl.appendChild(dd);
  }
}

function freshness(t, okS, warnS) {
  if (t === null || t === undefined) return "badtext";
  const age = state.now_s - t;
  return age <= okS ? "ok" : age <= warnS ? "warn" : "badtext";
}

function renderMission() {
  const m = state.mission;
  if (!m) {
    facts($("mission"), [["state", "no report from the vehicle yet", "warn"]]);
    return;
  }
  const n = state.counts;
  const rows = [["state", m.state, "state " + m.state]];
  if (m.detail) rows.push(["vehicle says", m.detail]);
  rows.push(["step", m.step + " (one image taken each step)"]);
  rows.push(["waiting for your label", n.waiting + (n.waiting === 1 ? " image" : " images") + " at this station" +
             (n.held ? ", " + n.held + " labelled and about to be sent" : ""), n.waiting ? "warn" : ""]);
  if (m.reward_collected !== undefined) {
    rows.push(["interesting cells found", m.reward_collected + (m.reward_collected === 1 ? " cell" : " cells") + " you labelled interesting; the vehicle's " +
               "reward model expects " + Number(m.reward_estimated).toFixed(1) + " interesting cells among all " +
               "it has seen (the sum of its P(interesting) over them)"],
              ["labels the vehicle has applied", m.labels_known + (m.labels_known === 1 ? " label" : " labels")],
              ["vehicle's open requests", n.vehicle_open + " label request" + (n.vehicle_open === 1 ? "" : "s") +
               " without a label, as the vehicle counted at " + fmtT(n.vehicle_open_at_s) +
               " (it also counts requests still on the link)"],
              ["queued for the link", m.queue_depth + " message" + (m.queue_depth === 1 ? "" : "s") +
               " on the vehicle, waiting for airtime"],
              ["autopilot", m.autopilot_ok ? "ok" : "NOT OK", m.autopilot_ok ? "ok" : "badtext"],
              ["position", "north " + Number(m.north_m).toFixed(1) + " m, east " + Number(m.east_m).toFixed(1) +
               " m, depth " + Number(m.depth_m).toFixed(1) + " m, heading " +
               Math.round(((m.heading_rad * 180 / Math.PI) % 360 + 360) % 360) + "°"]);
  }
  rows.push(["last report", ago(m.heard_s), freshness(m.heard_s, 30, 120)]);
  facts($("mission"), rows);
}

function renderLink() {
  const l = state.link;
  const kinds = Object.entries(l.heard_s).sort((a, b) => b[1] - a[1])
    .map(([k, t]) => k + " " + fmtAge(state.now_s - t) + " ago").join(" · ");
  const unacked = l.unacked.length ? "image " + l.unacked.join(", ") : "none";
  facts($("link"), [
    ["vehicle → topside", "last heard " + ago(l.vehicle_heard_s), freshness(l.vehicle_heard_s, 30, 120)],
    ["heard, by kind", kinds || "nothing yet"],
    ["topside → vehicle", l.labels_sent + " labels sent, " + l.labels_acked + " acknowledged by the vehicle"],
    ["last label acknowledged", ago(l.last_label_acked_s)],
    ["not yet acknowledged", unacked, l.unacked.length ? "warn" : ""],
    ...trustRows(l.trust),
  ]);
}

// the station's trust in the link (shared/secure_port.py Edge.trust): the run, the handshake, what it refused
function trustRows(t) {
  if (!t) return [];
  const bad = t.state === "insecure" || t.refused_total > 0 || t.problem ? "warn" : t.state === "bound" ? "" : "warn";
  return [["authentication", t.line, bad], ["run", t.run === null ? "none yet" : t.run]];
}

function renderRecent() {
  const items = state.recent.map(l => {
    const li = el("li", {"data-image-id": String(l.image_id), "data-status": l.status,
                         title: l.utc ? "labelled at " + l.utc + " (UTC)" : ""});
    li.appendChild(el("img", {src: l.image_url, alt: ""}));
    li.appendChild(el("span", {}, "image " + l.image_id));
    li.appendChild(el("span", {"class": "verdict " + (l.interesting ? "interesting-text" : "")}, verdict(l.interesting)));
    const when = l.status === "held" ? "not sent yet: goes to the vehicle in a few seconds (u undoes it)"
      : l.status === "acked" ? "sent " + fmtT(l.at_s) + ", acknowledged " + fmtT(l.acked_s)
      : "sent " + fmtT(l.at_s) + ", not yet acknowledged";
    li.appendChild(el("span", {"class": "muted"}, when));
    if (l.cell_ix !== null && l.cell_ix !== undefined)
      li.appendChild(el("span", {"class": "muted"}, "cell (" + l.cell_ix + ", " + l.cell_iy + "), " + l.selector));
    return li;
  });
  $("recent").replaceChildren(...items);
  $("recent-empty").hidden = items.length > 0;
}

function renderLinkLine() {
  const l = state.link;
  const unacked = l.unacked.length;
  $("linkline").textContent = "link: vehicle last heard " + (l.vehicle_heard_s === null ? "never"
    : fmtAge(state.now_s - l.vehicle_heard_s) + " ago") + " · " + l.labels_sent + " labels sent, " +
    (unacked ? unacked + " not yet acknowledged" : "all acknowledged");
  $("linkline").className = "linkline " + freshness(l.vehicle_heard_s, 30, 120);
}

function renderBanners() {
  const w = state.waiting;
  const n = state.counts;
  $("waiting").hidden = !w;
  if (w) {
    $("waiting").textContent = "The vehicle is waiting for you: " + (n.waiting === 1 ? "1 image waits"
      : n.waiting + " images wait") + " for a label; the oldest, image " + w.image_id + ", for " +
      fmtAge(w.age_s) + " (since " + fmtT(w.since_s) + "). Its route and next requests depend on your answers.";
  }
  const m = state.mission;
  $("ended").hidden = !state.ended;
  if (state.ended) {
    const left = n.waiting;
    $("ended").textContent = "The mission is " + m.state + " (step " + m.step + ", " + fmtT(m.heard_s) +
      "): nothing more to label." + (left ? " " + left + " image" + (left > 1 ? "s were" : " was") +
      " left unlabelled." : "") + (m.detail ? " " + m.detail : "");
  }
}

function render() {
  $("clock").textContent = "mission time t = " + Math.round(state.now_s) + " s · " +
    state.utc.slice(11, 19) + " UTC";
  $("status").textContent = "operator " + state.operator + " · " + state.counts.waiting + " waiting · updated " +
    fmtT(state.now_s);
  $("brief").textContent = state.brief || "No brief was given: label what you would want the vehicle to find " +
    "more of. (Start the station with --brief TEXT to state it here.)";
  $("brief").classList.toggle("none", !state.brief);
  renderBanners();
  renderLinkLine();
  renderCards();
  drawMap();
  renderMission();
  renderLink();
  renderRecent();
}

// -- keys ---------------------------------------------------------------------------------------------

document.addEventListener("keydown", (ev) => {
  if (ev.ctrlKey || ev.metaKey || ev.altKey) return;
  const zoomOpen = !$("zoom").hidden;
  const key = ev.key;
  if (key === "Escape" || (zoomOpen && (key === "z" || key === "Z"))) { closeZoom(); ev.preventDefault(); return; }
  if (zoomOpen || !state) return;
  const sel = cardOrder().find(r => r.image_id === selectedId);
  if (key === "y" || key === "Y" || key === "n" || key === "N") {
    if (sel && !sel.held) label(sel.image_id, key.toLowerCase() === "y");
  } else if (key === "u" || key === "U") {
    undo(sel && sel.held ? sel.image_id : undefined);
  } else if (key === "ArrowRight" || key === "ArrowDown" || key === "j") {
    move(1);
  } else if (key === "ArrowLeft" || key === "ArrowUp" || key === "k") {
    move(-1);
  } else if (key === "z" || key === "Z") {
    if (sel) openZoom(sel.image_id);
  } else {
    return;
  }
  ev.preventDefault();
});

document.addEventListener("DOMContentLoaded", () => {
  $("zoom").addEventListener("click", closeZoom);
  $("message-close").addEventListener("click", () => { actionError = ""; showMessages(); });
  refresh();
  setInterval(refresh, POLL_MS);
});
