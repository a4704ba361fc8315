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
    $("offline").textContent = "Cannot reach the station (" + err.message + "); retrying every second. " +
      "Labels given now are not sent.";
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
  if (!state) return [];
  const rows = state.pending.map(r => ({...r, held: false}))
    .concat(state.held.map(r => ({...r, held: true})));
  rows.sort((a, b) => (b.stamp_s - a.stamp_s) || (b.image_id - a.image_id));
  return rows;
}

function fitPixels(img) {
  // native pixels, scaled by a whole number so every pixel stays a crisp square
  const box = img.parentElement.clientWidth - 8;
  const scale = Math.max(1, Math.floor(Math.min(box / img.naturalWidth, 240 / img.naturalHeight)));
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
  c.appendChild(el("p", {"class": "why"}, r.why));
  const meta = el("p", {"class": "meta"});
  meta.appendChild(el("span", {}, "taken at north " + r.north_m.toFixed(1) + " m, east " + r.east_m.toFixed(1) +
                                  " m (cell " + r.cell_ix + ", " + r.cell_iy + ") · received " +
                                  fmtT(r.received_s) + " · "));
  meta.appendChild(el("span", {"class": "age"}));
  c.appendChild(meta);
  c.appendChild(el("p", {"class": "cost"}, costText(r)));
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
  const waiting = state.pending.length;
  $("question-count").textContent = "(" + waiting + " waiting" + (state.held.length ? ", " +
    state.held.length + " about to be sent" : "") + ")";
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
  // x = east, y = -north: north is up
  map.setAttribute("viewBox", [ce - size / 2, -(cn + size / 2), size, size].map(v => v.toFixed(2)).join(" "));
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
  if (state.track.length > 1) {
    const points = state.track.map(([n, e]) => e.toFixed(2) + "," + (-n).toFixed(2)).join(" ");
    map.appendChild(svg("polyline", {"class": "track", points, "stroke-width": 2, ...thin}));
  }
  const r = size / 90;
  for (const img of state.images) {
    const cls = "img " + img.status.replace(" ", "") + (img.image_id === selectedId ? " selected" : "");
    const dot = svg("circle", {"class": cls, cx: img.east_m, cy: -img.north_m, r: img.status === "waiting" ? 1.6 * r : r,
                               "stroke-width": 1, "data-image-id": img.image_id, ...thin});
    const title = svg("title");
    title.textContent = "image " + img.image_id + ": " + img.status;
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
  const rows = [["state", m.state, "state " + m.state]];
  if (m.detail) rows.push(["vehicle says", m.detail]);
  rows.push(["step", String(m.step)]);
  if (m.reward_collected !== undefined) {
    rows.push(["interesting found", m.reward_collected + " (labelled); the vehicle's model expects " +
               Number(m.reward_estimated).toFixed(1)],
              ["labels the vehicle has", String(m.labels_known)],
              ["requests awaiting a label", String(m.queries_pending), m.queries_pending ? "warn" : ""],
              ["messages queued for the link", String(m.queue_depth)],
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
  ]);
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

function renderBanners() {
  const w = state.waiting;
  $("waiting").hidden = !w;
  if (w) {
    $("waiting").textContent = "The vehicle is waiting for you: image " + w.image_id + " has waited " +
      fmtAge(w.age_s) + " (since " + fmtT(w.since_s) + "). It asks for no new image until you answer" +
      (w.count > 1 ? "; " + w.count + " images are waiting." : ".");
  }
  const m = state.mission;
  $("ended").hidden = !state.ended;
  if (state.ended) {
    const left = state.pending.length;
    $("ended").textContent = "The mission is " + m.state + " (step " + m.step + ", " + fmtT(m.heard_s) +
      "): nothing more to label." + (left ? " " + left + " image" + (left > 1 ? "s were" : " was") +
      " left unlabelled." : "") + (m.detail ? " " + m.detail : "");
  }
}

function render() {
  $("clock").textContent = "mission time t = " + Math.round(state.now_s) + " s · " +
    state.utc.slice(11, 19) + " UTC";
  $("status").textContent = "operator " + state.operator + " · " + state.pending.length + " waiting · updated " +
    fmtT(state.now_s);
  $("brief").textContent = state.brief || "No brief was given: label what you would want the vehicle to find " +
    "more of. (Start the station with --brief TEXT to state it here.)";
  $("brief").classList.toggle("none", !state.brief);
  renderBanners();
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
