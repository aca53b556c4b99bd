// The operator console: the study and the subject, start / pause / resume / skip / stop,
// the session's phase and progress, live plots of error, κ and force, the daemons' health,
// the policies. κ is not shown in a blinded trial (the server sends none).
"use strict";
const $ = (id) => document.getElementById(id);
const WINDOW_S = 10;
let task = { phase: "unknown" }, trial = null, studies = [];
let clickWall = null;
const series = { t: [], e: [], k: [], f: [] };
window.ar3nStop = null;
window.ar3nPlotted = () => series.t.length;
window.ar3nForce = () => series.f.length ? series.f[series.f.length - 1] : null;

function plot(el, label, colour, range) {
  return new uPlot({
    width: Math.max(300, el.parentElement.clientWidth - 30), height: 140,
    scales: { x: { time: false, range: [-WINDOW_S, 0] }, y: range ? { range } : {} },
    axes: [{ label: "s (0: now)" }, { label }],
    series: [{}, { label, stroke: colour, width: 1.5, spanGaps: false }],
    legend: { show: false },
  }, [[], []], el);
}
const plots = {
  e: plot($("plot-error"), "error cm", "#1d3f8f", [0, null]),
  k: plot($("plot-kappa"), "κ", "#6a1b9a", [0, 1]),
  f: plot($("plot-force"), "|F| N", "#c62828", [0, 3.5]),
};

function say(text, problem) {
  $(problem ? "problem" : "message").textContent = text;
  if (!problem) $("problem").textContent = "";
}

async function act(path, body) {
  try {
    const r = await post(path, body);
    say(r.message || `${r.command || "done"}`);
  } catch (e) { say(e.message, true); }
}

function buttons() {
  const p = task.phase, running = ["countdown", "running", "break", "paused"].includes(p);
  $("start").disabled = running || !task.operated || !$("subject").value;
  $("pause").disabled = !["countdown", "running", "break"].includes(p);
  $("resume").disabled = p !== "paused";
  $("skip").disabled = !running;
  // In a break, the operator may end it early (a personalised arm's preparation then stops
  // and the generalist stays, recorded); in every arm's break alike.
  $("skip").textContent = p === "break" ? "End the break" : "Skip trial";
  // Today's patients' starts, as the subject's.
  for (const b of document.querySelectorAll("#patients button")) b.disabled = running || !task.operated;
}

async function loadStudies() {
  try {
    const r = await (await fetch("/api/studies", { credentials: "same-origin" })).json();
    studies = r.studies || [];
    if (r.problem) say(r.problem, true);
    const keep = $("study").value;
    $("study").innerHTML = studies.map((s) => `<option>${esc(s.name)}</option>`).join("");
    if (keep) $("study").value = keep;
    subjects();
  } catch (e) { say("cannot list studies: " + e.message, true); }
}

function subjects() {
  const s = studies.find((x) => x.name === $("study").value);
  const keep = $("subject").value;
  $("subject").innerHTML = (s ? s.subjects : []).map((x) =>
    `<option value="${esc(x.code)}">${esc(x.code)} — arm ${esc(x.arm)}, ${x.done}/${x.trials} done</option>`).join("");
  if (keep) $("subject").value = keep;
  buttons();
}

async function loadPolicies(active) {
  const r = await (await fetch("/api/policies", { credentials: "same-origin" })).json();
  const name = (active || "").split("/").pop();
  $("policies").innerHTML = (r.files || []).map((f) =>
    `<li class="${f === name ? "active" : ""}"><span>${esc(f)}</span>` +
    (f === name ? "<span>active</span>" : `<button data-file="${esc(f)}">Activate</button>`) + "</li>").join("");
  if (r.problem) say(r.problem, true);
}

// Courses: today's patients, each with their page and (when not done) a start.
async function loadPatients() {
  try {
    const r = await (await fetch("/api/patients", { credentials: "same-origin" })).json();
    $("today").textContent = r.date ? `(${r.date})` : "";
    const running = ["countdown", "running", "break", "paused"].includes(task.phase);
    $("patients").innerHTML = (r.today || []).map((p) =>
      `<li><span><a href="/patients/${encodeURIComponent(p.code)}">${esc(p.code)}</a> — session ${p.session} of ${p.sessions}: ` +
      `${esc(p.status)}${p.status === "interrupted" ? ` (${p.done}/${p.trials} trials)` : ""}</span>` +
      (p.status === "done" ? "<span>done</span>" :
        `<button data-patient="${esc(p.code)}"${running || !task.operated ? " disabled" : ""}>Start today's session</button>`) +
      "</li>").join("") || "<li><span>no sessions scheduled today</span></li>";
    $("allpatients").innerHTML = (r.patients || []).map((p) =>
      `<li><span><a href="/patients/${encodeURIComponent(p.code)}">${esc(p.code)}</a> — ${esc(p.plan)}, ${esc(p.assistance)}, ` +
      `${esc(p.weekdays)}: ${Object.entries(p.counts).filter(([, n]) => n).map(([k, n]) => `${n} ${k}`).join(", ")}</span></li>`).join("");
    if (r.problem) say(r.problem, true);
  } catch (e) { say("cannot list patients: " + e.message, true); }
}

function esc(s) { return String(s).replace(/[&<>"']/g, (c) => `&#${c.charCodeAt(0)};`); }

let lastPolicy = null;
function onMessage(m) {
  if (m.task) task = m.task;
  if (m.trial !== undefined) trial = m.trial;
  for (const s of m.samples || []) {
    const [, id, t, , , , , e, k, f] = s;
    if (id === 0) continue;
    // A gap (a break, a countdown) breaks the lines rather than bridging it.
    if (series.t.length && t / 1000 - series.t[series.t.length - 1] > 0.1) {
      series.t.push(t / 1000 - 0.05); series.e.push(null); series.k.push(null); series.f.push(null);
    }
    series.t.push(t / 1000); series.e.push(e); series.k.push(k); series.f.push(f);
  }
  const newest = series.t.length ? series.t[series.t.length - 1] : 0;
  while (series.t.length && series.t[0] < newest - WINDOW_S) {
    series.t.shift(); series.e.shift(); series.k.shift(); series.f.shift();
  }
  if (m.health) health(m.health);
  if (m.policy !== undefined && m.policy && m.policy.active_path !== lastPolicy) {
    lastPolicy = m.policy.active_path;
    $("active").textContent = `active: ${m.policy.active_path || "none"} (id ${m.policy.active_id}, ${m.policy.swaps} swaps)`;
    loadPolicies(m.policy.active_path);
  }
  if (m.stop) stopInfo(m.stop);
  header();
}

function header() {
  // Every arm's breaks read the same: a personalised arm's is spent preparing its next
  // phase, and the console must not tell which subjects' are.
  $("phase").textContent = task.phase === "break" ? "break · preparing the next phase" : task.phase;
  const n = task.trials || 0;
  const shown = trial && trial.trial_id === task.trial_id && trial.shape;
  $("trialinfo").textContent = task.trial_id ? `trial ${task.trial_id} of ${n}` +
    (shown ? ` · ${trial.shape} · assistance ${trial.assistance}` : "") : "";
  // The subjects' trial counts change as sessions end.
  if (task.phase !== header.lastPhase) {
    if (["done", "idle"].includes(task.phase) && header.lastPhase) { loadStudies(); loadPatients(); }
    header.lastPhase = task.phase;
  }
  $("origin").textContent = task.origin || "";
  $("bar").style.width = n ? `${(100 * task.ended) / n}%` : "0";
  const left = task.left_ms == null ? "" : ` · ${(task.left_ms / 1000).toFixed(0)} s left`;
  $("progress").textContent = n ? `${task.ended} of ${n} trials ended, ${task.interrupted} interrupted${left}` : "";
  if (task.message && task.message !== header.lastMessage) { header.lastMessage = task.message; say(task.message); }
  buttons();
}

function health(rows) {
  $("health").querySelector("tbody").innerHTML = rows.map((r) => r.seen ?
    `<tr><td>${r.daemon}</td><td>${r.pid}</td><td>${r.rate_hz}</td><td class="${r.overruns ? "bad" : ""}">${r.overruns}</td>` +
    `<td class="${r.faults ? "bad" : ""}">${r.faults}</td><td class="${r.restarts ? "bad" : ""}">${r.restarts}</td>` +
    `<td>${r.wake_p99_us}</td><td>${r.latency_p99_us}</td><td>${r.cpu_pct}</td><td>${r.fifo || "-"}</td>` +
    `<td class="${r.age_s > 3 ? "bad" : ""}">${r.age_s}</td></tr>` :
    `<tr><td>${r.daemon}</td><td colspan="10" class="bad">no status</td></tr>`).join("");
}

function stopInfo(s) {
  // The server repeats the last stop with its status: one that reached it well before this
  // click is an earlier stop's (the clocks agree to far better than a second).
  if (clickWall !== null && AR3N.toWall(s.arrived_ns / 1e6) < clickWall - 1000) return;
  if (s.zero_ns == null) { $("stopinfo").textContent = "stop sent: waiting for zero force…"; return; }
  const arrivalToZero = (s.zero_ns - s.arrived_ns) / 1e6;
  const zeroWall = AR3N.toWall(s.zero_ns / 1e6);
  const clickToZero = clickWall === null ? null : zeroWall - clickWall;
  window.ar3nStop = { arrival_to_zero_ms: arrivalToZero, click_to_zero_ms: clickToZero };
  $("stopinfo").textContent = `force zero ${arrivalToZero.toFixed(1)} ms after the stop reached the server` +
    (clickToZero === null ? "" : `, ${clickToZero.toFixed(1)} ms after the click`);
}

function draw() {
  // Seconds before the newest sample: the right edge is now.
  const newest = series.t.length ? series.t[series.t.length - 1] : 0;
  const ago = series.t.map((t) => t - newest);
  for (const key of ["e", "k", "f"]) plots[key].setData([ago, series[key]]);
  setTimeout(() => requestAnimationFrame(draw), 50);
}
requestAnimationFrame(draw);

function stop() { clickWall = AR3N.nowWall(); window.ar3nStop = null; act("/api/command/stop"); }
$("stop").onclick = stop;
$("pause").onclick = () => act("/api/command/pause");
$("resume").onclick = () => act("/api/command/resume");
$("skip").onclick = () => act("/api/command/skip");
$("start").onclick = async () => {
  await act("/api/start", { study: $("study").value, subject: $("subject").value });
  setTimeout(loadStudies, 1500);
};
$("patients").onclick = async (e) => {
  const code = e.target.dataset && e.target.dataset.patient;
  if (!code) return;
  await act(`/api/patients/${encodeURIComponent(code)}/start`);
  setTimeout(loadPatients, 1500);
};
$("study").onchange = subjects;
$("subject").onchange = buttons;
$("policies").onclick = (e) => {
  const f = e.target.dataset && e.target.dataset.file;
  if (f) act("/api/policy", { file: f });
};
document.addEventListener("keydown", (e) => {
  if (e.key === "Escape") { e.preventDefault(); stop(); }
  else if (e.key === "p" || e.key === "P") {
    e.preventDefault();
    act(task.phase === "paused" ? "/api/command/resume" : "/api/command/pause");
  }
});
AR3N.connect("/ws/console", onMessage, (up) => { if (!up) { task = { phase: "disconnected" }; header(); } });
loadStudies();
loadPatients();
loadPolicies("");
