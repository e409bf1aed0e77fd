// Live viewer page: stats arrive over /ws, the composite is an MJPEG <img>, controls go by POST.
// The controls are built from the session's table (/api/controls): this file knows their kinds,
// not their names, except what the page itself does for a "page" control (PAGE_ACTIONS).
// The page outlives the server: the WebSocket reconnects with backoff and the stream is
// re-requested whenever the socket comes back or the image fails.
(() => {
  "use strict";

  const $ = (id) => document.getElementById(id);
  const STAGE_ORDER = ["decode", "detect", "pose", "render", "distort", "composite", "jpeg"];
  const BACKOFF_MIN_MS = 500;
  const BACKOFF_MAX_MS = 5000;
  const STALE_MS = 3500; // the server pushes at least once a second
  const CONTROL_HOLD_MS = 1500; // keep a just-changed control as set until stats catch up
  const LOST_TEXT = "connection lost — reconnecting…";
  const STORAGE_PREFIX = "ar-relight."; // + a page control's name: its remembered state

  const el = {
    stream: $("stream"), streamWait: $("stream-wait"), root: document.documentElement,
    conn: $("conn"), banner: $("banner"),
    fps: $("fps"), latency: $("latency"), latencyP95: $("latency-p95"),
    frameCount: $("frame-count"),
    tracking: $("tracking"), trackingDetail: $("tracking-detail"), cameraScale: $("camera-scale"),
    lightingVersion: $("lighting-version"), lightingAge: $("lighting-age"),
    lightingReason: $("lighting-reason"), lightingRebuild: $("lighting-rebuild"),
    lightingMethod: $("lighting-method"),
    lightingBuilding: $("lighting-building"),
    probeStatus: $("probe-status"), probeMessage: $("probe-message"),
    cameraStatus: $("camera-status"), cameraMessage: $("camera-message"),
    stages: $("stages"), stagesTotal: $("stages-total"),
    clients: $("clients"), streamLatency: $("stream-latency"),
    controls: $("controls"), envmapPanel: $("envmap-panel"), envmap: $("envmap"),
    envmapCaption: $("envmap-caption"), controlError: $("control-error"),
    events: $("events"),
    probeDevice: $("probe-device"), probePrompt: $("probe-prompt"),
    probeBracket: $("probe-bracket"), probeImage: $("probe-image"), probeState: $("probe-state"),
  };

  let ws = null;
  let connected = false;
  let everConnected = false;
  let backoff = BACKOFF_MIN_MS;
  let reconnectTimer = null;
  let lastMessageAt = 0;
  let state = {};
  let receivedAt = 0;
  let streamRetry = null;
  let streamBackoff = BACKOFF_MIN_MS;
  let streamBroken = false;
  let controlErrorTimer = null;
  let controlsKey = null;
  let widgets = {}; // control name -> {control, input}
  let eventsKey = null;
  const hold = {}; // control name -> performance.now() until which stats do not override it

  // ------------------------------------------------------------------ formatting

  const isNum = (v) => typeof v === "number" && Number.isFinite(v);
  const fmt = (v, digits = 0) => (isNum(v) ? v.toFixed(digits) : "–");
  const get = (obj, key) => (obj && typeof obj === "object" ? obj[key] : undefined);

  function fmtMs(v) {
    if (!isNum(v)) return "–";
    return v < 10 ? `${v.toFixed(1)} ms` : `${Math.round(v)} ms`;
  }

  function fmtAge(s) {
    if (!isNum(s)) return "–";
    if (s < 60) return `${Math.max(0, s).toFixed(1)} s ago`;
    if (s < 3600) return `${Math.floor(s / 60)} min ago`;
    return `${(s / 3600).toFixed(1)} h ago`;
  }

  function setText(node, text) {
    const t = text == null ? "" : String(text);
    if (node.textContent !== t) node.textContent = t;
  }

  function setStatus(node, status) {
    const s = typeof status === "string" && status ? status : "none";
    node.dataset.status = s;
    setText(node, s === "none" ? "–" : s);
  }

  // ------------------------------------------------------------------ rendering

  function render(data) {
    state = data && typeof data === "object" ? data : {};
    receivedAt = performance.now();

    setText(el.fps, fmt(state.fps, 1));
    const fl = state.frame_latency_ms;
    setText(el.latency, fmt(get(fl, "median")));
    setText(el.latencyP95, fmtMs(get(fl, "p95")));
    const counts = [];
    if (isNum(state.frame)) counts.push(`frame ${state.frame}`);
    if (isNum(state.dropped)) counts.push(`${state.dropped} dropped`);
    setText(el.frameCount, counts.join(" · "));

    const tr = state.tracking;
    setStatus(el.tracking, get(tr, "status"));
    const trDetail = [];
    if (isNum(get(tr, "points"))) trDetail.push(`${tr.points} points`);
    if (isNum(get(tr, "reprojection_px"))) trDetail.push(`${tr.reprojection_px.toFixed(2)} px reprojection`);
    setText(el.trackingDetail, trDetail.join(" · "));
    // The probe → AR camera scale the object is composited with, and why it was kept.
    const cs = state.camera_scale;
    const scale = get(cs, "scale");
    if (Array.isArray(scale) && scale.every(isNum)) {
      const sigma = get(cs, "sigma");
      const pm = Array.isArray(sigma) && sigma.every(isNum)
        ? ` ± ${(100 * Math.max(...sigma)).toFixed(1)} %` : "";
      const note = typeof get(cs, "note") === "string" && cs.note ? ` · ${cs.note}` : "";
      setText(el.cameraScale, `camera scale ${scale.map((v) => v.toFixed(3)).join(" / ")}${pm} ` +
        `(${get(cs, "status")})${note}`);
    } else {
      setText(el.cameraScale, "");
    }

    const li = state.lighting;
    setText(el.lightingVersion, isNum(get(li, "version")) ? li.version : "–");
    // Which method shaded it, which of its versions (coarse first, then full) and its budget.
    const how = [get(li, "method"), get(li, "fidelity")].filter((s) => typeof s === "string" && s);
    if (typeof get(li, "budget_label") === "string") {
      how.push(`${li.budget_label}: ${isNum(li.budget) ? li.budget : "all"}`);
    }
    setText(el.lightingMethod, how.join(" · "));
    const reason = [get(li, "reason"), get(li, "sequence")].filter((s) => typeof s === "string" && s);
    setText(el.lightingReason, reason.join(" · "));
    const rebuild = [];
    if (isNum(get(li, "rebuild_ms"))) rebuild.push(`rebuilt in ${fmtMs(li.rebuild_ms)}`);
    if (isNum(get(li, "latency_ms"))) rebuild.push(`applied after ${fmtMs(li.latency_ms)}`);
    setText(el.lightingRebuild, rebuild.join(" · "));
    el.lightingBuilding.hidden = get(li, "building") !== true;
    updateAge();

    for (const [key, status, message] of [
      ["probe", el.probeStatus, el.probeMessage], ["camera", el.cameraStatus, el.cameraMessage]]) {
      const s = state[key];
      setStatus(status, get(s, "status"));
      const parts = [get(s, "message"), get(s, "source")].filter((x) => typeof x === "string" && x);
      setText(message, parts.join(" · "));
    }

    renderProbeDevice(state.probe_device, state.probe_image);
    renderStages(state.stages_ms);
    setText(el.clients, isNum(state.clients) ? state.clients : "–");
    const sl = state.stream_latency_ms;
    setText(el.streamLatency, isNum(get(sl, "median"))
      ? `${fmtMs(sl.median)} · p95 ${fmtMs(get(sl, "p95"))}` : "–");

    syncControls(state.controls);
    renderEvents(state.events);
    renderBanner();
    renderEnvmap();

    const size = state.frame_size;
    if (Array.isArray(size) && isNum(size[0]) && isNum(size[1]) && size[0] > 0 && size[1] > 0) {
      setAspect(size[0] / size[1]);
    }
  }

  function renderProbeDevice(d, image) {
    // A probe camera: its last bracket (times, settle frames, clipped), the map's age, the
    // rig's prompt (a manual rig waits for the page's confirm button) and its picture.
    const on = Boolean(d && typeof d === "object");
    el.probeDevice.hidden = !on;
    if (!on) return;
    // The camera's own trouble (unplugged, a bracket or the rig failing): the lighting's pill
    // above says only that the last map still stands.
    const ds = get(d, "status");
    const trouble = ds === "failing" || ds === "reconnecting";
    el.probeState.hidden = !trouble;
    setText(el.probeState, trouble ? `${ds}: ${get(d, "message") || ""}` : "");
    const rig = get(d, "rig");
    const prompt = get(rig, "message");
    el.probePrompt.hidden = !(typeof prompt === "string" && prompt);
    el.probePrompt.dataset.waiting = get(rig, "waiting") === true ? "1" : "0";
    setText(el.probePrompt, prompt || "");
    const b = get(d, "last_bracket");
    const parts = [];
    if (isNum(get(rig, "view"))) parts.push(`view ${rig.view} of ${rig.views}`);
    if (b && Array.isArray(b.times_s) && b.times_s.length) {
      const t = b.times_s;
      parts.push(`${t.length} exposures 1/${Math.round(1 / t[0])}…` +
                 (t[t.length - 1] >= 0.1 ? `${t[t.length - 1].toFixed(2)} s` : `1/${Math.round(1 / t[t.length - 1])} s`));
      if (isNum(b.elapsed_s)) parts.push(`bracket ${b.elapsed_s.toFixed(2)} s`);
      if (Array.isArray(b.settle_frames)) parts.push(`settle ${b.settle_frames.join(",")} frames`);
      if (b.clipped) parts.push("a source clipped: lower bound");
    }
    if (isNum(get(d, "cycle_s"))) parts.push(`a map every ${d.cycle_s.toFixed(2)} s`);
    if (isNum(get(d, "last_map_age_s"))) parts.push(`last map ${fmtAge(d.last_map_age_s)}`);
    setText(el.probeBracket, parts.join(" · "));
    if (isNum(image)) {
      const src = `/probe.jpg?n=${image}`;
      if (el.probeImage.getAttribute("src") !== src) el.probeImage.src = src;
      el.probeImage.hidden = false;
    }
  }

  function updateAge() {
    // Ticks on locally between pushes (only called while connected: offline it would guess).
    const age = get(state.lighting, "age_s");
    const extra = (performance.now() - receivedAt) / 1000;
    setText(el.lightingAge, isNum(age) ? fmtAge(age + extra) : "–");
  }

  function renderStages(stages) {
    const entries = [];
    if (stages && typeof stages === "object") {
      for (const k of STAGE_ORDER) if (k in stages) entries.push([k, stages[k]]);
      for (const k of Object.keys(stages)) if (!STAGE_ORDER.includes(k)) entries.push([k, stages[k]]);
    }
    const values = entries.map(([, v]) => (isNum(v) ? v : 0));
    // Bars share one scale: a 30 fps frame, or the slowest stage if that is longer.
    const scale = Math.max(1000 / 30, ...values);
    const total = values.reduce((a, b) => a + b, 0);
    setText(el.stagesTotal, entries.length ? `${fmtMs(total)} total` : "");

    const key = entries.map(([k]) => k).join(",");
    if (el.stages.dataset.key !== key) {
      el.stages.dataset.key = key;
      el.stages.replaceChildren();
      for (const [k] of entries) {
        const name = document.createElement("span");
        name.className = "name";
        name.textContent = k;
        const bar = document.createElement("span");
        bar.className = "bar";
        bar.appendChild(document.createElement("span"));
        const ms = document.createElement("span");
        ms.className = "ms";
        el.stages.append(name, bar, ms);
      }
    }
    entries.forEach(([, v], i) => {
      const bar = el.stages.children[3 * i + 1].firstChild;
      const ms = el.stages.children[3 * i + 2];
      bar.style.width = `${isNum(v) ? Math.min(100, (100 * v) / scale) : 0}%`;
      setText(ms, fmtMs(v));
    });
  }

  function renderEvents(events) {
    const list = Array.isArray(events) ? events.slice(-20) : [];
    const key = JSON.stringify(list);
    if (key === eventsKey) return;
    eventsKey = key;
    el.events.replaceChildren();
    if (!list.length) {
      const li = document.createElement("li");
      li.className = "empty";
      li.textContent = "no events yet";
      el.events.appendChild(li);
      return;
    }
    for (const ev of list.reverse()) { // newest first: the log is read from the top
      const li = document.createElement("li");
      li.dataset.level = get(ev, "level") === "warning" ? "warning" : "info";
      const time = document.createElement("span");
      time.className = "time";
      time.textContent = get(ev, "time") || "";
      const text = document.createElement("span");
      text.className = "text";
      text.textContent = get(ev, "text") || "";
      li.append(time, text);
      el.events.appendChild(li);
    }
  }

  function renderBanner() {
    const lines = [];
    let level = "warning";
    if (!connected) {
      if (everConnected) {
        lines.push([null, LOST_TEXT]);
        level = "error";
      }
    } else if (state.status && typeof state.status === "object") {
      for (const [kind, message] of Object.entries(state.status)) {
        if (typeof message === "string" && message) lines.push([kind, message]);
      }
    }
    const key = JSON.stringify([level, lines]);
    if (el.banner.dataset.key === key) return;
    el.banner.dataset.key = key;
    el.banner.dataset.level = level;
    el.banner.replaceChildren();
    for (const [kind, message] of lines) {
      const div = document.createElement("div");
      div.className = "msg";
      if (kind) {
        const k = document.createElement("span");
        k.className = "kind";
        k.textContent = kind;
        div.appendChild(k);
      }
      div.appendChild(document.createTextNode(message));
      el.banner.appendChild(div);
    }
    el.banner.hidden = lines.length === 0;
  }

  function renderEnvmap() {
    const show = pageSetting("show_envmap");
    el.envmapPanel.hidden = !show;
    if (!show) return;
    const v = state.envmap_version;
    if (v == null) {
      el.envmap.hidden = true;
      setText(el.envmapCaption, "no environment map yet");
      return;
    }
    const src = `/envmap.png?v=${encodeURIComponent(v)}`;
    if (el.envmap.getAttribute("src") !== src) el.envmap.src = src;
    el.envmap.hidden = false;
    setText(el.envmapCaption, `environment map · lighting v${v}`);
  }

  function setAspect(ar) {
    const v = ar.toFixed(4);
    if (el.root.style.getPropertyValue("--ar") !== v) el.root.style.setProperty("--ar", v);
  }

  function setConn(s) {
    el.conn.dataset.state = s;
    document.body.dataset.conn = s; // the panel dims while what it shows is stale
    setText(el.conn, { live: "live", lost: "offline", connecting: "connecting…" }[s]);
  }

  // ------------------------------------------------------------------ controls

  // What the page does itself when a "page" control changes, by the control's name.
  const PAGE_ACTIONS = { show_envmap: () => renderEnvmap() };

  function pageSetting(name) {
    const w = widgets[name];
    return Boolean(w && w.control.kind === "page" && w.input.checked);
  }

  function remembered(name) {
    try { return localStorage.getItem(STORAGE_PREFIX + name) === "1"; }
    catch (_) { return false; } // storage may be unavailable
  }

  function remember(name, on) {
    try { localStorage.setItem(STORAGE_PREFIX + name, on ? "1" : "0"); }
    catch (_) { /* storage may be unavailable */ }
  }

  function checkbox(c) {
    const label = document.createElement("label");
    label.className = "switch";
    const input = document.createElement("input");
    input.type = "checkbox";
    const text = document.createElement("span");
    text.textContent = c.label;
    label.append(input, text);
    return [label, input];
  }

  function buttonWidget(c) {
    const input = document.createElement("button");
    input.type = "button";
    input.textContent = c.label;
    input.addEventListener("click", async () => {
      input.disabled = true;
      input.textContent = "Requesting…";
      try {
        await sendControl(c.name, null);
      } finally {
        input.textContent = c.label;
        input.disabled = !c.enabled;
      }
    });
    return [input, input];
  }

  function switchWidget(c) {
    const [label, input] = checkbox(c);
    input.addEventListener("change", () => sendControl(c.name, input.checked));
    return [label, input];
  }

  function pageWidget(c) {
    const [label, input] = checkbox(c);
    input.checked = remembered(c.name);
    input.addEventListener("change", () => {
      remember(c.name, input.checked);
      const action = PAGE_ACTIONS[c.name];
      if (action) action();
    });
    return [label, input];
  }

  function selectWidget(c) {
    const label = document.createElement("label");
    label.className = "field";
    const text = document.createElement("span");
    text.textContent = c.label;
    const input = document.createElement("select");
    c.choices.forEach((choice, i) => {
      const opt = document.createElement("option");
      opt.value = String(i); // an index: values may be null or numbers
      opt.textContent = choice.label;
      input.appendChild(opt);
    });
    input.addEventListener("change", () => {
      const choice = c.choices[Number(input.value)];
      if (choice) sendControl(c.name, choice.value);
    });
    label.append(text, input);
    return [label, input];
  }

  const WIDGETS = { button: buttonWidget, switch: switchWidget, select: selectWidget,
                    page: pageWidget };

  function buildControls(table) {
    const list = Array.isArray(table) ? table.filter((c) => WIDGETS[get(c, "kind")]) : [];
    const key = JSON.stringify(list);
    if (key === controlsKey) return;
    controlsKey = key;
    widgets = {};
    el.controls.replaceChildren();
    for (const entry of list) {
      const c = { ...entry, choices: Array.isArray(entry.choices) ? entry.choices : [] };
      const [node, input] = WIDGETS[c.kind](c);
      node.dataset.control = c.name;
      node.dataset.kind = c.kind;
      input.id = `control-${c.name}`;
      input.disabled = !c.enabled;
      node.title = c.enabled ? "" : c.note || "";
      widgets[c.name] = { control: c, input };
      el.controls.appendChild(node);
    }
    syncControls(state.controls);
    renderEnvmap();
  }

  async function loadControls() {
    try {
      const r = await fetch("/api/controls", { cache: "no-store" });
      if (r.ok) buildControls(await r.json());
    } catch (_) { /* the server went away: asked again when the socket is back */ }
  }

  function syncControls(values) {
    // The session's values (the stats' "controls"), except where the user just acted.
    const now = performance.now();
    for (const [name, { control, input }] of Object.entries(widgets)) {
      if (!values || typeof values !== "object" || !(name in values)) continue;
      if (hold[name] > now) continue;
      // A focused list may be open: it is not changed under the pointer.
      if (control.kind === "select" && document.activeElement === input) continue;
      const v = values[name];
      if (control.kind === "switch" && typeof v === "boolean") input.checked = v;
      if (control.kind === "select") {
        const i = control.choices.findIndex((choice) => choice.value === v);
        if (i >= 0) input.value = String(i);
      }
    }
  }

  function showControlError(message) {
    clearTimeout(controlErrorTimer);
    setText(el.controlError, message);
    el.controlError.hidden = false;
    controlErrorTimer = setTimeout(() => { el.controlError.hidden = true; }, 8000);
  }

  function clearControlError() {
    clearTimeout(controlErrorTimer);
    el.controlError.hidden = true;
    setText(el.controlError, "");
  }

  async function sendControl(name, value) {
    hold[name] = Infinity;
    try {
      const r = await fetch("/api/control", {
        method: "POST",
        headers: { "Content-Type": "application/json" },
        body: JSON.stringify({ name, value }),
      });
      let body = null;
      try { body = await r.json(); } catch (_) { /* not JSON: reported by status below */ }
      if (!r.ok) {
        showControlError(get(body, "error") || `${name}: ${r.status} ${r.statusText}`);
        delete hold[name];
        syncControls(state.controls); // back to what the pipeline says
        return null;
      }
      clearControlError();
      hold[name] = performance.now() + CONTROL_HOLD_MS;
      return body;
    } catch (_) {
      showControlError(`${name}: cannot reach the viewer server`);
      delete hold[name];
      syncControls(state.controls);
      return null;
    }
  }

  // ------------------------------------------------------------------ stream

  function repointStream() {
    clearTimeout(streamRetry);
    streamRetry = null;
    streamBroken = false;
    el.stream.src = `/stream.mjpg?t=${Date.now()}`;
  }

  el.stream.addEventListener("error", () => {
    streamBroken = true;
    if (streamRetry !== null) return;
    streamRetry = setTimeout(() => { streamRetry = null; repointStream(); }, streamBackoff);
    streamBackoff = Math.min(streamBackoff * 2, BACKOFF_MAX_MS);
  });
  el.stream.addEventListener("load", () => { streamBackoff = BACKOFF_MIN_MS; });

  // ------------------------------------------------------------------ WebSocket

  function connect() {
    reconnectTimer = null;
    const proto = location.protocol === "https:" ? "wss:" : "ws:";
    let sock;
    try {
      sock = new WebSocket(`${proto}//${location.host}/ws`);
    } catch (_) {
      scheduleReconnect();
      return;
    }
    ws = sock;
    sock.onopen = () => {
      if (ws !== sock) return;
      const wasLost = everConnected;
      connected = true;
      everConnected = true;
      backoff = BACKOFF_MIN_MS;
      streamBackoff = BACKOFF_MIN_MS;
      lastMessageAt = performance.now();
      setConn("live");
      if (wasLost || streamBroken) repointStream(); // the old stream died with the server
      loadControls(); // a restarted server may have another table
      renderBanner();
    };
    sock.onmessage = (ev) => {
      if (ws !== sock) return;
      lastMessageAt = performance.now();
      let data;
      try { data = JSON.parse(ev.data); } catch (_) { return; }
      render(data);
    };
    sock.onclose = () => lost(sock);
    sock.onerror = () => { /* onclose follows */ };
  }

  function lost(sock) {
    if (ws !== sock) return;
    ws = null;
    sock.onopen = sock.onmessage = sock.onclose = null;
    try { sock.close(); } catch (_) { /* already closed */ }
    connected = false;
    setConn(everConnected ? "lost" : "connecting");
    renderBanner();
    scheduleReconnect();
  }

  function scheduleReconnect() {
    if (reconnectTimer !== null) return;
    reconnectTimer = setTimeout(connect, backoff);
    backoff = Math.min(backoff * 2, BACKOFF_MAX_MS);
  }

  setInterval(() => {
    const now = performance.now();
    if (ws && connected && now - lastMessageAt > STALE_MS) lost(ws); // silent, not closed
    if (connected) updateAge();
    const w = el.stream.naturalWidth;
    el.streamWait.hidden = w > 0;
    if (w > 0 && !Array.isArray(state.frame_size)) setAspect(w / el.stream.naturalHeight);
  }, 250);

  renderEvents([]);
  connect();
})();
