// encircle ground station page: hand-written, no libraries, no network beyond its own server.
// Data: JSON over one WebSocket (/ws). "meta" once, "history" on connect and after a seek, "snap" at up to
// 20 Hz (the server keeps only the newest one per connection; each one is acknowledged once parsed).
// Drawing: requestAnimationFrame, only the newest snapshot, only when something changed.
// For tests and tools: window.__encircle_state (the state last drawn) and window.__encircle_perf.
"use strict";
(function () {
  const PALETTE = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#17becf", "#8c564b", "#e377c2",
    "#bcbd22", "#7f7f7f"];
  const RECON = "#444b55";
  const TRAIL_DT = 0.2, TRAIL_N = 100, SERIES_N = 3000, PLOT_WINDOW_S = 120;
  const $ = (id) => document.getElementById(id);
  const S = {
    ws: null, meta: null, snap: null, dirty: true, tableDue: 0, rows: [], trails: [], trailT: -1e9,
    series: { t: [], dmin: [], gerr: [] }, seriesT: -1e9, lastT: null,
    view: { cn: 0, ce: 0, s: 10, auto: true, init: false }, mouse: null, drag: null,
    geo: { inflight: false, want: null, text: "" }, reqs: {}, reqId: 0, local: [], received: 0,
    sliderDrag: false, seekSent: 0, selected: -1,
  };
  const perf = { draws: [], map: [], received: 0, drawn: 0 };
  window.__encircle_perf = perf;
  window.__encircle_state = null;

  const groupColor = (g) => (g < 0 ? RECON : PALETTE[g % PALETTE.length]);
  const fmt = (x, d) => (x === null || x === undefined || !isFinite(x) ? "–" : Number(x).toFixed(d));
  function niceStep(x) {
    const p = Math.pow(10, Math.floor(Math.log10(x)));
    const m = x / p;
    return (m <= 1 ? 1 : m <= 2 ? 2 : m <= 5 ? 5 : 10) * p;
  }

  // ------------------------------------------------------------------ connection
  function connect() {
    const proto = location.protocol === "https:" ? "wss:" : "ws:";
    const ws = new WebSocket(proto + "//" + location.host + "/ws");
    S.ws = ws;
    setConn("connecting", "connecting…");
    ws.onopen = () => setConn("open", "connected");
    ws.onclose = () => { setConn("closed", "disconnected"); S.ws = null; setTimeout(connect, 1000); };
    ws.onerror = () => {};
    ws.onmessage = (ev) => {
      let msg;
      try { msg = JSON.parse(ev.data); } catch (e) { return; }
      switch (msg.type) {
        case "snap":
          perf.received++;
          if (ws.readyState === 1) ws.send('{"op":"ack"}');
          onSnap(msg);
          break;
        case "meta": onMeta(msg); break;
        case "history": onHistory(msg); break;
        case "reply": onReply(msg); break;
        case "geo": onGeo(msg); break;
      }
    };
  }
  function send(obj) {
    if (S.ws && S.ws.readyState === 1) { S.ws.send(JSON.stringify(obj)); return true; }
    return false;
  }
  function setConn(state, text) {
    const c = $("conn");
    c.textContent = text;
    c.dataset.conn = state;
    c.className = "pill " + (state === "open" ? "on" : "off");
  }

  // ------------------------------------------------------------------ messages
  function onMeta(m) {
    S.meta = m;
    document.title = m.title;
    $("title").textContent = m.title;
    const replay = m.source === "replay";
    $("replaybar").hidden = !replay;
    $("controls").querySelectorAll("button.cmd, select, input").forEach((el) => { el.disabled = replay; });
    if (replay) {
      const sl = $("slider");
      sl.min = 0; sl.max = m.t_end; sl.step = m.period_s || 0.05;
    }
    const addr = $("address");
    addr.innerHTML = "";
    const opt = (v, t) => { const o = document.createElement("option"); o.value = v; o.textContent = t; addr.appendChild(o); };
    opt("all", "all agents");
    m.groups.forEach((g, gi) => opt("group=" + gi, "group " + g.id));
    m.ids.forEach((id, i) => opt("agent=" + i, "agent " + id + (m.roles[i] === "recon" ? " (recon)" : "")));
    const tg = $("target");
    tg.innerHTML = "";
    m.targets.forEach((id, j) => { const o = document.createElement("option"); o.value = j; o.textContent = id; tg.appendChild(o); });
    buildTable(m);
    S.trails = m.ids.map(() => []);
    S.series = { t: [], dmin: [], gerr: m.groups.map(() => []) };
    S.view.init = false;
    S.view.auto = true;
    S.dirty = true;
  }
  function onHistory(h) {
    if (!S.meta) return;
    S.trails = S.meta.ids.map((_, i) => (h.trails[i] || []).slice(-TRAIL_N));
    S.series = { t: h.t.slice(), dmin: h.dmin.slice(), gerr: S.meta.groups.map((_, g) => (h.group_err[g] || []).slice()) };
    const last = h.t.length ? h.t[h.t.length - 1] : -1e9;
    S.trailT = last; S.seriesT = last;
    S.dirty = true;
  }
  function onSnap(s) {
    if (!S.meta) { S.snap = s; return; }
    const t = s.t;
    if (t !== null && S.lastT !== null && t < S.lastT - 0.5) {  // time went back (replay): wait for the history
      S.trailT = -1e9; S.seriesT = -1e9;
      S.trails = S.meta.ids.map(() => []);
      S.series = { t: [], dmin: [], gerr: S.meta.groups.map(() => []) };
    }
    S.lastT = t;
    if (t !== null && t >= S.trailT + TRAIL_DT - 1e-6) {
      S.trailT = t;
      for (const a of s.agents) {
        if (a.n === null) continue;
        const tr = S.trails[a.i] || (S.trails[a.i] = []);
        tr.push([a.n, a.e]);
        if (tr.length > TRAIL_N) tr.splice(0, tr.length - TRAIL_N);
      }
    }
    if (t !== null && t >= S.seriesT + TRAIL_DT - 1e-6) {
      S.seriesT = t;
      S.series.t.push(t); S.series.dmin.push(s.dmin);
      s.groups.forEach((g, gi) => { (S.series.gerr[gi] || (S.series.gerr[gi] = [])).push(g.err_mean); });
      if (S.series.t.length > SERIES_N) {
        const k = S.series.t.length - SERIES_N;
        S.series.t.splice(0, k); S.series.dmin.splice(0, k); S.series.gerr.forEach((x) => x.splice(0, k));
      }
    }
    S.snap = s;
    S.dirty = true;
    renderTargets(s);
  }
  // fused target tracks and the reconnaissance agents' rate / latency (swarm/ground.py; no truth)
  function renderTargets(s) {
    const fill = (id, rows) => {
      const t = $(id); if (!t) return;
      t.hidden = rows.length === 0;
      const tb = t.querySelector("tbody"); tb.innerHTML = "";
      for (const r of rows) {
        const tr = document.createElement("tr");
        tr.dataset.key = r[0];
        r.forEach((c, k) => { const td = document.createElement("td"); td.textContent = c; if (k > 1) td.className = "num"; tr.appendChild(td); });
        if (r[1] === "lost") tr.className = "lost";
        tb.appendChild(tr);
      }
    };
    fill("tracks", (s.tracks || []).filter((x) => x.target !== null).map((x) => [
      x.target, x.status, x.age_s.toFixed(2), Math.sqrt(Math.max(0, x.cov[0] + x.cov[2])).toFixed(3), x.sources.join(" ")]));
    fill("recon", (s.recon || []).map((r) => [
      r.agent, r.rate_hz.toFixed(1),
      (r.latency_p50_s === null ? "–" : (1e3 * r.latency_p50_s).toFixed(0)) + " / " + (r.latency_p99_s === null ? "–" : (1e3 * r.latency_p99_s).toFixed(0))]));
  }
  function onReply(r) {
    const q = S.reqs[r.req];
    if (!q) return;
    delete S.reqs[r.req];
    q.done = true;
    if (r.ok) { q.cid = r.cid; q.status = "sent"; } else { q.status = "error"; q.error = r.error; }
    S.dirty = true; S.tableDue = 0;
  }
  function onGeo(g) {
    S.geo.inflight = false;
    S.geo.text = "lat " + g.lat.toFixed(7) + "°, lon " + g.lon.toFixed(7) + "°";
    updateHover();
    if (S.geo.want) { const w = S.geo.want; S.geo.want = null; askGeo(w[0], w[1]); }
  }

  // ------------------------------------------------------------------ commands
  function command(kind, address, extra) {
    const req = ++S.reqId;
    const body = Object.assign({ op: "command", req: req, kind: kind, address: address }, extra || {});
    const entry = { req: req, kind: kind.toUpperCase(), address: address, status: "sending", at: Date.now() };
    S.reqs[req] = entry;
    S.local.push(entry);
    if (S.local.length > 20) S.local.shift();
    if (!send(body)) { entry.status = "error"; entry.error = "not connected"; delete S.reqs[req]; }
    S.tableDue = 0; S.dirty = true;
  }
  function confirmThen(text, fn) {
    $("modal-text").textContent = text;
    $("modal").hidden = false;
    const done = (ok) => { $("modal").hidden = true; $("modal-ok").onclick = null; $("modal-cancel").onclick = null; if (ok) fn(); };
    $("modal-ok").onclick = () => done(true);
    $("modal-cancel").onclick = () => done(false);
  }
  function issue(kind, address) {
    const extra = {};
    if (kind === "lock") extra.target = Number($("target").value || 0);
    if (kind === "formation") extra.formation = { name: $("formation").value, params: { radius_m: Number($("radius").value) } };
    if (address === "all" && (kind === "land" || kind === "return")) {
      confirmThen(kind.toUpperCase() + " every agent of the swarm?", () => command(kind, address, Object.assign(extra, { confirm: true })));
    } else {
      command(kind, address, extra);
    }
  }
  function wireControls() {
    document.querySelectorAll("#controls button.cmd").forEach((b) => {
      b.addEventListener("click", () => issue(b.dataset.kind, $("address").value));
    });
    $("fit").addEventListener("click", () => { S.view.auto = true; S.view.init = false; S.dirty = true; });
    ["show-trails", "show-slots", "show-labels"].forEach((id) => $(id).addEventListener("change", () => { S.dirty = true; }));
    $("play").addEventListener("click", () => {
      const playing = $("play").dataset.playing === "true";
      send({ op: playing ? "pause" : "play" });
    });
    $("speed").addEventListener("change", () => send({ op: "speed", speed: Number($("speed").value) }));
    const sl = $("slider");
    sl.addEventListener("pointerdown", () => { S.sliderDrag = true; });
    sl.addEventListener("input", () => {
      S.sliderDrag = true;
      const now = performance.now();
      if (now - S.seekSent > 50) { S.seekSent = now; send({ op: "seek", t: Number(sl.value) }); }
      $("rtime").textContent = fmt(Number(sl.value), 2) + " / " + fmt(S.meta ? S.meta.t_end : 0, 2) + " s";
    });
    sl.addEventListener("change", () => { send({ op: "seek", t: Number(sl.value) }); S.sliderDrag = false; });
    sl.addEventListener("pointerup", () => { S.sliderDrag = false; });
  }

  // ------------------------------------------------------------------ table
  function buildTable(m) {
    const tb = document.querySelector("#agents tbody");
    tb.innerHTML = "";
    S.rows = m.ids.map((id, i) => {
      const tr = document.createElement("tr");
      tr.dataset.agent = id;
      tr.dataset.i = i;
      const g = m.group_of[i];
      const cells = {};
      const td = (cls, text) => { const c = document.createElement("td"); c.className = cls; if (text !== undefined) c.textContent = text; tr.appendChild(c); return c; };
      const c0 = td("id");
      const sw = document.createElement("span"); sw.className = "sw"; sw.style.background = groupColor(g);
      c0.appendChild(sw); c0.appendChild(document.createTextNode(id));
      td("role", m.roles[i]);
      td("group", g >= 0 ? m.groups[g].id : "–");
      cells.mode = td("mode");
      cells.link = td("link num");
      cells.speed = td("speed num");
      cells.err = td("err num");
      cells.rej = td("rej num");
      cells.fc = td("fc");
      const act = td("act");
      if (m.source !== "replay") {
        [["land", "land"], ["return", "ret"], ["lock", "lock"]].forEach(([k, label]) => {
          const b = document.createElement("button");
          b.className = "small cmd-" + k; b.textContent = label; b.title = k + " " + id;
          b.addEventListener("click", (ev) => { ev.stopPropagation(); issue(k, "agent=" + i); });
          act.appendChild(b);
        });
      }
      tr.addEventListener("click", () => {
        S.selected = S.selected === i ? -1 : i;
        if (S.selected >= 0) $("address").value = "agent=" + i;
        S.tableDue = 0; S.dirty = true;
      });
      tb.appendChild(tr);
      return { tr: tr, cells: cells, cache: {} };
    });
  }
  function setCell(row, key, text, title) {
    if (row.cache[key] !== text) { row.cache[key] = text; row.cells[key].textContent = text; }
    if (title !== undefined && row.cache[key + "_t"] !== title) { row.cache[key + "_t"] = title; row.cells[key].title = title; }
  }
  function updateTable(s) {
    for (const a of s.agents) {
      const row = S.rows[a.i];
      if (!row) continue;
      if (row.tr.dataset.state !== a.state) row.tr.dataset.state = a.state;
      if (row.tr.dataset.mode !== a.mode) row.tr.dataset.mode = a.mode;
      const sel = S.selected === a.i;
      if (row.tr.classList.contains("sel") !== sel) row.tr.classList.toggle("sel", sel);
      setCell(row, "mode", a.state, "wire mode " + a.mode);
      setCell(row, "link", fmt(a.link_age, 2));
      setCell(row, "speed", fmt(a.speed, 2));
      setCell(row, "err", fmt(a.err, 2));
      const rej = Object.entries(a.rej || {}).map(([k, v]) => k + ": " + v).join(", ");
      setCell(row, "rej", String(a.rej_total || 0), rej || "no rejected messages");
      const v = a.vehicle;
      if (v) {
        const txt = v.mode + (v.armed ? " armed" : " disarmed") + (v.ekf_ok ? "" : " EKF!") + (v.commanding ? "" : " (not ours)") +
          " " + Math.round(100 * v.link_quality) + "%";
        setCell(row, "fc", txt, v.autopilot + ": mode " + v.mode + ", " + (v.armed ? "armed" : "disarmed") + ", EKF " +
          (v.ekf_ok ? "healthy" : "NOT healthy") + ", link quality " + Math.round(100 * v.link_quality) + " %, state age " +
          fmt(v.state_age_s, 2) + " s" + (v.commanding ? "" : "; the agent no longer commands it"));
      } else {
        setCell(row, "fc", "–", "simulated vehicle");
      }
    }
    // command log: the server's view (acks) + local requests not yet known to the server
    const items = [];
    const known = new Set();
    for (const c of s.commands || []) {
      known.add(c.cid);
      const acks = Object.entries(c.acks || {}).map(([k, v]) => k + ":" + v).join(" ");
      let text = "#" + c.cid + " " + c.kind + " " + c.address + " → " + c.status;
      if (acks) text += " (" + acks + ")";
      if (c.latency_s !== null && c.latency_s !== undefined) text += " " + Math.round(c.latency_s * 1000) + " ms";
      if (c.attempts > 1) text += ", " + c.attempts + " tries";
      if (c.status === "pending" && c.expect && c.expect.length) text += " waiting for " + c.expect.filter((x) => !(x in (c.acks || {}))).join(" ");
      items.push({ key: "c" + c.cid, cid: c.cid, status: c.status, text: text });
    }
    for (const q of S.local) {
      if (q.cid !== undefined && known.has(q.cid)) continue;
      if (q.status === "sent" && Date.now() - q.at > 30000) continue;
      items.push({ key: "r" + q.req, status: q.status === "error" ? "error" : "pending",
        text: q.kind + " " + q.address + " → " + (q.status === "error" ? "refused: " + q.error : q.status) });
    }
    const ol = $("cmdlog");
    const sig = items.map((x) => x.key + x.status + x.text).join("|");
    if (ol.dataset.sig !== sig) {
      ol.dataset.sig = sig;
      ol.innerHTML = "";
      for (const it of items.slice(-12).reverse()) {
        const li = document.createElement("li");
        li.className = it.status; li.dataset.status = it.status;
        if (it.cid !== undefined) li.dataset.cid = it.cid;
        li.textContent = it.text;
        ol.appendChild(li);
      }
    }
    // summary line
    const counts = {};
    for (const a of s.agents) counts[a.state] = (counts[a.state] || 0) + 1;
    $("summary").textContent = Object.entries(counts).map(([k, v]) => v + " " + k).join(", ") +
      (s.dmin !== null ? "  ·  min pair " + fmt(s.dmin, 2) + " m" : "");
  }

  // ------------------------------------------------------------------ alarms (ground station: takeover, storm, sequence jump)
  function updateAlarms(s) {
    const box = $("alarms");
    const list = s.alarms || [];
    const sig = list.map((a) => a.kind + a.agent + a.t).join("|");
    if (box.dataset.sig === sig) return;
    box.dataset.sig = sig;
    box.innerHTML = "";
    for (const a of list.slice().reverse()) {
      const d = document.createElement("div");
      d.dataset.kind = a.kind;
      d.textContent = "ALARM " + a.kind.replace(/_/g, " ") + (a.agent ? " · " + a.agent : "") +
        (a.t !== null ? " · t = " + fmt(a.t, 2) + " s" : "") + (a.detail ? " · " + a.detail : "");
      box.appendChild(d);
    }
    box.hidden = list.length === 0;
  }

  // ------------------------------------------------------------------ map
  function canvasFit(cv) {
    const r = cv.getBoundingClientRect();
    const dpr = window.devicePixelRatio || 1;
    const w = Math.max(1, Math.round(r.width * dpr)), h = Math.max(1, Math.round(r.height * dpr));
    if (cv.width !== w || cv.height !== h) { cv.width = w; cv.height = h; }
    const ctx = cv.getContext("2d");
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    return { ctx: ctx, W: r.width, H: r.height };
  }
  function fitTarget(s, W, H) {
    let n0 = Infinity, n1 = -Infinity, e0 = Infinity, e1 = -Infinity;
    const add = (n, e) => { if (n === null || e === null) return; n0 = Math.min(n0, n); n1 = Math.max(n1, n); e0 = Math.min(e0, e); e1 = Math.max(e1, e); };
    for (const a of s.agents) { add(a.n, a.e); if (a.slot) add(a.slot[0], a.slot[1]); }
    for (const t of s.targets || []) if (t) add(t.n, t.e);
    for (const e of s.estimates || []) add(e.n, e.e);
    if (!isFinite(n0) && S.meta) for (const p of S.meta.start) add(p[0], p[1]);
    if (!isFinite(n0)) return null;
    // metres of margin around the swarm, and pixels for the overlays (top: tools, bottom: scale bar, replay bar)
    const pad = 3, top = 34, bottom = S.meta && S.meta.source === "replay" ? 84 : 44, side = 20;
    const spanN = Math.max(10, n1 - n0 + 2 * pad), spanE = Math.max(10, e1 - e0 + 2 * pad);
    const sc = Math.min((W - 2 * side) / spanE, Math.max(20, H - top - bottom) / spanN);
    // centre the box in the free area: shift north by half the bottom/top difference
    return { cn: (n0 + n1) / 2 - (bottom - top) / 2 / sc, ce: (e0 + e1) / 2, s: sc };
  }
  const toX = (e, W) => W / 2 + (e - S.view.ce) * S.view.s;
  const toY = (n, H) => H / 2 - (n - S.view.cn) * S.view.s;

  function drawMap(s) {
    const { ctx, W, H } = canvasFit($("map"));
    const v = S.view;
    if (v.auto) {
      const f = fitTarget(s, W, H);
      if (f) {
        if (!v.init) { v.cn = f.cn; v.ce = f.ce; v.s = f.s; v.init = true; } else {
          const k = 0.12;
          v.cn += (f.cn - v.cn) * k; v.ce += (f.ce - v.ce) * k;
          // zoom out at once, zoom in slowly
          v.s = f.s < v.s ? f.s : v.s + (f.s - v.s) * 0.04;
        }
      }
    }
    ctx.clearRect(0, 0, W, H);
    ctx.fillStyle = "#fbfcfd"; ctx.fillRect(0, 0, W, H);
    // grid
    const step = niceStep(70 / v.s);
    ctx.strokeStyle = "#e6e9ed"; ctx.lineWidth = 1; ctx.fillStyle = "#9aa4ae"; ctx.font = "10px system-ui, sans-serif";
    const eMin = v.ce - W / 2 / v.s, eMax = v.ce + W / 2 / v.s, nMin = v.cn - H / 2 / v.s, nMax = v.cn + H / 2 / v.s;
    ctx.beginPath();
    for (let e = Math.ceil(eMin / step) * step; e <= eMax; e += step) { const x = Math.round(toX(e, W)) + 0.5; ctx.moveTo(x, 0); ctx.lineTo(x, H); }
    for (let n = Math.ceil(nMin / step) * step; n <= nMax; n += step) { const y = Math.round(toY(n, H)) + 0.5; ctx.moveTo(0, y); ctx.lineTo(W, y); }
    ctx.stroke();
    ctx.textAlign = "left"; ctx.textBaseline = "top";
    for (let e = Math.ceil(eMin / step) * step; e <= eMax; e += step) ctx.fillText("E " + +e.toFixed(6), toX(e, W) + 2, H - 14);
    ctx.textBaseline = "bottom";
    for (let n = Math.ceil(nMin / step) * step; n <= nMax; n += step) ctx.fillText("N " + +n.toFixed(6), 2, toY(n, H) - 1);
    // origin (ground station)
    const ox = toX(0, W), oy = toY(0, H);
    ctx.strokeStyle = "#8a96a3"; ctx.lineWidth = 1.2;
    ctx.strokeRect(ox - 4, oy - 4, 8, 8);
    ctx.fillStyle = "#8a96a3"; ctx.textAlign = "left"; ctx.textBaseline = "top"; ctx.fillText("GS", ox + 6, oy + 3);
    const m = S.meta;
    const agents = s.agents;
    const showTrails = $("show-trails").checked, showSlots = $("show-slots").checked, showLabels = $("show-labels").checked;
    // trails
    if (showTrails) {
      ctx.lineWidth = 1.3;
      for (let i = 0; i < S.trails.length; i++) {
        const tr = S.trails[i];
        if (!tr || tr.length < 2) continue;
        ctx.strokeStyle = groupColor(m.group_of[i]); ctx.globalAlpha = 0.45;
        ctx.beginPath();
        ctx.moveTo(toX(tr[0][1], W), toY(tr[0][0], H));
        for (let k = 1; k < tr.length; k++) ctx.lineTo(toX(tr[k][1], W), toY(tr[k][0], H));
        const a = agents[i];
        if (a && a.n !== null) ctx.lineTo(toX(a.e, W), toY(a.n, H));
        ctx.stroke();
      }
      ctx.globalAlpha = 1;
    }
    // targets (true) and estimates (95 % ellipse of the position covariance)
    (s.targets || []).forEach((t) => {
      if (!t) return;
      const x = toX(t.e, W), y = toY(t.n, H);
      ctx.fillStyle = "#222"; ctx.beginPath();
      ctx.moveTo(x, y - 8); ctx.lineTo(x + 7, y); ctx.lineTo(x, y + 8); ctx.lineTo(x - 7, y); ctx.closePath(); ctx.fill();
      if (showLabels) { ctx.fillStyle = "#222"; ctx.font = "bold 11px system-ui, sans-serif"; ctx.textAlign = "left"; ctx.textBaseline = "middle"; ctx.fillText(t.id, x + 9, y); }
    });
    for (const es of s.estimates || []) {
      const x = toX(es.e, W), y = toY(es.n, H);
      const [snn, sne, see] = es.cov.map((c) => c || 0);
      const tr = snn + see, det = snn * see - sne * sne;
      const l1 = tr / 2 + Math.sqrt(Math.max(0, tr * tr / 4 - det)), l2 = Math.max(0, tr - l1);
      const k95 = Math.sqrt(5.991);
      // major axis angle in (n, e); on screen x = e, y = -n
      const ang = 0.5 * Math.atan2(2 * sne, snn - see);  // from north towards east
      const rx = k95 * Math.sqrt(l1) * v.s, ry = k95 * Math.sqrt(l2) * v.s;
      ctx.strokeStyle = "#e07b00"; ctx.lineWidth = 1.4; ctx.fillStyle = "rgba(224,123,0,0.12)";
      if (rx > 0.5) {
        ctx.beginPath(); ctx.ellipse(x, y, rx, Math.max(ry, 0.5), ang - Math.PI / 2, 0, 2 * Math.PI); ctx.fill(); ctx.stroke();
      }
      ctx.beginPath(); ctx.moveTo(x - 5, y - 5); ctx.lineTo(x + 5, y + 5); ctx.moveTo(x + 5, y - 5); ctx.lineTo(x - 5, y + 5); ctx.stroke();
    }
    // fused tracks: 95 % ellipse of the fused position covariance (dashed; red when lost)
    for (const tk of s.tracks || []) {
      const x = toX(tk.e, W), y = toY(tk.n, H);
      const [snn, sne, see] = tk.cov.map((c) => c || 0);
      const tr = snn + see, det = snn * see - sne * sne;
      const l1 = tr / 2 + Math.sqrt(Math.max(0, tr * tr / 4 - det)), l2 = Math.max(0, tr - l1);
      const k95 = Math.sqrt(5.991), ang = 0.5 * Math.atan2(2 * sne, snn - see);
      ctx.setLineDash([4, 3]); ctx.lineWidth = 1.4; ctx.strokeStyle = tk.status === "lost" ? "#c62828" : "#6a1b9a";
      ctx.beginPath(); ctx.ellipse(x, y, Math.max(k95 * Math.sqrt(l1) * v.s, 3), Math.max(k95 * Math.sqrt(l2) * v.s, 3), ang - Math.PI / 2, 0, 2 * Math.PI); ctx.stroke();
      ctx.setLineDash([]);
      if (showLabels && tk.target) { ctx.fillStyle = ctx.strokeStyle; ctx.font = "11px system-ui, sans-serif"; ctx.textAlign = "left"; ctx.textBaseline = "top"; ctx.fillText(tk.target + (tk.status === "lost" ? " lost" : ""), x + 9, y + 4); }
    }
    // slots
    if (showSlots) {
      ctx.lineWidth = 1;
      for (const a of agents) {
        if (!a.slot) continue;
        const c = groupColor(m.group_of[a.i]);
        const sx = toX(a.slot[1], W), sy = toY(a.slot[0], H);
        ctx.strokeStyle = c;
        ctx.strokeRect(sx - 3.5, sy - 3.5, 7, 7);
        if (a.n !== null) {
          ctx.setLineDash([2, 3]); ctx.beginPath(); ctx.moveTo(sx, sy); ctx.lineTo(toX(a.e, W), toY(a.n, H)); ctx.stroke(); ctx.setLineDash([]);
        }
      }
    }
    // Rs circles of agents closer than Rc to another
    ctx.setLineDash([4, 3]); ctx.strokeStyle = "#d62728"; ctx.lineWidth = 1.2;
    for (const a of agents) {
      if (!a.close || a.n === null || a.state === "lost") continue;
      ctx.beginPath(); ctx.arc(toX(a.e, W), toY(a.n, H), m.Rs_m * v.s, 0, 2 * Math.PI); ctx.stroke();
    }
    ctx.setLineDash([]);
    // agents (names of flying hunters only while they do not pile up: few agents or zoomed in)
    const crowdOk = agents.length <= 40 || v.s >= 12;
    for (const a of agents) {
      if (a.n === null) continue;
      const x = toX(a.e, W), y = toY(a.n, H);
      const c = a.state === "lost" ? "#9aa0a6" : groupColor(m.group_of[a.i]);
      const recon = m.roles[a.i] === "recon";
      // velocity tick (1 s ahead)
      if (a.vn !== null && a.state !== "lost") {
        ctx.strokeStyle = c; ctx.lineWidth = 1.5; ctx.beginPath(); ctx.moveTo(x, y);
        ctx.lineTo(x + a.ve * v.s, y - a.vn * v.s); ctx.stroke();
      }
      ctx.beginPath();
      if (recon) { ctx.moveTo(x, y - 8); ctx.lineTo(x + 7, y + 6); ctx.lineTo(x - 7, y + 6); ctx.closePath(); } else ctx.arc(x, y, 6, 0, 2 * Math.PI);
      const hollow = a.state === "landing" || a.state === "landed";
      ctx.fillStyle = hollow ? "#fff" : c; ctx.fill();
      ctx.lineWidth = S.selected === a.i ? 3 : 1.3; ctx.strokeStyle = hollow ? c : "#1d232a"; ctx.stroke();
      if (a.state === "lost") {
        ctx.strokeStyle = "#b43c3c"; ctx.lineWidth = 2; ctx.beginPath();
        ctx.moveTo(x - 6, y - 6); ctx.lineTo(x + 6, y + 6); ctx.moveTo(x + 6, y - 6); ctx.lineTo(x - 6, y + 6); ctx.stroke();
      }
      if (showLabels && (crowdOk || recon || a.state !== "flying" || S.selected === a.i)) {
        ctx.fillStyle = "#1d232a"; ctx.font = "11px system-ui, sans-serif"; ctx.textAlign = "left"; ctx.textBaseline = "bottom";
        ctx.fillText(m.ids[a.i] + (a.state !== "flying" ? " · " + a.state : ""), x + 8, y - 4);
      }
    }
    // north arrow
    ctx.fillStyle = "#1d232a"; ctx.strokeStyle = "#1d232a"; ctx.lineWidth = 1.5;
    const nx = W - 24, ny = 58;
    ctx.beginPath(); ctx.moveTo(nx, ny - 16); ctx.lineTo(nx + 6, ny); ctx.lineTo(nx - 6, ny); ctx.closePath(); ctx.fill();
    ctx.font = "bold 12px system-ui, sans-serif"; ctx.textAlign = "center"; ctx.textBaseline = "top"; ctx.fillText("N", nx, ny + 2);
    // scale bar
    const len = niceStep(W / 6 / v.s), px = len * v.s;
    const bx = 44, by = H - (S.meta && S.meta.source === "replay" ? 64 : 24);
    ctx.fillStyle = "rgba(255,255,255,0.85)"; ctx.fillRect(bx - 6, by - 18, px + 60, 26);
    ctx.strokeStyle = "#1d232a"; ctx.lineWidth = 2; ctx.beginPath();
    ctx.moveTo(bx, by - 5); ctx.lineTo(bx, by); ctx.lineTo(bx + px, by); ctx.lineTo(bx + px, by - 5); ctx.stroke();
    ctx.fillStyle = "#1d232a"; ctx.font = "11px system-ui, sans-serif"; ctx.textAlign = "left"; ctx.textBaseline = "bottom";
    ctx.fillText(+len.toPrecision(3) + " m", bx + px + 6, by + 2);
    if (S.mouse) drawTooltip(s, W, H);
  }
  function nearestAgent(s, W, H) {
    if (!S.mouse) return null;
    let best = null, bd = 12;
    for (const a of s.agents) {
      if (a.n === null) continue;
      const d = Math.hypot(toX(a.e, W) - S.mouse.x, toY(a.n, H) - S.mouse.y);
      if (d < bd) { bd = d; best = a; }
    }
    return best;
  }
  function drawTooltip(s, W, H) {
    const a = nearestAgent(s, W, H), tip = $("tooltip");
    if (!a) { tip.hidden = true; return; }
    const m = S.meta;
    const g = m.group_of[a.i];
    tip.textContent = m.ids[a.i] + " (" + m.roles[a.i] + (g >= 0 ? ", " + m.groups[g].id : "") + ")\n" + a.state + " [" + a.mode + "]\n" +
      "N " + fmt(a.n, 2) + "  E " + fmt(a.e, 2) + "  alt " + fmt(a.alt, 2) + " m\nspeed " + fmt(a.speed, 2) + " m/s  err " + fmt(a.err, 2) + " m";
    tip.hidden = false;
    tip.style.left = Math.min(W - 190, S.mouse.x + 14) + "px";
    tip.style.top = Math.min(H - 80, S.mouse.y + 14) + "px";
  }
  function askGeo(n, e) {
    if (S.geo.inflight) { S.geo.want = [n, e]; return; }
    if (send({ op: "geo", n: n, e: e, req: 0 })) S.geo.inflight = true;
  }
  function updateHover() {
    if (!S.mouse) { $("hover").textContent = "–"; return; }
    $("hover").textContent = "N " + S.mouse.n.toFixed(2) + " m, E " + S.mouse.e.toFixed(2) + " m" + (S.geo.text ? "  ·  " + S.geo.text : "");
  }
  function wireMap() {
    const cv = $("map");
    cv.addEventListener("mousemove", (ev) => {
      const r = cv.getBoundingClientRect();
      const x = ev.clientX - r.left, y = ev.clientY - r.top;
      if (S.drag) {
        S.view.ce -= (x - S.drag.x) / S.view.s; S.view.cn += (y - S.drag.y) / S.view.s;
        S.drag = { x: x, y: y };
      }
      const e = S.view.ce + (x - r.width / 2) / S.view.s, n = S.view.cn - (y - r.height / 2) / S.view.s;
      S.mouse = { x: x, y: y, n: n, e: e };
      askGeo(n, e);
      updateHover();
      S.dirty = true;
    });
    cv.addEventListener("mouseleave", () => { S.mouse = null; S.drag = null; $("tooltip").hidden = true; updateHover(); S.dirty = true; });
    cv.addEventListener("mousedown", (ev) => { const r = cv.getBoundingClientRect(); S.drag = { x: ev.clientX - r.left, y: ev.clientY - r.top }; S.view.auto = false; });
    window.addEventListener("mouseup", () => { S.drag = null; });
    cv.addEventListener("wheel", (ev) => {
      ev.preventDefault();
      const r = cv.getBoundingClientRect();
      const x = ev.clientX - r.left, y = ev.clientY - r.top;
      const e = S.view.ce + (x - r.width / 2) / S.view.s, n = S.view.cn - (y - r.height / 2) / S.view.s;
      const k = Math.exp(-ev.deltaY * 0.0015);
      S.view.s = Math.min(500, Math.max(0.05, S.view.s * k));
      S.view.ce = e - (x - r.width / 2) / S.view.s; S.view.cn = n + (y - r.height / 2) / S.view.s;
      S.view.auto = false; S.dirty = true;
    }, { passive: false });
    window.addEventListener("resize", () => { S.dirty = true; });
  }

  // ------------------------------------------------------------------ plots
  function drawPlot(id, t, lines, hlines) {
    const { ctx, W, H } = canvasFit($(id));
    ctx.clearRect(0, 0, W, H);
    const L = 36, R = 8, T = 6, B = 16;
    const n = t.length;
    ctx.strokeStyle = "#c9d0d7"; ctx.lineWidth = 1; ctx.strokeRect(L + 0.5, T + 0.5, W - L - R, H - T - B);
    if (n < 1) return;
    const t1 = t[n - 1], t0 = Math.max(t[0], t1 - PLOT_WINDOW_S);
    let k0 = 0;
    while (k0 < n - 1 && t[k0] < t0) k0++;
    let ymax = 0;
    for (const ln of lines) for (let k = k0; k < n; k++) { const y = ln.y[k]; if (y !== null && y !== undefined && isFinite(y)) ymax = Math.max(ymax, y); }
    for (const h of hlines || []) ymax = Math.max(ymax, h.y * 1.15);
    ymax = ymax > 0 ? ymax * 1.1 : 1;
    const tspan = Math.max(1, t1 - t0);
    const X = (tt) => L + (tt - t0) / tspan * (W - L - R), Y = (y) => T + (1 - y / ymax) * (H - T - B);
    ctx.fillStyle = "#7d8a97"; ctx.font = "10px system-ui, sans-serif";
    const ys = niceStep(ymax / 4);
    ctx.textAlign = "right"; ctx.textBaseline = "middle";
    ctx.strokeStyle = "#eef0f3";
    for (let y = 0; y <= ymax; y += ys) { ctx.fillText(+y.toPrecision(3), L - 3, Y(y)); ctx.beginPath(); ctx.moveTo(L, Y(y)); ctx.lineTo(W - R, Y(y)); ctx.stroke(); }
    const ts = niceStep(tspan / 6);
    ctx.textAlign = "center"; ctx.textBaseline = "top";
    for (let x = Math.ceil(t0 / ts) * ts; x <= t1; x += ts) ctx.fillText(+x.toFixed(3) + " s", X(x), H - B + 2);
    for (const h of hlines || []) {
      ctx.strokeStyle = h.color; ctx.setLineDash([4, 3]); ctx.beginPath(); ctx.moveTo(L, Y(h.y)); ctx.lineTo(W - R, Y(h.y)); ctx.stroke();
      ctx.setLineDash([]); ctx.fillStyle = h.color; ctx.textAlign = "left"; ctx.textBaseline = "bottom"; ctx.fillText(h.label, L + 4, Y(h.y) - 1);
    }
    lines.forEach((ln, li) => {
      ctx.strokeStyle = ln.color; ctx.lineWidth = 1.5; ctx.beginPath();
      let pen = false;
      for (let k = k0; k < n; k++) {
        const y = ln.y[k];
        if (y === null || y === undefined || !isFinite(y)) { pen = false; continue; }
        if (!pen) { ctx.moveTo(X(t[k]), Y(Math.min(y, ymax))); pen = true; } else ctx.lineTo(X(t[k]), Y(Math.min(y, ymax)));
      }
      ctx.stroke();
      if (ln.label) { ctx.fillStyle = ln.color; ctx.textAlign = "right"; ctx.textBaseline = "top"; ctx.fillText(ln.label, W - R - 4 - 40 * (lines.length - 1 - li), T + 2); }
    });
  }
  function drawPlots() {
    const m = S.meta, se = S.series;
    drawPlot("plot-dist", se.t, [{ y: se.dmin, color: "#1d2b3a" }],
      [{ y: m.Rs_m, color: "#d62728", label: "Rs " + m.Rs_m + " m" }, { y: m.Rc_m, color: "#8a96a3", label: "Rc " + m.Rc_m + " m" }]);
    drawPlot("plot-err", se.t, m.groups.map((g, gi) => ({ y: se.gerr[gi] || [], color: groupColor(gi), label: g.id })), []);
  }

  // ------------------------------------------------------------------ frame loop
  function expose(s, ms) {
    const m = S.meta;
    window.__encircle_state = {
      seq: s.seq, t: s.t, source: m.source, drawn_at: performance.now(), frame_ms: ms, replay: s.replay || null,
      agents: s.agents.map((a) => ({ id: m.ids[a.i], i: a.i, n: a.n, e: a.e, alt: a.alt, state: a.state, mode: a.mode,
        link_age: a.link_age, err: a.err })),
      commands: s.commands || [], dmin: s.dmin, alarms: s.alarms || [],
      view: { cn: S.view.cn, ce: S.view.ce, px_per_m: S.view.s },  // screen x = W/2 + (e - ce) s, y = H/2 - (n - cn) s
    };
  }
  function frame() {
    requestAnimationFrame(frame);
    if (S.tablePending && performance.now() >= S.tableDue) S.dirty = true;
    if (!S.dirty || !S.meta || !S.snap) return;
    S.dirty = false;
    const s = S.snap;
    const t0 = performance.now();
    drawMap(s);
    const t1 = performance.now();
    drawPlots();
    const now = performance.now();
    if (now >= S.tableDue) { updateTable(s); S.tableDue = now + 100; S.tablePending = false; } else S.tablePending = true;
    updateAlarms(s);
    $("clock").textContent = "t = " + (s.t === null ? "waiting for start" : fmt(s.t, 2) + " s");
    if (s.replay) {
      const pl = $("play");
      const p = s.replay.playing ? "true" : "false";
      if (pl.dataset.playing !== p) { pl.dataset.playing = p; pl.textContent = s.replay.playing ? "pause" : "play"; }
      if (!S.sliderDrag) { $("slider").value = s.replay.t; $("rtime").textContent = fmt(s.replay.t, 2) + " / " + fmt(s.replay.t_end, 2) + " s"; }
    }
    const ms = performance.now() - t0;
    perf.draws.push(ms); perf.map.push(t1 - t0); perf.drawn++;
    if (perf.draws.length > 4000) { perf.draws.splice(0, 2000); perf.map.splice(0, 2000); }
    expose(s, ms);
  }

  wireControls();
  wireMap();
  connect();
  requestAnimationFrame(frame);
})();
