// ar-relight view: the object relit inside its map, turned with the mouse and the keyboard.
// The picture is the server's own render (an MJPEG stream); this page only sends the turn
// (the "orbit" control: the change since its last post, one post in flight at a time) and
// shows the stats the server pushes over the WebSocket, which reconnects with backoff.
"use strict";
(() => {
  const DEG_PER_PX = 0.4;   // a drag across a 640-pixel picture turns it 256°
  const KEY_DEG = 10;       // one arrow key press
  const KEY_ZOOM = 1.15;    // one +/− press
  const WHEEL_ZOOM = 1.1;   // per 100 units of wheel
  const BACKOFF_MIN_MS = 250, BACKOFF_MAX_MS = 4000;

  const el = Object.fromEntries(["conn", "banner", "stage", "stream", "stream-wait",
    "lighting-version", "lighting-map", "lighting-detail", "view-angles", "view-timing",
    "view-object", "controls", "control-error"].map((id) => [id.replace(/-(.)/g,
      (_, c) => c.toUpperCase()), document.getElementById(id)]));
  let orbitName = null;
  let pending = { yaw: 0, pitch: 0, zoom: 1 };
  let inFlight = false;
  let backoff = BACKOFF_MIN_MS;

  function setText(node, text) { if (node.textContent !== text) node.textContent = text; }
  function fmt(v, digits) { return typeof v === "number" ? v.toFixed(digits) : "–"; }

  function showError(message) {
    setText(el.controlError, message);
    el.controlError.hidden = !message;
  }

  async function post(name, value) {
    try {
      const r = await fetch("/api/control", {
        method: "POST", headers: { "Content-Type": "application/json" },
        body: JSON.stringify({ name, value }),
      });
      let body = null;
      try { body = await r.json(); } catch (_) { /* reported by the status */ }
      showError(r.ok ? "" : (body && body.error) || `${name}: ${r.status}`);
    } catch (_) {
      showError(`${name}: cannot reach the viewer server`);
    }
  }

  // ------------------------------------------------------------------ the turn
  function turn(yaw, pitch, zoom) {
    if (orbitName === null) return;
    pending.yaw += yaw;
    pending.pitch += pitch;
    pending.zoom *= zoom;
    flush();
  }

  async function flush() {
    if (inFlight || (pending.yaw === 0 && pending.pitch === 0 && pending.zoom === 1)) return;
    const value = {
      yaw: Math.max(-360, Math.min(360, pending.yaw)),
      pitch: Math.max(-360, Math.min(360, pending.pitch)),
      zoom: Math.max(0.1, Math.min(10, pending.zoom)),
    };
    pending = { yaw: 0, pitch: 0, zoom: 1 };
    inFlight = true;
    await post(orbitName, value);
    inFlight = false;
    flush();
  }

  let drag = null;
  el.stage.addEventListener("pointerdown", (e) => {
    drag = { x: e.clientX, y: e.clientY };
    el.stage.setPointerCapture(e.pointerId);
    el.stage.focus();
    e.preventDefault();
  });
  el.stage.addEventListener("pointermove", (e) => {
    if (drag === null) return;
    const dx = e.clientX - drag.x, dy = e.clientY - drag.y;
    drag = { x: e.clientX, y: e.clientY };
    turn(-dx * DEG_PER_PX, dy * DEG_PER_PX, 1);
  });
  const end = () => { drag = null; };
  el.stage.addEventListener("pointerup", end);
  el.stage.addEventListener("pointercancel", end);
  el.stage.addEventListener("wheel", (e) => {
    e.preventDefault();
    turn(0, 0, Math.pow(WHEEL_ZOOM, e.deltaY / 100));
  }, { passive: false });

  document.addEventListener("keydown", (e) => {
    if (e.target instanceof HTMLSelectElement || e.ctrlKey || e.metaKey || e.altKey) return;
    const keys = {
      ArrowLeft: [KEY_DEG, 0, 1], ArrowRight: [-KEY_DEG, 0, 1],
      ArrowUp: [0, KEY_DEG, 1], ArrowDown: [0, -KEY_DEG, 1],
      "+": [0, 0, 1 / KEY_ZOOM], "=": [0, 0, 1 / KEY_ZOOM], "-": [0, 0, KEY_ZOOM],
    };
    if (keys[e.key]) {
      e.preventDefault();
      turn(...keys[e.key]);
    } else if ((e.key === "r" || e.key === "R") && widgets.reset) {
      e.preventDefault();
      post("reset", null);
    }
  });

  // ------------------------------------------------------------------ controls
  const widgets = {};
  function selectWidget(c) {
    const label = document.createElement("label");
    label.className = "field";
    const text = document.createElement("span");
    text.textContent = c.label;
    const input = document.createElement("select");
    c.choices.forEach((choice, i) => {
      const opt = document.createElement("option");
      opt.value = String(i);
      opt.textContent = choice.label;
      input.appendChild(opt);
    });
    input.addEventListener("change", () => post(c.name, c.choices[Number(input.value)].value));
    label.append(text, input);
    return [label, input];
  }
  function buttonWidget(c) {
    const b = document.createElement("button");
    b.type = "button";
    b.textContent = c.label;
    b.addEventListener("click", () => post(c.name, null));
    return [b, b];
  }

  async function loadControls() {
    let table = [];
    try {
      const r = await fetch("/api/controls", { cache: "no-store" });
      if (r.ok) table = await r.json();
    } catch (_) { return; }
    el.controls.replaceChildren();
    for (const c of table) {
      if (c.kind === "orbit") { orbitName = c.name; continue; }
      const make = { select: selectWidget, button: buttonWidget }[c.kind];
      if (!make) continue;
      const [node, input] = make(c);
      input.id = `control-${c.name}`;
      input.disabled = !c.enabled;
      widgets[c.name] = { control: c, input };
      el.controls.appendChild(node);
    }
  }

  function syncControls(values) {
    for (const [name, { control, input }] of Object.entries(widgets)) {
      if (!values || !(name in values) || control.kind !== "select") continue;
      if (document.activeElement === input) continue;
      const i = control.choices.findIndex((choice) => choice.value === values[name]);
      if (i >= 0) input.value = String(i);
    }
  }

  // ------------------------------------------------------------------ stats
  function render(s) {
    const l = s.lighting || {}, v = s.view || {};
    setText(el.lightingVersion, String(l.version ?? "–"));
    setText(el.lightingMap, l.map || "");
    setText(el.lightingDetail, l.ms !== undefined ?
      `lit in ${fmt(l.ms, 0)} ms${l.reason ? ` (${l.reason})` : ""}` : "");
    setText(el.viewAngles, `yaw ${fmt(v.yaw_deg, 0)}° · pitch ${fmt(v.pitch_deg, 0)}° · ` +
      `${fmt(v.distance_m, 2)} m`);
    setText(el.viewTiming, `frame ${s.frames ?? 0} · render ${fmt(v.render_ms, 1)} ms · ` +
      `sky ${fmt(v.sky_ms, 1)} ms · encode ${fmt(v.encode_ms, 1)} ms`);
    setText(el.viewObject, s.object || "");
    const messages = Object.values(s.status || {}).filter(Boolean);
    el.banner.hidden = messages.length === 0;
    setText(el.banner, messages.join(" · "));
    syncControls(s.controls);
  }

  el.stream.addEventListener("load", () => { el.streamWait.hidden = true; });
  el.stream.addEventListener("error", () => {
    setTimeout(() => { el.stream.src = `/stream.mjpg?t=${Date.now()}`; }, backoff);
  });

  function connect() {
    const proto = location.protocol === "https:" ? "wss:" : "ws:";
    const sock = new WebSocket(`${proto}//${location.host}/ws`);
    sock.addEventListener("open", () => {
      backoff = BACKOFF_MIN_MS;
      el.conn.dataset.state = "open";
      setText(el.conn, "connected");
      loadControls();
    });
    sock.addEventListener("message", (e) => {
      let data = null;
      try { data = JSON.parse(e.data); } catch (_) { return; }
      if (data && typeof data === "object") render(data);
    });
    sock.addEventListener("close", () => {
      el.conn.dataset.state = "closed";
      setText(el.conn, "reconnecting…");
      setTimeout(connect, backoff);
      backoff = Math.min(backoff * 2, BACKOFF_MAX_MS);
    });
  }
  connect();
})();
