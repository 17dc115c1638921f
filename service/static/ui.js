// The fleet page: polls GET /v1/robots (a page of robots) and, for the robot picked,
// GET /v1/robots/{id}/map/nodes?after_index=<last index> (only the nodes that are new), and draws the map.
// Bounded: one request of each kind in flight at a time, a robots poll every 2 s and a map poll every
// second (four times slower while the tab is hidden), at most 1000 nodes a request and 5 requests a poll.
"use strict";
(function () {
  const ROBOTS_EVERY_MS = 2000, MAP_EVERY_MS = 1000, HIDDEN_FACTOR = 4, PAGE_NODES = 1000, PAGES_PER_POLL = 5;
  const ROBOTS_PAGE = 50;
  const PALETTE = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf"];
  const UNKNOWN = "#bdbdbd";
  const SVGNS = "http://www.w3.org/2000/svg";
  const $ = (id) => document.getElementById(id);

  // ---- the key: ?key= once (then dropped from the address bar), else this tab's stored one ----
  const params = new URLSearchParams(location.search);
  let key = params.get("key") || sessionStorage.getItem("scenepolicy.key") || "";
  if (params.has("key")) {
    sessionStorage.setItem("scenepolicy.key", key);
    params.delete("key");
    history.replaceState(null, "", location.pathname + (params.toString() ? "?" + params : "") + location.hash);
  }
  $("keygo").addEventListener("click", () => {
    key = $("key").value.trim();
    sessionStorage.setItem("scenepolicy.key", key);
    $("keybox").hidden = true;
    pollRobots();
  });

  async function api(path) {
    const headers = key ? { "X-API-Key": key } : {};
    const r = await fetch(path, { headers, cache: "no-store" });
    let body = null;
    try { body = await r.json(); } catch (e) { body = null; }
    if (r.status === 401) $("keybox").hidden = false;
    if (!r.ok) throw new Error((body && body.error) ? body.error + ": " + JSON.stringify(body.detail) : "HTTP " + r.status);
    return body;
  }
  const every = (ms) => document.hidden ? ms * HIDDEN_FACTOR : ms;
  const status = (text) => { $("status").textContent = text; };
  const el = (tag, attrs, parent) => {
    const e = document.createElementNS(SVGNS, tag);
    for (const k in attrs) e.setAttribute(k, attrs[k]);
    if (parent) parent.appendChild(e);
    return e;
  };
  const td = (tr, text, cls) => { const c = document.createElement("td"); c.textContent = text; if (cls) c.className = cls; tr.appendChild(c); return c; };
  const ago = (t) => { const s = Math.max(0, Date.now() / 1000 - t); return s < 90 ? s.toFixed(0) + " s ago" : s < 5400 ? (s / 60).toFixed(0) + " min ago" : (s / 3600).toFixed(1) + " h ago"; };
  const isUnknown = (n) => n.label === "unknown" || n.unknown === true;

  let labels = [];
  const colour = (label) => label === "unknown" ? UNKNOWN : PALETTE[Math.max(0, labels.indexOf(label)) % PALETTE.length];

  // ---- the robots ----
  const pages = [null];  // the `after` of each page seen
  let pageNo = 0, selected = null;
  async function pollRobots() {
    clearTimeout(pollRobots.timer);
    try {
      const after = pages[pageNo];
      const q = "?limit=" + ROBOTS_PAGE + (after ? "&after=" + encodeURIComponent(after) : "");
      const page = await api("/v1/robots" + q);
      drawRobots(page);
      status("updated " + new Date().toLocaleTimeString());
    } catch (e) { status(String(e.message || e)); }
    pollRobots.timer = setTimeout(pollRobots, every(ROBOTS_EVERY_MS));
  }
  function drawRobots(page) {
    $("total").textContent = page.total + " live";
    const tbody = $("robots").tBodies[0];
    tbody.textContent = "";
    for (const r of page.robots) {
      const tr = document.createElement("tr");
      tr.dataset.robot = r.robot_id;
      if (r.robot_id === selected) tr.className = "selected";
      td(tr, r.robot_id);
      td(tr, String(r.nodes), "num nodes");
      td(tr, ago(r.last_seen));
      const lab = td(tr, "");
      const top = Object.entries(r.labels).sort((a, b) => b[1] - a[1]).slice(0, 4);
      for (const [name, n] of top) {
        const chip = document.createElement("span");
        chip.className = "chip"; chip.style.background = colour(name);
        lab.appendChild(chip); lab.appendChild(document.createTextNode(name + " " + n));
      }
      if (r.unknown) lab.appendChild(document.createTextNode("  (" + r.unknown + " unknown)"));
      if (!r.complete) lab.appendChild(document.createTextNode("  counting..."));
      const dec = td(tr, "");
      const total = Object.values(r.decisions).reduce((a, b) => a + b, 0) || 1;
      const bar = document.createElement("span"); bar.className = "bar";
      for (const d of ["inherit", "recognize", "rotate"]) {
        const s = document.createElement("span"); s.className = "d-" + d; s.style.width = (100 * r.decisions[d] / total) + "%";
        s.title = d + " " + r.decisions[d]; bar.appendChild(s);
      }
      dec.appendChild(bar);
      dec.appendChild(document.createTextNode(" " + r.decisions.inherit + " / " + r.decisions.recognize + " / " + r.decisions.rotate));
      const ms = r.answer_ms;
      td(tr, ms.p50 === null ? "-" : ms.p50.toFixed(1) + " / " + ms.p99.toFixed(1), "num");
      tr.addEventListener("click", () => pick(r.robot_id));
      tbody.appendChild(tr);
    }
    $("prev").disabled = pageNo === 0;
    $("next").disabled = !page.next;
    pages[pageNo + 1] = page.next;
  }
  $("prev").addEventListener("click", () => { pageNo = Math.max(0, pageNo - 1); pollRobots(); });
  $("next").addEventListener("click", () => { if (pages[pageNo + 1]) { pageNo += 1; pollRobots(); } });

  // ---- the map of the robot picked ----
  let map = null;  // {robot, session, nodes: [], byId: Map, edges: Map target -> edge, last, pending, first, dropped}
  function pick(robot) {
    selected = robot;
    for (const tr of $("robots").tBodies[0].rows) tr.className = tr.dataset.robot === robot ? "selected" : "";
    map = { robot, session: undefined, nodes: [], byId: new Map(), edges: new Map(), last: -1, pending: null, first: null, dropped: 0 };
    $("robot").textContent = robot;
    $("mapview").hidden = false;
    $("path").value = "";
    pollMap();
  }
  async function pollMap() {
    clearTimeout(pollMap.timer);
    const m = map;
    if (!m) return;
    try {
      let changed = false;
      for (let i = 0; i < PAGES_PER_POLL; i++) {
        const page = await api("/v1/robots/" + encodeURIComponent(m.robot) + "/map/nodes?after_index=" + m.last + "&limit=" + PAGE_NODES);
        if (m !== map) return;  // another robot was picked meanwhile
        if (m.session !== undefined && page.session_id !== m.session) {  // the session started over
          m.nodes = []; m.byId.clear(); m.edges.clear(); m.last = -1; m.session = page.session_id; i = -1; changed = true; continue;
        }
        m.session = page.session_id;
        labels = page.labels;
        for (const n of page.nodes) { m.nodes.push(n); m.byId.set(n.node_id, n); m.last = Math.max(m.last, n.index); }
        for (const e of page.edges) m.edges.set(e.target, e);
        if (page.nodes.length || JSON.stringify(page.pending) !== JSON.stringify(m.pending) || m.drawn === undefined) changed = true;
        m.pending = page.pending; m.first = page.first_index; m.dropped = page.dropped_nodes;
        if (m.first !== null && m.nodes.length && m.nodes[0].index < m.first) {  // nodes dropped from the map
          const keep = m.nodes.filter((n) => n.index >= m.first);
          for (const n of m.nodes) if (n.index < m.first) { m.byId.delete(n.node_id); m.edges.delete(n.node_id); }
          m.nodes = keep;
        }
        if (!page.more) break;
      }
      if (changed) drawMap(m);  // an unchanged map is not redrawn (what the pointer is on stays)
    } catch (e) { status(String(e.message || e)); }
    if (m === map) pollMap.timer = setTimeout(pollMap, every(MAP_EVERY_MS));
  }
  $("path").addEventListener("change", () => map && drawMap(map));
  $("uncertain").addEventListener("change", () => map && drawMap(map));

  function layout(nodes, W, H) {
    const pad = 30, pos = new Map();
    if (nodes.length && nodes.every((n) => n.pose)) {
      const xs = nodes.map((n) => n.pose.x), ys = nodes.map((n) => n.pose.y);
      const x0 = Math.min(...xs), x1 = Math.max(...xs), y0 = Math.min(...ys), y1 = Math.max(...ys);
      const s = Math.min((W - 2 * pad) / Math.max(1e-6, x1 - x0), (H - 2 * pad) / Math.max(1e-6, y1 - y0), 200);
      const ox = (W - (x1 - x0) * s) / 2, oy = (H - (y1 - y0) * s) / 2;
      for (const n of nodes) pos.set(n.node_id, [ox + (n.pose.x - x0) * s, oy + (y1 - n.pose.y) * s]);
      return pos;
    }
    const perRow = Math.max(1, Math.ceil(Math.sqrt(nodes.length * W / H)));
    const step = Math.min((W - 2 * pad) / Math.max(1, perRow - 1), 60);
    nodes.forEach((n, i) => {
      const r = Math.floor(i / perRow), c0 = i % perRow, c = r % 2 ? perRow - 1 - c0 : c0;
      pos.set(n.node_id, [pad + c * step, pad + r * step]);
    });
    return pos;
  }

  function heading(n, pos) {  // the robot's heading on arrival, degrees counter-clockwise from +x (picture's y up)
    if (n.pose && typeof n.pose.yaw === "number") return n.pose.yaw;
    const e = map.edges.get(n.node_id), a = e && pos.get(e.source), b = pos.get(n.node_id);
    if (a && b && (a[0] !== b[0] || a[1] !== b[1])) return Math.atan2(-(b[1] - a[1]), b[0] - a[0]) * 180 / Math.PI;
    return 90;
  }

  function drawMap(m) {
    m.drawn = true;
    const svg = $("map"), W = +svg.getAttribute("width"), H = +svg.getAttribute("height");
    const path = $("path").value, below = parseFloat($("uncertain").value);
    const paths = [...new Set(m.nodes.map((n) => n.path))].sort((a, b) => a - b);
    const sel = $("path");
    if (sel.options.length !== paths.length + 1) {
      sel.textContent = "";
      const all = document.createElement("option"); all.value = ""; all.textContent = "all paths (" + paths.length + ")"; sel.appendChild(all);
      for (const p of paths) { const o = document.createElement("option"); o.value = String(p); o.textContent = "path " + p; sel.appendChild(o); }
      sel.value = path;
    }
    const nodes = path === "" ? m.nodes : m.nodes.filter((n) => String(n.path) === path);
    const pos = layout(nodes, W, H);
    const r = nodes.length > 1500 ? 3 : nodes.length > 300 ? 5 : 8;
    const gE = $("edges"), gN = $("nodes"), gM = $("marks");
    gE.textContent = ""; gN.textContent = ""; gM.textContent = "";
    for (const n of nodes) {
      const e = m.edges.get(n.node_id), a = e && pos.get(e.source), b = pos.get(n.node_id);
      if (!a || !b) continue;
      const d = Math.hypot(b[0] - a[0], b[1] - a[1]);
      if (d < 1e-6) continue;
      const ux = (b[0] - a[0]) / d, uy = (b[1] - a[1]) / d, k = Math.min(r + 2, d / 2);
      el("line", { x1: a[0] + ux * k, y1: a[1] + uy * k, x2: b[0] - ux * k, y2: b[1] - uy * k, class: "edge",
                   stroke: "#999", "stroke-width": 1.2, "marker-end": "url(#edge-arrow)" }, gE);
    }
    let uncertain = 0, unknown = 0, turns = 0;
    for (const n of nodes) {
      const [x, y] = pos.get(n.node_id), unk = isUnknown(n);
      const c = el("circle", { cx: x, cy: y, r, class: "node" + (unk ? " unknown" : ""), "data-node": n.node_id,
                               fill: colour(unk ? "unknown" : n.label), stroke: n.recognized ? "#111" : "#fff",
                               "stroke-width": n.recognized ? 1.5 : 1 }, gN);
      c.addEventListener("mousemove", (ev) => tip(ev, n));
      c.addEventListener("mouseleave", () => { $("tip").hidden = true; });
      if (unk) {
        unknown++;
        el("text", { x, y: y + r * 0.45, "font-size": r * 1.3, "text-anchor": "middle", class: "unknown-mark",
                     "data-node": n.node_id, fill: "#333", "pointer-events": "none" }, gM).textContent = "?";
      } else if (n.score < below) {
        uncertain++;
        el("circle", { cx: x, cy: y, r: r + 3, fill: "none", stroke: "#ff6f00", "stroke-width": 1.5, "stroke-dasharray": "3,2",
                       class: "uncertain", "data-node": n.node_id, "pointer-events": "none" }, gM);
      }
      if (n.decision === "rotate" && typeof n.angle_deg === "number") {
        turns++;
        const h = (heading(n, pos) - n.angle_deg) * Math.PI / 180, L = r + 14;  // positive angle = clockwise
        el("line", { x1: x, y1: y, x2: x + L * Math.cos(h), y2: y - L * Math.sin(h), stroke: "#c2185b", "stroke-width": 2,
                     "marker-end": "url(#turn-arrow)", class: "turn", "data-node": n.node_id, "data-angle": n.angle_deg,
                     "pointer-events": "none" }, gM);
      }
    }
    if (m.pending && m.byId.size) {
      const last = m.nodes[m.nodes.length - 1], p = last && pos.get(last.node_id);
      if (p) el("text", { x: p[0] + r + 4, y: p[1] - r - 2, "font-size": 11, fill: "#c2185b", class: "pending" }, gM)
        .textContent = m.pending.node_id + " awaits a " + (m.pending.angle_deg > 0 ? "+" : "") + m.pending.angle_deg + " deg view";
    }
    $("mapinfo").textContent = nodes.length + " nodes shown of " + m.nodes.length + (m.dropped ? " (" + m.dropped + " oldest dropped)" : "") +
      "; " + turns + " turns, " + uncertain + " uncertain, " + unknown + " unknown";
    svg.dataset.nodes = String(nodes.length);
    drawLegend();
  }

  function drawLegend() {
    const lg = $("legend");
    lg.textContent = "";
    for (const lab of labels.concat(labels.includes("unknown") ? [] : ["unknown"])) {
      const chip = document.createElement("span"); chip.className = "chip"; chip.style.background = colour(lab);
      lg.appendChild(chip); lg.appendChild(document.createTextNode(lab));
    }
    lg.appendChild(document.createTextNode("  |  dark outline: classifier ran; dashed ring: uncertain; ?: unknown; red arrow: turn"));
  }

  function tip(ev, n) {
    const t = $("tip");
    t.textContent = "";
    const rows = [["node", n.node_id + " (#" + n.index + ", path " + n.path + ")"], ["label", n.label + " " + n.score.toFixed(3)],
                  ["decision", n.decision + (n.angle_deg === null || n.angle_deg === undefined ? "" : " " + (n.angle_deg > 0 ? "+" : "") + n.angle_deg + " deg")],
                  ["classifier", n.recognized ? "ran (" + n.classifier_runs + ")" : "inherited"]];
    if (n.pose) rows.push(["pose", n.pose.x.toFixed(2) + ", " + n.pose.y.toFixed(2) + ", " + n.pose.yaw.toFixed(0) + " deg"]);
    const probs = Object.entries(n.probs || {}).sort((a, b) => b[1] - a[1]).map(([k, v]) => k + " " + v.toFixed(2)).join(", ");
    rows.push(["probs", probs]);
    for (const kind of ["initial", "view"]) {
      const tm = n.timings_ms && n.timings_ms[kind];
      if (tm) rows.push([kind + " ms", Object.entries(tm).filter(([, v]) => v).map(([k, v]) => k + " " + v.toFixed(1)).join(", ")]);
    }
    if (!n.timings_ms) rows.push(["timings", "not kept (older than the stored answers)"]);
    const table = document.createElement("table");
    for (const [k, v] of rows) { const tr = document.createElement("tr"); td(tr, k, "muted"); td(tr, v); table.appendChild(tr); }
    t.appendChild(table);
    t.hidden = false;
    t.style.left = Math.min(ev.clientX + 14, innerWidth - 370) + "px";
    t.style.top = (ev.clientY + 14) + "px";
  }

  pollRobots();
})();
