// armsm view: one WebSocket to the process that runs the machine (or watches the cell).
// Text messages are status snapshots (JSON), binary messages JPEG frames. Nothing is fetched
// from anywhere but this server. window.armsmView holds what the page knows (tests read it).
"use strict";
(function () {
  const SEP = "_";
  const $ = (id) => document.getElementById(id);
  const params = new URLSearchParams(location.search);
  const token = params.get("token");
  const view = window.armsmView = {
    status: null, events: [], frames: 0, messages: 0, latencyMs: [], diagramFor: null,
    connected: false,
  };
  let frameUrl = null;
  let retry = 250;

  function text(id, value) { const el = $(id); if (el) el.textContent = value; }

  function connect() {
    const proto = location.protocol === "https:" ? "wss:" : "ws:";
    const ws = new WebSocket(`${proto}//${location.host}/ws`);
    ws.binaryType = "blob";
    ws.onopen = () => {
      retry = 250; view.connected = true; document.body.dataset.connected = "yes";
      text("link", "live");
    };
    ws.onclose = () => {
      view.connected = false; document.body.dataset.connected = "no";
      text("link", "disconnected — retrying");
      setTimeout(connect, retry); retry = Math.min(retry * 2, 5000);
    };
    let frameSeq = 0;
    ws.onmessage = (msg) => {
      if (typeof msg.data !== "string") { onFrame(msg.data, ws, frameSeq); return; }
      const doc = JSON.parse(msg.data);
      if (doc.type === "frame") frameSeq = doc.seq; else onStatus(doc);
    };
  }

  function onFrame(blob, ws, seq) {
    const url = URL.createObjectURL(blob);
    const img = $("camera");
    img.onload = () => {
      if (frameUrl && frameUrl !== url) URL.revokeObjectURL(frameUrl);
      frameUrl = url;
      if (ws.readyState === WebSocket.OPEN) ws.send(JSON.stringify({ ack: seq }));
    };
    img.src = url;
    img.classList.add("live");
    $("no-camera").style.display = "none";
    view.frames += 1;
    text("frame-info", `frame ${view.frames}`);
  }

  function onStatus(snap) {
    view.messages += 1;
    view.latencyMs.push(Date.now() - snap.sent_at * 1000);
    if (view.latencyMs.length > 200) view.latencyMs.shift();
    const s = view.status = snap.status;
    const now = Date.now();
    for (const ev of snap.events) { ev.received_ms = now; view.events.push(ev); }
    if (view.events.length > 500) view.events.splice(0, view.events.length - 500);
    document.body.dataset.state = s.state || "";
    text("title", s.title || "armsm");
    text("state", s.state || "…");
    const sem = $("semaphore");
    sem.dataset.color = s.semaphore || "";
    sem.textContent = "semaphore " + (s.semaphore || "?");
    text("why", s.why || "");
    text("machine-name", s.machine || "");
    text("t", s.t == null ? "–" : `${Number(s.t).toFixed(2)} s`);
    text("placed", String(s.placed || 0));
    text("pose", s.pose ? `x ${s.pose.x}  y ${s.pose.y}  z ${s.pose.z}  r ${s.pose.r}` : "–");
    text("note", s.note || "");
    $("track-row").style.display = s.track ? "" : "none";
    if (s.track) {
      const e = s.track.error_px;
      text("track", `tag ${s.track.target_id ?? "–"}, error ${e ? e.join(", ") + " px" : "–"}, ` +
        `depth ${s.track.depth_mm == null ? "–" : s.track.depth_mm + " mm"}`);
    }
    text("presence", (s.presence || []).map((p) => `${p.role} (${p.sender})`).join(", ") || "–");
    text("path", (s.path || []).join(" → "));
    plan(s); skipped(s); controls(s); events(snap);
    if (s.machine && view.diagramFor !== s.machine) loadDiagram(s.machine);
    highlight(s);
  }

  function plan(s) {
    const ol = $("plan"); ol.textContent = "";
    (s.plan || []).forEach((step, i) => {
      const li = document.createElement("li");
      const where = step.kind === "move" ? ` (${step.target.slice(0, 3).map((v) => v.toFixed(0)).join(", ")}) mm` : "";
      li.textContent = `${step.kind}${where} ${step.note || ""}`;
      if (s.step != null && i < s.step) li.className = "done";
      if (s.step === i && String(s.state || "").startsWith("executing")) li.className = "current";
      ol.appendChild(li);
    });
  }

  function skipped(s) {
    const ul = $("skipped"); ul.textContent = "";
    for (const k of s.skipped || []) {
      const li = document.createElement("li");
      li.textContent = `${k.color || ""} brick ${k.brick ?? ""}: ${k.reason || ""}`;
      ul.appendChild(li);
    }
  }

  let controlsShown = "";
  function controls(s) {
    const want = (s.controls || []).join(",");
    if (want === controlsShown) return;
    controlsShown = want;
    const span = $("controls"); span.textContent = "";
    for (const action of s.controls || []) {
      const b = document.createElement("button");
      b.className = action; b.id = `control-${action}`;
      b.textContent = action === "stop" ? "stop" : `semaphore ${action}`;
      b.onclick = () => control(action);
      span.appendChild(b);
    }
  }

  async function control(action) {
    const headers = { "Content-Type": "application/json" };
    if (token) headers["X-Armsm-Token"] = token;
    const r = await fetch("/api/control", { method: "POST", headers, body: JSON.stringify({ action }) });
    if (!r.ok) text("why", `control refused: ${await r.text()}`);
  }

  function events(snap) {
    const ol = $("events");
    for (const ev of snap.events) {
      const li = document.createElement("li");
      const t = Number(ev.time).toFixed(2).padStart(8);
      li.textContent = ev.kind === "transition"
        ? `${t} s  ${ev.from} → ${ev.to}  (${ev.trigger}${ev.reason ? ": " + ev.reason : ""})`
        : `${t} s  decided ${ev.trigger}: ${ev.reason}`;
      li.className = ev.kind + (ev.to === "fault" ? " fault" : "");
      ol.appendChild(li);
    }
    while (ol.children.length > 300) ol.removeChild(ol.firstChild);
    if (snap.events.length) ol.scrollTop = ol.scrollHeight;
    text("event-count", `${snap.events_total}`);
  }

  async function loadDiagram(name) {
    view.diagramFor = name;
    const r = await fetch(`/api/diagram.svg?machine=${encodeURIComponent(name)}`);
    const box = $("diagram");
    if (!r.ok) { box.innerHTML = `<p class="quiet">${await r.text()}</p>`; return; }
    box.innerHTML = await r.text();
    if (view.status) highlight(view.status);
  }

  function byId(id) { return document.getElementById(id); }

  function highlight(s) {
    const box = $("diagram");
    for (const el of box.querySelectorAll(".current, .visited, .taken")) {
      el.classList.remove("current", "visited", "taken");
    }
    for (const name of s.path || []) { const g = byId(`state:${name}`); if (g) g.classList.add("visited"); }
    for (const ev of view.events) {
      if (ev.kind !== "transition") continue;
      const g = byId(`edge:${ev.from}:${ev.trigger}`) || byId(`edge:any:${ev.trigger}`);
      if (g) g.classList.add("taken");
    }
    if (!s.state) return;
    const parts = s.state.split(SEP);
    for (let i = 1; i <= parts.length; i++) {
      const g = byId(`state:${parts.slice(0, i).join(SEP)}`);
      if (g) g.classList.add("current");
    }
  }

  connect();
})();
