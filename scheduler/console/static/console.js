// The operator console: the engine's status live, its cameras driven through the
// control API. Plain script, no framework, nothing fetched but the engine's own API.
"use strict";

// A held move button sends its move with this bound, and again every RENEW_MS while
// held: a page that dies mid-press (no pointerup ever comes) still stops the head,
// at the latest MOVE_BOUND after the last renewal, on the engine's own timer.
const MOVE_BOUND = "20s";
const RENEW_MS = 10000;
// Who the audit log says sent the page's commands (the engine adds the address).
const ACTOR = "console";
const POLL_MS = 1000;
const REQUEST_TIMEOUT_MS = 8000;
const SSE_RETRY_MS = 5000;
const LOG_REFRESH_MS = 5000;
const TIMELINE_REFRESH_MS = 60000;
const ZOOMS = [1, 2, 4, 8, 16, 32, 64, 96];
// The SVG's label column (scheduler/tour/svg.py LABEL_W).
const LABEL_W = 190;
// The narrowest event the SVG draws, in its units (scheduler/tour/svg.py MIN_EVENT_PX).
const MIN_EVENT_PX = 4;

const page = {
  status: null,
  locked: true, // nothing drives while locked: before the first status, and after a 401
  needsLogin: false,
  loggedIn: false,
  live: null,
  pollTimer: null,
  sseRetry: null,
  polling: false,
  cards: new Map(),
  offsetMs: 0, // engine clock minus this browser's
  zone: undefined,
  logTimer: null,
  logEntries: [],
  // The log's live part: the seq of the last entry the stream sent (a new stream
  // starts after it), and whether the stream is up (else the log is polled).
  logSeq: null,
  logLive: false,
  // follow: the picture is today's, whatever day today is (until a day is picked)
  timeline: { svg: null, zoom: 1, follow: true, loadedAt: 0 },
};

class ApiError extends Error {
  constructor(status, message) {
    super(message);
    this.status = status;
  }
}

function el(tag, attrs = {}, ...children) {
  const node = document.createElement(tag);
  for (const [key, value] of Object.entries(attrs)) {
    if (key === "class") node.className = value;
    else if (key === "text") node.textContent = value;
    else node.setAttribute(key, value);
  }
  for (const child of children) node.append(child);
  return node;
}

// --- the API -----------------------------------------------------------------------

function errorOf(data, res) {
  if (data && typeof data === "object") {
    if (typeof data.error === "string") return data.error;
    if (data.detail !== undefined) {
      return typeof data.detail === "string" ? data.detail : JSON.stringify(data.detail);
    }
  }
  if (typeof data === "string" && data.trim()) return data.trim().slice(0, 300);
  return `${res.status} ${res.statusText}`;
}

async function api(method, path, body) {
  const init = {
    method,
    credentials: "same-origin",
    headers: { Accept: "application/json" },
    // A command the engine has not answered by then is reported, and the camera's
    // next command (a stop) is not held behind it.
    signal: AbortSignal.timeout(REQUEST_TIMEOUT_MS),
  };
  if (body !== undefined) {
    init.headers["Content-Type"] = "application/json";
    init.body = JSON.stringify(body);
  }
  let res;
  try {
    res = await fetch(path, init);
  } catch (err) {
    throw new ApiError(0, `the engine does not answer (${err.message})`);
  }
  const type = res.headers.get("Content-Type") || "";
  const data = type.includes("json") ? await res.json().catch(() => null) : await res.text();
  if (res.status === 401) {
    lock(errorOf(data, res));
    throw new ApiError(401, errorOf(data, res));
  }
  if (!res.ok) throw new ApiError(res.status, errorOf(data, res));
  return data;
}

// --- login -------------------------------------------------------------------------

function lock(why) {
  const was = page.needsLogin;
  page.locked = true;
  page.needsLogin = true;
  document.body.classList.add("locked");
  stopLive();
  stopPolling();
  // Nothing of the site shows, or drives, until the token is given again.
  for (const card of page.cards.values()) card.node.remove();
  page.cards.clear();
  page.status = null;
  document.querySelector("#log tbody").replaceChildren();
  document.getElementById("tl-labels").replaceChildren();
  document.getElementById("tl-canvas").replaceChildren();
  document.getElementById("tl-legend").replaceChildren();
  page.timeline.svg = null;
  const dialog = document.getElementById("login");
  if (!dialog.open) dialog.showModal();
  if (!was && why) document.getElementById("login-msg").textContent = why;
  setConn("off", "log in");
}

function unlock() {
  page.locked = false;
  page.needsLogin = false;
  document.body.classList.remove("locked");
  const dialog = document.getElementById("login");
  if (dialog.open) dialog.close();
  document.getElementById("logout").hidden = !page.loggedIn;
}

async function login(event) {
  event.preventDefault();
  const form = event.target;
  const msg = document.getElementById("login-msg");
  msg.textContent = "";
  try {
    const res = await fetch("/login", {
      method: "POST",
      credentials: "same-origin",
      headers: { "Content-Type": "application/json" },
      body: JSON.stringify({ token: form.token.value }),
    });
    if (!res.ok) {
      const data = await res.json().catch(() => null);
      msg.textContent = res.status === 401 ? "wrong token" : errorOf(data, res);
      return;
    }
  } catch (err) {
    msg.textContent = `the engine does not answer (${err.message})`;
    return;
  }
  form.token.value = "";
  page.loggedIn = true;
  await connect();
}

async function logout() {
  await fetch("/logout", { method: "POST", credentials: "same-origin" }).catch(() => null);
  page.loggedIn = false;
  document.getElementById("logout").hidden = true;
  lock("logged out");
}

// --- status: live, or polled ---------------------------------------------------------

async function connect() {
  try {
    render(await api("GET", "/status"));
  } catch (err) {
    if (err.status !== 401) {
      setConn("off", "offline");
      showTop(err.message, true);
      startPolling();
    }
    return;
  }
  connected();
}

function connected() {
  unlock();
  showTop("");
  startLive();
  refreshLog();
  loadTimeline();
}

function startLive() {
  stopLive();
  if (!window.EventSource) {
    startPolling();
    return;
  }
  // A stream opened anew (not the browser's own reconnect, which sends Last-Event-ID)
  // resumes after the last log entry this page was sent.
  const url = page.logSeq === null ? "/live" : `/live?after=${page.logSeq}`;
  const source = new EventSource(url, { withCredentials: true });
  page.live = source;
  source.onopen = () => {
    page.logLive = true;
    // Nothing to resume from: what was recorded before this stream is read once.
    if (page.logSeq === null) refreshLog();
  };
  source.addEventListener("status", (event) => {
    stopPolling();
    setConn("live", "live");
    try {
      render(JSON.parse(event.data));
    } catch (err) {
      showTop(`a status the page could not read: ${err.message}`, true);
    }
  });
  source.addEventListener("log", (event) => {
    try {
      const entry = JSON.parse(event.data);
      page.logSeq = entry.seq;
      liveLog(entry);
    } catch (err) {
      showTop(`a log entry the page could not read: ${err.message}`, true);
    }
  });
  source.addEventListener("missed", () => {
    // The engine no longer keeps some entries this page was not sent: read the log.
    logMessage("the live log missed some entries (the page was away): read again", false);
    refreshLog(true);
  });
  source.onerror = () => {
    if (page.logLive) {
      page.logLive = false;
      scheduleLog(LOG_REFRESH_MS); // the log is polled until the stream is back
    }
    // Reconnecting (CONNECTING) or given up (CLOSED: a 401, a 404, no server):
    // either way the page polls meanwhile, and tries the stream again later.
    startPolling();
    if (source.readyState === EventSource.CLOSED) {
      stopLive();
      page.sseRetry = setTimeout(() => {
        page.sseRetry = null;
        if (!page.locked) startLive();
      }, SSE_RETRY_MS);
    }
  };
}

function stopLive() {
  if (page.live) page.live.close();
  page.live = null;
  page.logLive = false;
  if (page.sseRetry) clearTimeout(page.sseRetry);
  page.sseRetry = null;
}

function startPolling() {
  if (page.pollTimer || page.needsLogin) return;
  setConn("polling", "polling");
  page.pollTimer = setInterval(poll, POLL_MS);
}

function stopPolling() {
  if (page.pollTimer) clearInterval(page.pollTimer);
  page.pollTimer = null;
}

async function poll() {
  if (page.polling) return;
  page.polling = true;
  try {
    render(await api("GET", "/status"));
    if (page.locked) {
      connected(); // the engine is back (or was never reached at first)
    } else if (!page.live) {
      setConn("polling", "polling");
    }
  } catch (err) {
    if (err.status !== 401) setConn("off", "offline");
  } finally {
    page.polling = false;
  }
}

function setConn(kind, text) {
  const conn = document.getElementById("conn");
  conn.className = `conn ${kind}`;
  conn.textContent = text;
}

function showTop(text, error = false) {
  const msg = document.getElementById("top-msg");
  msg.textContent = text;
  msg.className = `msg ${error ? "error" : "ok"}`;
}

// --- times ---------------------------------------------------------------------------

function engineNow() {
  return new Date(Date.now() + page.offsetMs);
}

function clockText(iso, withDate = false) {
  if (!iso) return "";
  const when = new Date(iso);
  const opts = { hour: "2-digit", minute: "2-digit", second: "2-digit", hourCycle: "h23" };
  if (withDate) Object.assign(opts, { day: "2-digit", month: "short" });
  try {
    return when.toLocaleString("en-GB", { ...opts, timeZone: page.zone });
  } catch {
    return when.toLocaleString("en-GB", opts);
  }
}

function spanText(ms) {
  const s = Math.max(0, Math.round(ms / 1000));
  if (s < 60) return `${s}s`;
  const m = Math.floor(s / 60);
  if (m < 60) return `${m}m ${String(s % 60).padStart(2, "0")}s`;
  return `${Math.floor(m / 60)}h ${String(m % 60).padStart(2, "0")}m`;
}

function localDay(date) {
  // YYYY-MM-DD of ``date`` in the site's zone (en-CA writes dates that way).
  try {
    return new Intl.DateTimeFormat("en-CA", {
      timeZone: page.zone, year: "numeric", month: "2-digit", day: "2-digit",
    }).format(date);
  } catch {
    return date.toISOString().slice(0, 10);
  }
}

// --- rendering -----------------------------------------------------------------------

function render(status) {
  page.status = status;
  const engine = status.engine || {};
  if (engine.now) page.offsetMs = new Date(engine.now).getTime() - Date.now();
  if (engine.timezone && engine.timezone !== page.zone) page.zone = engine.timezone;
  document.getElementById("site").textContent = engine.site || "bbv";
  document.getElementById("engine-state").textContent = engine.state || "";
  document.title = `${engine.site || "bbv"}: console`;
  renderFaults(status.faults || []);
  renderPaused(engine.paused || {});
  renderCards(status.cameras || [], status.faults || []);
  renderBuses(status.buses || []);
  fillCameraFilter(status.cameras || []);
  tick();
}

function renderFaults(faults) {
  const box = document.getElementById("faults");
  box.hidden = faults.length === 0;
  box.replaceChildren(...faults.map((f) => el("div", { text: f })));
}

function renderPaused(paused) {
  const box = document.getElementById("paused");
  const names = Object.keys(paused);
  box.hidden = names.length === 0;
  if (!names.length) return;
  const parts = names.map((n) => (paused[n] ? `${n} until ${clockText(paused[n])}` : n));
  box.textContent = `paused: ${parts.join(", ")}`;
}

function renderCards(cameras, faults) {
  const grid = document.getElementById("grid");
  const seen = new Set();
  let index = 0;
  for (const cam of cameras) {
    seen.add(cam.camera);
    let card = page.cards.get(cam.camera);
    if (!card) {
      card = makeCard(cam);
      page.cards.set(cam.camera, card);
    }
    // In the status's order; moved only when out of it (moving a card would take the
    // focus from a box being typed in).
    if (grid.children[index] !== card.node) grid.insertBefore(card.node, grid.children[index] || null);
    index += 1;
    updateCard(card, cam, faults);
  }
  for (const [name, card] of page.cards) {
    if (!seen.has(name)) {
      card.node.remove();
      page.cards.delete(name);
    }
  }
}

function makeCard(cam) {
  const node = document.getElementById("card-template").content.firstElementChild.cloneNode(true);
  const card = { name: cam.camera, node, cam, queue: Promise.resolve(), outputsKey: "" };
  node.dataset.camera = cam.camera;
  node.querySelector(".name").textContent = cam.camera;
  node.querySelector(".goto").addEventListener("submit", (event) => {
    event.preventDefault();
    const preset = event.target.preset.value.trim();
    if (!preset) {
      message(card, "give a preset number", true);
      return;
    }
    command(card, { command: ["goto", preset] });
  });
  for (const button of node.querySelectorAll(".pad [data-move], .lens [data-move]")) {
    holdToMove(card, button);
  }
  node.querySelector("[data-stop]").addEventListener("click", () => command(card, { command: "stop" }));
  node.querySelector("[name=hold]").addEventListener("click", () => {
    const duration = node.querySelector("[name=hold-for]").value;
    send(card, "/hold", duration ? { camera: card.name, for: duration } : { camera: card.name });
  });
  node.querySelector("[name=release]").addEventListener("click", () => {
    send(card, "/release", { camera: card.name });
  });
  return card;
}

function updateCard(card, cam, faults) {
  const node = card.node;
  card.cam = cam;
  const owner = cam.owner || "idle";
  node.className = `card owner-${owner}`;
  node.querySelector(".where").textContent = `#${cam.address} · ${cam.bus ?? "?"}`;
  node.querySelector(".owner").textContent = owner;
  node.querySelector(".desc").textContent = cam.description || "";
  const run = node.querySelector(".run");
  run.textContent = cam.run || "idle";
  run.classList.toggle("none", !cam.run);
  const step = cam.step ? `${cam.step} · ${cam.step_text || ""}` : cam.step_text || "—";
  node.querySelector(".step").textContent = step;
  const relays = node.querySelector(".relays");
  const chips = (cam.relays || []).map((r) => el("span", { class: `chip ${r}`, text: r }));
  if (cam.moving) chips.push(el("span", { class: "chip moving", text: "moving" }));
  if (!chips.length) chips.push(el("span", { class: "none", text: "all off" }));
  relays.replaceChildren(...chips);
  const camFaults = faults.filter((f) => cam.bus && f.startsWith(`bus ${cam.bus}:`));
  if (owner === "safety") camFaults.unshift("under safety control: commands refused");
  node.querySelector(".cam-faults").textContent = camFaults.join("; ");
  node.classList.toggle("faulty", camFaults.length > 0);
  const key = JSON.stringify([cam.home, cam.wash_preset, cam.presets, cam.outputs]);
  if (key !== card.outputsKey) {
    card.outputsKey = key;
    buildQuick(card, cam);
    buildOutputs(card, cam);
  }
  updateTimes(card);
}

function updateTimes(card) {
  const cam = card.cam;
  const node = card.node;
  const now = engineNow();
  let next = "—";
  if (cam.next_step_at) {
    const left = new Date(cam.next_step_at) - now;
    next = `${clockText(cam.next_step_at)} (in ${spanText(left)}) ${cam.next_step_text || ""}`;
  } else if (cam.manual_until) {
    next = `manual control lapses ${clockText(cam.manual_until)}`;
  }
  node.querySelector(".next").textContent = next;
  const last = cam.last_frame;
  node.querySelector(".last").textContent = last
    ? `${last.command} · ${spanText(now - new Date(last.at))} ago`
    : "none yet";
}

// The camera's home and wash presets, then every other preset its tours, jobs and
// alarms go to (the status's presets), as buttons; the number box takes any other.
function buildQuick(card, cam) {
  const buttons = [];
  if (cam.home) buttons.push(["home", cam.home]);
  if (cam.wash_preset) buttons.push(["wash", cam.wash_preset]);
  const named = new Set(buttons.map(([, preset]) => preset));
  for (const preset of cam.presets || []) {
    if (!named.has(preset)) buttons.push(["", preset]);
  }
  card.node.querySelector(".quick").replaceChildren(
    ...buttons.map(([label, preset]) => {
      const text = label ? `${label} ${preset}` : String(preset);
      const b = el("button", { type: "button", "data-preset": String(preset), title: `goto ${preset}`, text });
      b.addEventListener("click", () => command(card, { command: ["goto", String(preset)] }));
      return b;
    }),
  );
}

function buildOutputs(card, cam) {
  const box = card.node.querySelector(".outputs");
  const rows = [];
  for (const out of cam.outputs || []) {
    const input = el("input", {
      name: `for-${out.name}`,
      value: out.limit,
      "aria-label": `${out.name} on for`,
      title: "how long it stays on (10s, 1m30s, 2h)",
    });
    const on = el("button", { type: "button", "data-output": out.name, "data-state": "on", text: "on" });
    const off = el("button", { type: "button", "data-output": out.name, "data-state": "off", text: "off" });
    on.addEventListener("click", () => {
      const duration = input.value.trim();
      const body = { command: ["aux", String(out.aux), "on"] };
      if (duration) body.for = duration;
      command(card, body);
    });
    off.addEventListener("click", () => command(card, { command: ["aux", String(out.aux), "off"] }));
    rows.push(
      el("span", { class: "out-name", text: out.name }),
      input,
      el("span", { class: "limit", text: `limit ${out.limit}` }),
      on,
      off,
    );
  }
  box.replaceChildren(...rows);
}

function renderBuses(buses) {
  const body = document.querySelector("#buses tbody");
  body.replaceChildren(
    ...buses.map((bus) => {
      const load = Math.max(0, Math.min(1, bus.utilisation || 0));
      const bar = el("span", { class: `bar${load > 0.9 ? " full" : load > 0.6 ? " high" : ""}` });
      const fill = el("span");
      fill.style.width = `${(load * 100).toFixed(1)}%`;
      bar.append(fill);
      const late = bus.scheduled_lateness_p99_ms;
      const cells = [
        el("td", { text: bus.bus }),
        el("td", { text: bus.port }),
        el("td", { class: bus.port_state === "open" ? "" : "bad", text: bus.port_state }),
        el("td", {}, bar, `${(load * 100).toFixed(1)}%`),
        el("td", { text: `${bus.frames_per_s} of ${bus.line_limit}` }),
        el("td", { text: String(bus.queue) }),
        el("td", { text: late === null || late === undefined ? "—" : `${late} ms` }),
        el("td", { class: bus.drops ? "bad" : "", text: String(bus.drops) }),
        el("td", { class: bus.lease === "held" ? "" : "bad", text: bus.lease }),
      ];
      return el("tr", { "data-bus": bus.bus }, ...cells);
    }),
  );
}

function tick() {
  document.getElementById("clock").textContent = clockText(engineNow().toISOString());
  for (const card of page.cards.values()) updateTimes(card);
}

// --- driving -------------------------------------------------------------------------

function message(card, text, error) {
  const msg = card.node.querySelector(".msg");
  msg.textContent = text;
  msg.className = `msg ${error ? "error" : "ok"}`;
}

function command(card, body) {
  return send(card, "/control", { camera: card.name, ...body });
}

function send(card, path, body) {
  // One camera's commands go in order (a stop after its move), each after the
  // previous one's answer.
  const run = async () => {
    if (page.locked) {
      message(card, "log in first", true);
      return;
    }
    try {
      const reply = await api("POST", path, { ...body, actor: ACTOR });
      message(card, (reply && reply.message) || "done", false);
      if (!page.logLive) scheduleLog(500); // live: the stream brings its audit entry
      poll();
    } catch (err) {
      message(card, err.message, true);
    }
  };
  card.queue = card.queue.then(run, run);
  return card.queue;
}

function holdToMove(card, button) {
  let held = false;
  let renew = null;
  const words = () => {
    const speed = card.node.querySelector("[name=speed]").value;
    const dirs = button.dataset.move.split(" ");
    const zoomOnly = dirs.every((d) => d === "in" || d === "out");
    return zoomOnly ? ["move", ...dirs] : ["move", ...dirs, `speed=${speed}`];
  };
  const start = (event) => {
    if (event.button !== undefined && event.button !== 0) return;
    event.preventDefault();
    if (held) return;
    // A touch captures its pointer implicitly: let go of it, so that sliding off the
    // button is a pointerleave (a stop) there too. The release itself is caught by
    // the window wherever it lands.
    if (event.pointerId !== undefined && button.hasPointerCapture?.(event.pointerId)) {
      button.releasePointerCapture(event.pointerId);
    }
    held = true;
    button.classList.add("pressed");
    command(card, { command: words(), for: MOVE_BOUND });
    renew = setInterval(() => command(card, { command: words(), for: MOVE_BOUND }), RENEW_MS);
  };
  const end = () => {
    if (!held) return;
    held = false;
    clearInterval(renew);
    renew = null;
    button.classList.remove("pressed");
    command(card, { command: "stop" });
  };
  button.addEventListener("pointerdown", start);
  for (const type of ["pointerup", "pointercancel", "pointerleave", "blur"]) {
    button.addEventListener(type, end);
  }
  // The release may land anywhere, or nowhere (the window loses focus, the tab hides).
  window.addEventListener("pointerup", end);
  window.addEventListener("blur", end);
  document.addEventListener("visibilitychange", end);
  button.addEventListener("keydown", (event) => {
    if ((event.key === " " || event.key === "Enter") && !event.repeat) start(event);
  });
  button.addEventListener("keyup", (event) => {
    if (event.key === " " || event.key === "Enter") end();
  });
  button.addEventListener("contextmenu", (event) => event.preventDefault());
}

async function pauseAll(event) {
  event.preventDefault();
  const duration = event.target.for.value;
  await topCommand("/pause", duration ? { for: duration } : {});
}

async function topCommand(path, body) {
  if (page.locked) return;
  try {
    const reply = await api("POST", path, { ...body, actor: ACTOR });
    showTop(reply.message || "done");
    if (!page.logLive) scheduleLog(500);
    poll();
  } catch (err) {
    showTop(err.message, true);
  }
}

// --- the log -------------------------------------------------------------------------

function fillCameraFilter(cameras) {
  const select = document.getElementById("log-camera");
  const names = cameras.map((c) => c.camera);
  const have = [...select.options].slice(1).map((o) => o.value);
  if (JSON.stringify(have) === JSON.stringify(names)) return;
  const chosen = select.value;
  select.replaceChildren(el("option", { value: "", text: "all" }), ...names.map((n) => el("option", { value: n, text: n })));
  select.value = names.includes(chosen) ? chosen : "";
}

function scheduleLog(ms) {
  if (page.logTimer) clearTimeout(page.logTimer);
  page.logTimer = setTimeout(refreshLog, ms);
}

// The log as GET /log reads it, again every LOG_REFRESH_MS while the stream is down
// (while it is up, live entries come from it). keepMsg: a message shown stays.
async function refreshLog(keepMsg = false) {
  if (page.logTimer) clearTimeout(page.logTimer);
  page.logTimer = page.logLive ? null : setTimeout(refreshLog, LOG_REFRESH_MS);
  if (page.locked) return;
  const params = new URLSearchParams({ limit: document.getElementById("log-limit").value });
  const kind = document.getElementById("log-kind").value;
  const camera = document.getElementById("log-camera").value;
  if (kind) params.set("kind", kind);
  if (camera) params.set("camera", camera);
  try {
    const data = await api("GET", `/log?${params}`);
    // An entry the stream sent that is not yet written to the database stays.
    const read = data.entries || [];
    const keys = new Set(read.map(logKey));
    const pending = page.logEntries.filter((e) => e.id === null && !keys.has(logKey(e)) && logFilters(e));
    page.logEntries = trimLog([...pending, ...read]);
    if (!keepMsg) logMessage("", false);
    renderLog();
  } catch (err) {
    logMessage(err.message, true);
  }
}

function logMessage(text, error) {
  const msg = document.getElementById("log-msg");
  msg.textContent = text;
  msg.className = error ? "msg error" : "msg";
}

// What an entry is whether the stream or the database gave it (the stream's has no
// id yet): an audit entry by its time and words, a relay's by its line and its ON.
function logKey(entry) {
  if (entry.kind === "relay") return `relay ${entry.bus} ${entry.address} ${entry.aux} ${entry.at}`;
  if (entry.kind === "run") return `run ${entry.run} ${entry.name} ${entry.camera} ${entry.at}`;
  return `audit ${entry.at} ${entry.camera} ${entry.actor} ${entry.action}`;
}

// Whether an entry passes the journal and camera filters (GET /log applies them to
// what it reads).
function logFilters(entry) {
  const kind = document.getElementById("log-kind").value;
  const camera = document.getElementById("log-camera").value;
  return (!kind || entry.kind === kind) && (!camera || entry.camera === camera);
}

function newestFirst(a, b) {
  return a.at < b.at ? 1 : a.at > b.at ? -1 : 0;
}

function trimLog(entries) {
  const limit = Number(document.getElementById("log-limit").value);
  return entries.sort(newestFirst).slice(0, limit);
}

// An entry the stream sent: in its place if the log shows it already (a relay's OFF
// closes its ON), else at the top; the journal and camera filters apply to it too.
function liveLog(entry) {
  if (!logFilters(entry)) return;
  const key = logKey(entry);
  const at = page.logEntries.findIndex((e) => logKey(e) === key);
  if (at >= 0) {
    const known = page.logEntries[at];
    page.logEntries[at] = { ...entry, id: entry.id ?? known.id };
  } else {
    page.logEntries.unshift(entry);
  }
  page.logEntries = trimLog(page.logEntries);
  renderLog();
}

function logText(entry) {
  if (entry.kind === "audit") {
    return `${entry.action} by ${entry.actor} (${entry.source})`;
  }
  if (entry.kind === "run") {
    const end = entry.ended_at
      ? `until ${clockText(entry.ended_at)} ${entry.outcome || ""}`.trimEnd()
      : "running";
    return `${entry.run} ${entry.name} ${end}${entry.detail ? ` (${entry.detail})` : ""}`;
  }
  const output = entry.output || `aux ${entry.aux}`;
  const off = entry.off_at
    ? `OFF ${clockText(entry.off_at)} (${entry.off_reason || "off"})`
    : "still ON";
  return `${output} ON (${entry.tag}), ${off}`;
}

function renderLog() {
  const needle = document.getElementById("log-text").value.trim().toLowerCase();
  const rows = [];
  for (const entry of page.logEntries || []) {
    const text = logText(entry);
    const who = entry.camera || `${entry.bus}:${entry.address}`;
    if (needle && !`${who} ${entry.kind} ${text}`.toLowerCase().includes(needle)) continue;
    rows.push(
      el(
        "tr",
        { "data-kind": entry.kind },
        el("td", { text: clockText(entry.at, true) }),
        el("td", { text: entry.kind }),
        el("td", { text: who }),
        el("td", { text }),
      ),
    );
  }
  if (!rows.length) rows.push(el("tr", {}, el("td", { colspan: "4", class: "none", text: "nothing recorded that matches" })));
  document.querySelector("#log tbody").replaceChildren(...rows);
}

// --- the timeline --------------------------------------------------------------------

async function loadTimeline() {
  if (page.locked) return;
  const tl = page.timeline;
  const input = document.getElementById("tl-day");
  const picked = tl.follow ? "" : input.value;
  const params = picked ? `?day=${encodeURIComponent(picked)}` : "";
  const msg = document.getElementById("tl-msg");
  // A large site's day takes the engine seconds to draw the first time.
  if (!tl.svg || picked) {
    msg.textContent = "drawing the day…";
    msg.className = "msg";
  }
  let text;
  try {
    const res = await fetch(`/timeline.svg${params}`, { credentials: "same-origin" });
    if (res.status === 401) {
      lock("log in");
      return;
    }
    text = await res.text();
    if (!res.ok) {
      let error = text;
      try {
        error = errorOf(JSON.parse(text), res);
      } catch {
        // not JSON: the text itself
      }
      throw new Error(error);
    }
  } catch (err) {
    msg.textContent = `no timeline: ${err.message}`;
    msg.className = "msg error";
    return;
  }
  msg.textContent = "";
  const doc = new DOMParser().parseFromString(text, "image/svg+xml");
  const svg = doc.documentElement;
  if (svg.nodeName !== "svg") {
    msg.textContent = "no timeline: the engine sent something that is not a picture";
    msg.className = "msg error";
    return;
  }
  const scroll = document.getElementById("tl-scroll");
  const keep = tl.svg ? { left: scroll.scrollLeft, width: scroll.scrollWidth } : null;
  tl.svg = svg;
  tl.loadedAt = Date.now();
  if (tl.follow) input.value = localDay(engineNow());
  drawTimeline(keep);
}

function drawTimeline(keep) {
  const tl = page.timeline;
  if (!tl.svg) return;
  const svg = tl.svg;
  const width = Number(svg.getAttribute("width"));
  const height = Number(svg.getAttribute("height"));
  const x0 = Number(svg.getAttribute("data-plot-x0") || LABEL_W);
  const legendY = Number(svg.getAttribute("data-legend-y") || height);
  const wrap = document.getElementById("tl-wrap");
  const scale = Math.min(1.25, wrap.clientWidth / width || 1);
  const plotW = width - x0;

  // Three views of one picture: the camera labels and the legend stay put, the rows
  // between them zoom across and scroll.
  const view = (box, w, h) => {
    const copy = document.importNode(svg, true);
    copy.setAttribute("viewBox", box.join(" "));
    copy.setAttribute("width", String(w));
    copy.setAttribute("height", String(h));
    return copy;
  };
  const labels = view([0, 0, x0, legendY], x0 * scale, legendY * scale);
  labels.querySelector("#now")?.remove();
  for (const spill of labels.querySelectorAll(".tick-label, .title, .sub")) spill.remove();
  document.getElementById("tl-labels").replaceChildren(labels);
  const legend = view([0, legendY, width, height - legendY], width * scale, (height - legendY) * scale);
  legend.querySelector("#now")?.remove();
  document.getElementById("tl-legend").replaceChildren(legend);

  const plot = view([x0, 0, plotW, legendY], plotW * scale * tl.zoom, legendY * scale);
  plot.setAttribute("preserveAspectRatio", "none");
  if (tl.zoom > 1) {
    for (const old of plot.querySelectorAll(".tick, .tick-label")) old.remove();
    plot.append(...finerTicks(svg, tl.zoom * scale));
  }
  // The label of a tick on the plot's left edge would be cut in half there (the
  // title says which day it is).
  for (const label of plot.querySelectorAll(".tick-label")) {
    if (Number(label.getAttribute("x")) <= x0 + 1) label.remove();
  }
  // Stretched across, text and rounded corners would be too: each is squeezed back.
  for (const text of plot.querySelectorAll("text")) {
    const x = Number(text.getAttribute("x") || 0);
    text.setAttribute("transform", `translate(${x} 0) scale(${1 / tl.zoom} 1) translate(${-x} 0)`);
  }
  // An event the picture drew wider than it lasts (a 6 s wipe is 4 px at 1x) is
  // drawn as timed once the zoom makes that wide enough to see.
  for (const rect of plot.querySelectorAll("rect[data-w]")) {
    const timed = Number(rect.getAttribute("data-w"));
    rect.setAttribute("width", String(Math.max(timed, MIN_EVENT_PX / tl.zoom)));
  }
  for (const rect of plot.querySelectorAll("rect[rx]")) {
    const rx = Number(rect.getAttribute("rx"));
    rect.setAttribute("ry", String(rx));
    rect.setAttribute("rx", String(rx / tl.zoom));
  }
  document.getElementById("tl-canvas").replaceChildren(plot);
  document.getElementById("tl-zoom").textContent = `${tl.zoom}×`;
  const scroll = document.getElementById("tl-scroll");
  if (keep && keep.width) scroll.scrollLeft = (keep.left / keep.width) * scroll.scrollWidth;
}

const TICK_MINUTES = [1, 2, 5, 10, 15, 30, 60, 120, 180, 360];
const SVG_NS = "http://www.w3.org/2000/svg";

function finerTicks(svg, pxPerUnit) {
  // Ticks on the site's local minutes, spaced at least 70 px apart on the screen.
  const start = new Date(svg.getAttribute("data-start")).getTime();
  const end = new Date(svg.getAttribute("data-end")).getTime();
  const x0 = Number(svg.getAttribute("data-plot-x0"));
  const x1 = Number(svg.getAttribute("data-plot-x1"));
  const y0 = Number(svg.getAttribute("data-rows-y0"));
  const y1 = Number(svg.getAttribute("data-rows-y1"));
  if (!(end > start)) return [];
  const unitsPerMinute = ((x1 - x0) / (end - start)) * 60000;
  const step = TICK_MINUTES.find((m) => m * unitsPerMinute * pxPerUnit >= 70) || 720;
  const parts = new Intl.DateTimeFormat("en-GB", {
    timeZone: page.zone, hour: "2-digit", minute: "2-digit", hourCycle: "h23",
  });
  const out = [];
  for (let t = Math.ceil(start / 60000) * 60000; t <= end; t += 60000) {
    const label = parts.format(new Date(t));
    const [h, m] = label.split(":").map(Number);
    if ((h * 60 + m) % step !== 0) continue;
    const x = x0 + ((t - start) / (end - start)) * (x1 - x0);
    const line = document.createElementNS(SVG_NS, "line");
    for (const [k, v] of [["x1", x], ["x2", x], ["y1", y0 - 10], ["y2", y1]]) line.setAttribute(k, String(v));
    line.setAttribute("class", "tick fine");
    line.setAttribute("stroke", "#dfe3ea");
    const text = document.createElementNS(SVG_NS, "text");
    text.setAttribute("x", String(x));
    text.setAttribute("y", String(y0 - 16));
    text.setAttribute("text-anchor", "middle");
    text.setAttribute("class", "tick-label fine");
    text.textContent = label;
    out.push(line, text);
  }
  return out;
}

function zoomTo(level, anchorPx) {
  const tl = page.timeline;
  const scroll = document.getElementById("tl-scroll");
  const old = tl.zoom;
  const next = Math.max(ZOOMS[0], Math.min(ZOOMS[ZOOMS.length - 1], level));
  if (next === old) return;
  const anchor = anchorPx ?? scroll.clientWidth / 2;
  const at = (scroll.scrollLeft + anchor) / old;
  tl.zoom = next;
  drawTimeline(null);
  scroll.scrollLeft = at * next - anchor;
}

function zoomStep(direction, anchorPx) {
  const tl = page.timeline;
  const index = ZOOMS.indexOf(tl.zoom);
  const nextIndex = Math.max(0, Math.min(ZOOMS.length - 1, (index < 0 ? 0 : index) + direction));
  zoomTo(ZOOMS[nextIndex], anchorPx);
}

function scrollToNow() {
  const scroll = document.getElementById("tl-scroll");
  const line = scroll.querySelector("#now line");
  if (!line) {
    document.getElementById("tl-msg").textContent = "now is not in this day";
    return;
  }
  const plot = scroll.querySelector("svg");
  const width = Number(plot.getAttribute("width"));
  const viewW = Number(plot.getAttribute("viewBox").split(" ")[2]);
  const x = (Number(line.getAttribute("x1")) - LABEL_W) * (width / viewW);
  scroll.scrollLeft = x - scroll.clientWidth / 2;
}

// --- start ---------------------------------------------------------------------------

function wire() {
  document.getElementById("login-form").addEventListener("submit", login);
  document.getElementById("login").addEventListener("cancel", (event) => event.preventDefault());
  document.getElementById("logout").addEventListener("click", logout);
  document.getElementById("pause-all").addEventListener("submit", pauseAll);
  document.querySelector("#pause-all [name=resume]").addEventListener("click", () => topCommand("/resume", {}));
  for (const id of ["log-kind", "log-camera", "log-limit"]) {
    document.getElementById(id).addEventListener("change", () => refreshLog());
  }
  document.getElementById("log-text").addEventListener("input", renderLog);
  document.getElementById("tl-day").addEventListener("change", (event) => {
    page.timeline.follow = !event.target.value;
    loadTimeline();
  });
  document.getElementById("tl-today").addEventListener("click", () => {
    page.timeline.follow = true;
    loadTimeline();
  });
  document.getElementById("tl-zoom-in").addEventListener("click", () => zoomStep(1));
  document.getElementById("tl-zoom-out").addEventListener("click", () => zoomStep(-1));
  document.getElementById("tl-fit").addEventListener("click", () => zoomTo(1));
  document.getElementById("tl-now").addEventListener("click", scrollToNow);
  const scroll = document.getElementById("tl-scroll");
  scroll.addEventListener(
    "wheel",
    (event) => {
      if (event.shiftKey || Math.abs(event.deltaX) > Math.abs(event.deltaY)) return;
      event.preventDefault();
      const box = scroll.getBoundingClientRect();
      zoomStep(event.deltaY < 0 ? 1 : -1, event.clientX - box.left);
    },
    { passive: false },
  );
  window.addEventListener("resize", () => drawTimeline({ left: scroll.scrollLeft, width: scroll.scrollWidth }));
  setInterval(tick, 1000);
  setInterval(() => {
    // Today's picture moves its now line; another day's stays as it is.
    if (page.timeline.follow && Date.now() - page.timeline.loadedAt >= TIMELINE_REFRESH_MS) loadTimeline();
  }, 5000);
  connect();
}

wire();
